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


def _fields_equal(hg, ref, ok=slice(None)):
    n_az = hg.az_deg.size
    np.testing.assert_array_equal(hg.el_deg.reshape(-1, n_az)[ok], ref["el_deg"][ok])
    np.testing.assert_array_equal(hg.dist_m.reshape(-1, n_az)[ok], ref["dist_m"][ok])
    np.testing.assert_array_equal(hg.edge.reshape(-1, n_az)[ok], ref["edge"][ok])


@pytest.mark.parametrize("seed, nan_frac, curvature", [
    (10, 0.0, False), (11, 0.003, False), (12, 0.05, False), (13, 0.0, True), (14, 0.01, True)])
def test_seeded_grid_exactly_equals_per_node_and_plain_kernel(seed, nan_frac, curvature):
    # The seeded kernel must give bit-identical el, dist and edge: per-node
    # ray mode (compute_horizon's kernel) and the plain grid gather agree.
    dsm, g = _city(seed)
    rng = np.random.default_rng(seed)
    if nan_frac:
        dsm[rng.random(dsm.shape) < nan_frac] = np.nan
        dsm[70:73, 20:90] = np.nan  # and a hole wider than a chunk
    x, y = 85040.2, 447560.3
    kw = dict(step_deg=1.5, max_distance_m=40.0, curvature=curvature)
    hg = horizon_grid((dsm, g), x, y, half_width_m=7, spacing_m=1.0, **kw)
    ok = hg.valid.ravel()
    assert ok.sum() > 150
    _fields_equal(hg, _per_node(dsm, g, hg, **kw), ok)
    plain = horizon_grid((dsm, g), x, y, half_width_m=7, spacing_m=1.0, _fast=False, **kw)
    np.testing.assert_array_equal(hg.el_deg, plain.el_deg)
    np.testing.assert_array_equal(hg.dist_m, plain.dist_m)
    np.testing.assert_array_equal(hg.edge, plain.edge)
    if nan_frac:
        assert hg.edge[hg.valid].any() and not hg.edge[hg.valid].all()


def _bruteforce_grid(dsm, g, hg, max_distance_m):
    from gisvis.horizon import _reference as R

    out = {k: [] for k in ("el_deg", "dist_m", "edge")}
    for j, (yy, xx) in enumerate(zip(*[a.ravel() for a in np.meshgrid(hg.ys, hg.xs,
                                                                      indexing="ij")])):
        z0 = hg.z_m.ravel()[j]
        if not np.isfinite(z0):
            for k in out:
                out[k].append(np.full(hg.az_deg.size, np.nan if k != "edge" else False))
            continue
        r = R.ray_mask(dsm, g, xx, yy, z0, hg.az_deg, max_distance_m)
        for k in out:
            out[k].append(r[k])
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.parametrize("nan_frac", [0.0, 0.04])
def test_seeded_grid_equals_numpy_bruteforce(nan_frac):
    # Independent truth: the slab-method brute force of every cell, per node.
    rng = np.random.default_rng(21)
    n = 48
    dsm = rng.uniform(0, 3, (n, n))
    for _ in range(6):
        r, c = rng.integers(0, n - 6, 2)
        dsm[r:r + rng.integers(2, 6), c:c + rng.integers(2, 6)] = rng.uniform(6, 20)
    if nan_frac:
        dsm[rng.random(dsm.shape) < nan_frac] = np.nan
    g = Grid(85000.0, 447600.0, 0.5, n, n, CRS)
    rad = 9.0
    hg = horizon_grid((dsm, g), 85012.1, 447587.9, half_width_m=2.0, spacing_m=0.5,
                      step_deg=7.5, max_distance_m=rad)
    ref = _bruteforce_grid(dsm, g, hg, rad)
    ok = hg.valid.ravel()
    assert ok.sum() > 60
    n_az = hg.az_deg.size
    np.testing.assert_allclose(hg.el_deg.reshape(-1, n_az)[ok], ref["el_deg"][ok], rtol=0,
                               atol=1e-12)
    np.testing.assert_allclose(hg.dist_m.reshape(-1, n_az)[ok], ref["dist_m"][ok], rtol=0,
                               atol=1e-12)
    np.testing.assert_array_equal(hg.edge.reshape(-1, n_az)[ok], ref["edge"][ok])


def test_seeded_grid_ties_resolve_to_nearest_cell():
    # Integer heights, a dyadic cell size and eye height, and 45-degree steps
    # (rays through cell corners): many cells tie exactly in tan(el).  The
    # nearest must win, as in the unseeded traversal and the brute force.
    rng = np.random.default_rng(5)
    n = 40
    dsm = rng.integers(0, 4, (n, n)).astype(float)
    dsm[10:14, 5:30] = 6.0
    dsm[25:27, 8:36] = 4.0
    g = Grid(85000.0, 447600.0, 0.5, n, n, CRS)
    kw = dict(step_deg=45.0, max_distance_m=8.0, observer_height_m=1.5)
    hg = horizon_grid((dsm, g), 85010.0, 447590.0, half_width_m=3.0, spacing_m=0.5, **kw)
    plain = horizon_grid((dsm, g), 85010.0, 447590.0, half_width_m=3.0, spacing_m=0.5,
                         _fast=False, **kw)
    np.testing.assert_array_equal(hg.el_deg, plain.el_deg)
    np.testing.assert_array_equal(hg.dist_m, plain.dist_m)
    _fields_equal(hg, _per_node(dsm, g, hg, **kw))
    ref = _bruteforce_grid(dsm, g, hg, 8.0)
    np.testing.assert_allclose(hg.el_deg.reshape(-1, 8), ref["el_deg"], rtol=0, atol=1e-9)
    # Along the axes both compute distances exactly, so the tied cell chosen
    # must be the same; on diagonals they differ in the last bit.
    np.testing.assert_array_equal(hg.dist_m.reshape(-1, 8)[:, ::2], ref["dist_m"][:, ::2])


@pytest.mark.parametrize("nan_frac", [0.0, 0.004])
def test_long_rays_group_skips_equal_plain_kernel(nan_frac):
    # Rays of many chunk groups (GRID_GROUP chunks each): tall towers far out
    # keep some groups in play, low ground lets whole groups be skipped.
    rng = np.random.default_rng(31)
    n = 320
    dsm = rng.uniform(0, 0.4, (n, n))
    for _ in range(40):
        r, c = rng.integers(0, n - 12, 2)
        dsm[r:r + rng.integers(3, 12), c:c + rng.integers(3, 12)] = rng.uniform(3, 60)
    if nan_frac:
        dsm[rng.random(dsm.shape) < nan_frac] = np.nan
    g = Grid(85000.0, 447600.0, 0.5, n, n, CRS)
    x, y = 85080.2, 447519.7
    dsm[158:164, 158:164] = 0.1  # keep the nodes on open ground
    kw = dict(step_deg=2.0, max_distance_m=75.0, curvature=bool(nan_frac))
    hg = horizon_grid((dsm, g), x, y, half_width_m=4, spacing_m=1.0, **kw)
    plain = horizon_grid((dsm, g), x, y, half_width_m=4, spacing_m=1.0, _fast=False, **kw)
    assert hg.valid.sum() > 60
    np.testing.assert_array_equal(hg.el_deg, plain.el_deg)
    np.testing.assert_array_equal(hg.dist_m, plain.dist_m)
    np.testing.assert_array_equal(hg.edge, plain.edge)
    _fields_equal(hg, _per_node(dsm, g, hg, **kw), hg.valid.ravel())


@pytest.mark.parametrize("fast", [True, False])
def test_grid_rays_leaving_through_dsm_corners_equal_per_node(fast):
    # 45-degree rays from cell centres leave the DSM exactly through cell
    # corners; the in-grid side cell there counts (as per node), and cells
    # touched only at max_distance_m do not (half-open range).
    rng = np.random.default_rng(41)
    n = 30
    dsm = rng.integers(0, 12, (n, n)).astype(float)
    g = Grid(85000.0, 447600.0, 0.5, n, n, CRS)
    for rad in (40.0, 2.5 * np.sqrt(2.0)):
        kw = dict(step_deg=45.0, max_distance_m=rad, observer_height_m=1.5)
        hg = horizon_grid((dsm, g), 85003.6, 447596.4, half_width_m=3.0, spacing_m=0.5,
                          _fast=fast, **kw)
        ok = hg.valid.ravel()
        assert ok.sum() > 100 and hg.edge[hg.valid].any()
        _fields_equal(hg, _per_node(dsm, g, hg, **kw), ok)
