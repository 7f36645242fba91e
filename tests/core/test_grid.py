import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from gisvis.errors import CRSError, ParameterError
from gisvis.grid import Grid, aligned_grid, to_crs


def test_aligned_grid_edges_are_multiples_of_res():
    g = aligned_grid(100.2, 200.7, 110.1, 205.0, 0.5, "EPSG:5186")
    left, bottom, right, top = g.bounds
    for v in (left, bottom, right, top):
        assert math.isclose(v / 0.5, round(v / 0.5), abs_tol=1e-9)
    assert left <= 100.2 and bottom <= 200.7 and right > 110.1 and top > 205.0
    assert g.crs.to_epsg() == 5186


@settings(max_examples=50, deadline=None)
@given(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6), st.floats(0.1, 500), st.floats(0.1, 500),
       st.sampled_from([0.25, 0.5, 1.0, 2.0]))
def test_aligned_grid_covers_extent(x, y, w, h, res):
    g = aligned_grid(x, y, x + w, y + h, res)
    left, bottom, right, top = g.bounds
    assert left <= x and bottom <= y and right > x + w and top > y + h
    # never more than one spare cell on each side
    assert right - left <= w + 2 * res + 1e-6
    assert top - bottom <= h + 2 * res + 1e-6


def test_rowcol_xy_roundtrip_cell_centres():
    g = Grid(1000.0, 2000.0, 0.5, 40, 30)
    rows, cols = np.meshgrid(np.arange(30), np.arange(40), indexing="ij")
    x, y = g.xy(rows, cols)
    r, c = g.rowcol(x, y)
    np.testing.assert_allclose(r, rows + 0.5)
    np.testing.assert_allclose(c, cols + 0.5)
    # row 0 is the northern edge
    assert y[0, 0] == 2000.0 - 0.25 and x[0, 0] == 1000.25


def test_transform_matches_affine_convention():
    g = Grid(10.0, 20.0, 2.0, 5, 4)
    assert g.transform @ (0, 0) == (10.0, 20.0)
    assert g.transform @ (5, 4) == (20.0, 12.0)
    back = Grid.from_transform(g.transform, 5, 4)
    assert back == g


def test_window_subgrid_shares_cell_centres():
    g = Grid(0.0, 100.0, 0.5, 200, 200)
    w = g.window(10, 20, 5, 6)
    assert w.xy(0, 0) == g.xy(10, 20)


@pytest.mark.parametrize("res", [0, -1, float("nan"), float("inf")])
def test_bad_res(res):
    with pytest.raises(ParameterError):
        aligned_grid(0, 0, 1, 1, res)


def test_bad_crs():
    with pytest.raises(CRSError):
        to_crs("EPSG:not-a-code")
    with pytest.raises(CRSError):
        to_crs(None)
