"""Units at the door (issue #21): ``_m`` parameters and outputs are metres whatever the CRS.

A DSM in a CRS in feet (EPSG:2992, Oregon Lambert, international foot; EPSG:2227, US survey
foot) is checked against the analytic wall and against the same scene built in metres.
"""

import math
import warnings

import numpy as np
import pytest
from click.testing import CliRunner

from gisvis.cli.main import cli
from gisvis.errors import CoverageError, CRSError, GisvisWarning
from gisvis.grid import Grid, crs_units, to_crs
from gisvis.horizon.sweep import (HorizonEngine, compute_horizon, compute_horizons, horizon_arrays,
                                  load_dsm)
from gisvis.io.raster import write_raster

FT = 0.3048
US_FT = 1200 / 3937


def _wall_scene(unit_m, crs, *, wall_col=150, wall_h=30.0, n=400):
    """Flat ground, a wall 1 cell thick east of the observer; 1 unit cells, heights in units."""
    dsm = np.zeros((n, n))
    dsm[:, wall_col] = wall_h
    x0, y_top = 1_000_000.0, 500_000.0
    return dsm, Grid(x0, y_top, 1.0, n, n, to_crs(crs)), (x0 + 100.5, y_top - 200.5)


def test_crs_units_reads_the_axes():
    assert crs_units("EPSG:2992")[:2] == (FT, FT)
    assert crs_units("EPSG:2227").horizontal_m == pytest.approx(US_FT, rel=1e-12)
    u = crs_units("EPSG:2992+6360")             # feet horizontally, US survey feet heights
    assert u.vertical_given and u.vertical_m == pytest.approx(US_FT, rel=1e-12)
    assert crs_units("EPSG:28992").metric and crs_units(None).metric
    with pytest.raises(CRSError, match="geographic"):
        crs_units("EPSG:4326")


@pytest.mark.parametrize("crs, unit", [("EPSG:2992", FT), ("EPSG:2227", US_FT)])
def test_feet_dsm_matches_the_analytic_wall_in_metres(crs, unit):
    dsm, g, (x, y) = _wall_scene(unit, crs)
    with pytest.warns(GisvisWarning, match="heights are taken in"):
        m = compute_horizon((dsm, g), x, y, observer_height_m=1.5, max_distance_m=100.0)
    face_units = g.x0 + 150 - x                   # the wall's near face, in feet
    eye_units = 1.5 / unit
    assert m.el_deg[90] == pytest.approx(math.degrees(math.atan((30.0 - eye_units) / face_units)),
                                         abs=1e-9)
    assert m.dist_m[90] == pytest.approx(face_units * unit, abs=1e-9)   # metres, not feet
    assert m.params["max_distance_m"] == 100.0 and m.params["observer_height_m"] == 1.5
    assert m.params["res_m"] == pytest.approx(unit)
    assert m.observer[2] == pytest.approx(1.5)                          # eye above 0 ft ground


def test_max_distance_is_metres_on_a_feet_dsm():
    # the wall's face is 49.5 ft = 15.09 m away: inside 20 m, outside 15 m, and 15 "feet"
    # (the old reading of max_distance_m on this CRS) would have missed it at 20 too
    dsm, g, (x, y) = _wall_scene(FT, "EPSG:2992")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GisvisWarning)
        near = compute_horizon((dsm, g), x, y, max_distance_m=20.0)
        far = compute_horizon((dsm, g), x, y, max_distance_m=15.0)
    assert near.el_deg[90] > 20 and far.el_deg[90] < 1e-9


def test_feet_dsm_equals_the_same_scene_in_metres():
    """Every path (one point, arrays, engine, sector mode) equals the metric twin of the scene."""
    dsm, g, (x, y) = _wall_scene(FT, "EPSG:2992+6360")   # heights in US survey feet
    dsm[50:120, 200:260] = 55.0
    ft_m = dsm * crs_units("EPSG:2992+6360").vertical_m   # the heights in metres
    gm = Grid(g.x0 * FT, g.y_top * FT, FT, g.height, g.width, to_crs("EPSG:28992"))
    xm, ym = x * FT, y * FT
    kw = dict(observer_height_m=1.6, max_distance_m=90.0, curvature=True)
    ref = compute_horizon((ft_m, gm), xm, ym, **kw)
    eng = HorizonEngine((dsm, g))   # no warning: the compound CRS names its height unit
    for got in (compute_horizon((dsm, g), x, y, **kw), eng.horizon(x, y, **kw),
                compute_horizons(eng, [x], [y], **kw)[0]):
        np.testing.assert_allclose(got.el_deg, ref.el_deg, atol=1e-9)
        np.testing.assert_allclose(got.dist_m, ref.dist_m, atol=1e-7, equal_nan=True)
        np.testing.assert_allclose(got.z_m, ref.z_m, atol=1e-7, equal_nan=True)
        assert got.observer[2] == pytest.approx(ref.observer[2], abs=1e-9)
    sec = horizon_arrays((dsm, g), [x], [y], mode="sector", **kw)
    sref = horizon_arrays((ft_m, gm), [xm], [ym], mode="sector", **kw)
    np.testing.assert_allclose(sec["el_deg"], sref["el_deg"], atol=1e-9)
    np.testing.assert_allclose(sec["dist_m"], sref["dist_m"], atol=1e-7, equal_nan=True)


def test_feet_dsm_file_reads_its_window_in_feet(tmp_path):
    dsm, g, (x, y) = _wall_scene(FT, "EPSG:2992+6360")
    path = tmp_path / "ft.tif"
    write_raster(path, dsm.astype("float32"), g)
    a = compute_horizon(path, x, y, max_distance_m=60.0)     # 197 ft: the window must hold it
    b = compute_horizon((dsm, g), x, y, max_distance_m=60.0)
    np.testing.assert_array_equal(a.el_deg, b.el_deg)
    assert a.el_deg[90] > 20


def test_pipelines_refuse_a_feet_dsm_by_unit():
    dsm, g, _ = _wall_scene(FT, "EPSG:2992")
    with pytest.raises(CRSError, match="in foot, not metres"):
        load_dsm((dsm, g))


def test_outside_message_plain_numbers_and_swap_hint():
    dsm = np.zeros((100, 100))
    g = Grid(85000.0, 447600.0, 1.0, 100, 100, "EPSG:28992")
    with pytest.raises(CoverageError) as e:
        compute_horizon((dsm, g), 447550.0, 85050.0)
    msg = str(e.value)
    assert "np." not in msg and "(447550.000, 85050.000)" in msg
    assert "x and y swapped? (85050.000, 447550.000) lies inside" in msg


def test_horizon_point_cli_on_a_feet_dsm(tmp_path):
    dsm, g, (x, y) = _wall_scene(FT, "EPSG:2992")
    path = tmp_path / "ft.tif"
    write_raster(path, dsm.astype("float32"), g)
    out = tmp_path / "m.gpkg"
    r = CliRunner().invoke(cli, ["horizon", "point", str(path), "--x", str(x), "--y", str(y),
                                 "--max-distance-m", "20", "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "Warning: the DSM's CRS" in r.output and "foot" in r.output
