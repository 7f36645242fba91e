"""gisvis._validate: the argument checks written once, and the public functions that use them.

Each check is compared with its specification: which values pass (and what they
become), which raise, and that the message names the parameter and the value."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gisvis._validate import finite, in_range, one_of, positive, positive_int
from gisvis.errors import ParameterError


@pytest.mark.parametrize("v, want", [(1, 1.0), (2.5, 2.5), (np.float32(0.5), 0.5),
                                     (np.int64(-3), -3.0), (np.array(4.0), 4.0), (0, 0.0)])
def test_finite_accepts_real_numbers(v, want):
    got = finite("a_m", v)
    assert got == want and type(got) is float


@pytest.mark.parametrize("v", [True, np.bool_(False), "1.0", b"1", None, [1.0], object()])
def test_finite_rejects_what_is_not_a_number(v):
    with pytest.raises(ParameterError, match=r"^a_m must be a number, got "):
        finite("a_m", v)


@pytest.mark.parametrize("v", [math.nan, math.inf, -np.inf, np.float64("nan")])
def test_finite_rejects_nan_and_inf(v):
    with pytest.raises(ParameterError, match=r"^a_m must be a finite number, got "):
        finite("a_m", v)


def test_positive_and_nonneg_bounds():
    assert finite("a", 1e-300, positive=True) == 1e-300
    assert finite("a", 0.0, nonneg=True) == 0.0
    for v in (0, -0.0, -1, math.inf, math.nan):
        with pytest.raises(ParameterError, match=r"^a must be a positive number, got "):
            finite("a", v, positive=True)
    for v in (-1e-300, -math.inf, math.nan):
        with pytest.raises(ParameterError, match=r"^a must be a non-negative number, got "):
            finite("a", v, nonneg=True)
    assert positive("b", 3) == 3.0
    assert positive("b", None, allow_none=True) is None
    with pytest.raises(ParameterError, match="b must be a number, got None"):
        positive("b", None)


def test_in_range_brackets_follow_the_interval():
    assert in_range("k", 0.0, 0, 1, hi_open=True) == 0.0
    with pytest.raises(ParameterError, match=r"^k must be in \[0, 1\), got 1$"):
        in_range("k", 1, 0, 1, hi_open=True)
    with pytest.raises(ParameterError, match=r"^k must be in \(0, 90\], got 0$"):
        in_range("k", 0, 0, 90, lo_open=True)
    with pytest.raises(ParameterError, match=r"^k must be in \[-90, 90\], got 91$"):
        in_range("k", 91, -90, 90)
    with pytest.raises(ParameterError, match="finite"):
        in_range("k", math.nan, 0, 1)


def test_positive_int():
    assert positive_int("n", np.int32(3)) == 3
    assert positive_int("seed", 0, minimum=0) == 0
    for v in (0, -1, 1.0, True, "2", None):
        with pytest.raises(ParameterError, match=r"^n must be a positive integer, got "):
            positive_int("n", v)
    with pytest.raises(ParameterError, match=r"^m must be an integer >= 2, got 1$"):
        positive_int("m", 1, minimum=2)


def test_one_of():
    assert one_of("mode", "ray", ("ray", "sector")) == "ray"
    with pytest.raises(ParameterError, match=r"^mode must be one of \('ray', 'sector'\), got 'cone'$"):
        one_of("mode", "cone", ("ray", "sector"))
    with pytest.raises(ParameterError, match="got \\[1\\]"):
        one_of("mode", [1], {"ray"})  # unhashable value against a set


# -- the checks as the public functions raise them (formerly written out at each site) -----

def test_public_functions_raise_the_shared_messages():
    from gisvis.batch.partition import station_tiles
    from gisvis.grid import aligned_grid
    from gisvis.horizon import azimuths, compute_horizon

    with pytest.raises(ParameterError, match="^step_deg must be a number, got True$"):
        azimuths(True)
    with pytest.raises(ParameterError, match="^step_deg must be a positive number, got 0$"):
        azimuths(0)
    with pytest.raises(ParameterError, match="^mode must be one of"):
        compute_horizon((np.zeros((3, 3)), aligned_grid(0, 0, 3, 3, 1.0, "EPSG:28992")), 1.5, 1.5,
                        mode="cone")
    with pytest.raises(ParameterError, match="^tile_size_m must be a positive number, got -1$"):
        station_tiles([0.0], [0.0], -1, 10)
    with pytest.raises(ParameterError, match="^max_per_partition must be a positive integer"):
        station_tiles([0.0], [0.0], 10.0, 0)
    with pytest.raises(ParameterError, match="^res must be a positive number, got nan$"):
        aligned_grid(0, 0, 3, 3, math.nan, "EPSG:28992")


def test_existing_file(tmp_path):
    from gisvis._validate import existing_file
    from gisvis.errors import InputFormatError, InputNotFoundError

    f = tmp_path / "a.csv"
    f.write_text("x")
    assert existing_file(str(f)) == f
    for p in (tmp_path / "nope.csv", tmp_path):  # missing, or a folder
        with pytest.raises(InputNotFoundError, match=r": no such file$") as e:
            existing_file(p)
        assert isinstance(e.value, (InputFormatError, FileNotFoundError))
