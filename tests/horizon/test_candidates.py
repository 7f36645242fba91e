"""Candidate grids: the shared offset-table gather equals per-node ray mode."""

import numpy as np
import pytest

from gisvis.errors import CoverageError, ParameterError
from gisvis.grid import Grid, to_crs
from gisvis.horizon import HorizonGrid, horizon_arrays, horizon_grid

CRS = to_crs("EPSG:28992")


def _city(seed=0, n=160, res=0.5):
    rng = np.random.default_rng(seed)
    dsm = rng.uniform(0, 0.3, (n, n))
    for _ in range(25):
        r, c = rng.integers(0, n - 20, 2)
        dsm[r:r + rng.integers(4, 20), c:c + rng.integers(4, 20)] = rng.uniform(4, 25)
    return dsm, Grid(85000.0, 447600.0, res, n, n, CRS)


def _per_node(dsm, g, hg, **kw):
    xx, yy = np.meshgrid(hg.xs, hg.ys)
    return horizon_arrays((dsm, g), xx.ravel(), yy.ravel(), errors="mask", **kw)


@pytest.mark.parametrize("spacing", [0.5, 1.0])
def test_grid_equals_per_node_ray_mode(spacing):
    dsm, g = _city()
    kw = dict(step_deg=2.0, max_distance_m=35.0)
    hg = horizon_grid((dsm, g), 85040.2, 447560.3, half_width_m=6, spacing_m=spacing, **kw)
    nn = len(hg.xs)
    assert hg.el_deg.shape == (nn, nn, 180) and hg.valid.all()
    ref = _per_node(dsm, g, hg, **kw)
    np.testing.assert_allclose(hg.el_deg.reshape(-1, 180), ref["el_deg"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(hg.dist_m.reshape(-1, 180), ref["dist_m"], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(hg.edge.reshape(-1, 180), ref["edge"])
    np.testing.assert_allclose(hg.z_m.ravel(), ref["observer"][:, 2])
    # Nodes sit on cell centres, north to south.
    assert np.all(np.diff(hg.ys) < 0) and np.all(np.diff(hg.xs) > 0)
    assert np.allclose(((hg.xs - g.x0) / g.res) % 1, 0.5)


def test_grid_with_nodata_and_outside_nodes():
    dsm, g = _city(1)
    dsm[60:64, :] = np.nan
    kw = dict(step_deg=5.0, max_distance_m=30.0, edge_policy="ignore")
    # Close to the western edge: some nodes fall outside the DSM.
    hg = horizon_grid((dsm, g), 85003.1, 447568.9, half_width_m=5, spacing_m=1.0, **kw)
    ref = _per_node(dsm, g, hg, **kw)
    np.testing.assert_array_equal(hg.valid.ravel(), ref["valid"])
    assert not hg.valid.all() and hg.valid.any()
    assert np.isnan(hg.el_deg[~hg.valid]).all()
    np.testing.assert_allclose(hg.el_deg.reshape(-1, 72), ref["el_deg"], atol=1e-9)
    np.testing.assert_array_equal(hg.edge.reshape(-1, 72), ref["edge"])


def test_grid_sector_mode_and_true_north():
    dsm, g = _city(2, n=80)
    kw = dict(step_deg=20.0, max_distance_m=12.0, mode="sector")
    hg = horizon_grid((dsm, g), 85020.0, 447580.0, half_width_m=1, spacing_m=0.5, **kw)
    ref = _per_node(dsm, g, hg, **kw)
    np.testing.assert_allclose(hg.el_deg.reshape(-1, 18), ref["el_deg"], atol=1e-12)
    kw = dict(step_deg=10.0, max_distance_m=12.0, north="true")
    hg = horizon_grid((dsm, g), 85020.0, 447580.0, half_width_m=1, spacing_m=0.5, **kw)
    ref = _per_node(dsm, g, hg, **kw)
    # Convergence of the centre node for all nodes: ~1e-5 deg over 2 m.
    nn = len(hg.xs)
    centre = (nn // 2) * nn + nn // 2
    assert abs(hg.params["convergence_deg"] - ref["convergence_deg"][centre]) < 1e-12
    np.testing.assert_allclose(hg.el_deg.reshape(-1, 36), ref["el_deg"], atol=1e-3)


def test_save_and_load_npz(tmp_path):
    dsm, g = _city(3, n=60)
    hg = horizon_grid((dsm, g), 85015.0, 447585.0, half_width_m=2, spacing_m=1, step_deg=10,
                      max_distance_m=10)
    p = hg.save(tmp_path / "cand.npz")
    back = HorizonGrid.load(p)
    np.testing.assert_array_equal(back.el_deg, hg.el_deg)
    np.testing.assert_array_equal(back.valid, hg.valid)
    assert back.params["spacing_m"] == 1.0 and back.crs == CRS
    with pytest.raises(FileExistsError):
        hg.save(p)
    hg.save(p, overwrite=True)
    with pytest.raises(ParameterError):
        hg.save(tmp_path / "cand.txt")


@pytest.mark.parametrize("kw, err", [
    (dict(spacing_m=0.7), ParameterError),
    (dict(spacing_m=0), ParameterError),
    (dict(half_width_m=-1), ParameterError),
    (dict(x=0.0), CoverageError),
    (dict(step_deg=11), ParameterError),
])
def test_bad_grid_input(kw, err):
    dsm, g = _city(4, n=40)
    args = dict(x=85010.0, y=447590.0)
    args.update(kw)
    with pytest.raises(err):
        horizon_grid((dsm, g), args.pop("x"), args.pop("y"), **args)


def test_grid_with_scattered_nodata_equals_per_node_and_plain_kernel():
    # Scattered nodata used to switch the tile skips off; the nodata-aware
    # tiles must still give per-node ray mode exactly (edge included).
    dsm, g = _city(5)
    rng = np.random.default_rng(3)
    dsm[rng.random(dsm.shape) < 0.002] = np.nan
    x, y = 85040.2, 447560.3
    kw = dict(step_deg=3.0, max_distance_m=30.0)
    hg = horizon_grid((dsm, g), x, y, half_width_m=5, spacing_m=1.0, **kw)
    old = horizon_grid((dsm, g), x, y, half_width_m=5, spacing_m=1.0, _fast=False, **kw)
    ref = _per_node(dsm, g, hg, _fast=False, **kw)
    ok = hg.valid.ravel()
    assert ok.sum() > 100 and hg.edge.any()
    np.testing.assert_allclose(hg.el_deg.reshape(-1, 120)[ok], ref["el_deg"][ok], atol=1e-9)
    np.testing.assert_allclose(hg.dist_m.reshape(-1, 120)[ok], ref["dist_m"][ok], atol=1e-9)
    np.testing.assert_array_equal(hg.edge.reshape(-1, 120)[ok], ref["edge"][ok])
    np.testing.assert_array_equal(hg.el_deg, old.el_deg)
    np.testing.assert_array_equal(hg.edge, old.edge)
