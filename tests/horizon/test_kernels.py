"""Numba kernels against the plain-numpy / shapely brute force (``_reference``)."""

import math

import numpy as np
import pytest

from gisvis.grid import Grid
from gisvis.horizon import _kernels as K
from gisvis.horizon import _reference as R
from gisvis.horizon import compute_horizon
from gisvis.horizon.sweep import _directions

NONE = np.zeros(0, np.int64)
NOB = np.zeros((1, 1))  # no suffix block maxima: sshift 0


def _scene(seed, shape=(40, 46), res=0.5, nan_frac=0.0):
    rng = np.random.default_rng(seed)
    dsm = rng.uniform(0, 12, shape)
    # A few tall blocks so that the early exit and long rays both matter.
    for _ in range(4):
        r, c = rng.integers(0, shape[0] - 4), rng.integers(0, shape[1] - 4)
        dsm[r:r + 3, c:c + 2] = rng.uniform(15, 30)
    if nan_frac:
        dsm[rng.random(shape) < nan_frac] = np.nan
    grid = Grid(5000.0, 9000.0, res, shape[1], shape[0], "EPSG:28992")
    return dsm, grid


def _observer(dsm, grid, rng):
    # Irrational-looking offsets: no exact ties with cell corners.
    while True:
        x = grid.x0 + rng.uniform(0.2, 0.8) * grid.width * grid.res
        y = grid.y_top - rng.uniform(0.2, 0.8) * grid.height * grid.res
        r, c = int((grid.y_top - y) / grid.res), int((x - grid.x0) / grid.res)
        if np.isfinite(dsm[r, c]):
            return x, y


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("nan_frac", [0.0, 0.03, 0.4])  # 0.4: > 256 nodata cells, scan mode
def test_ray_mode_equals_bruteforce(seed, nan_frac):
    dsm, grid = _scene(seed, nan_frac=nan_frac)
    rng = np.random.default_rng(100 + seed)
    x, y = _observer(dsm, grid, rng)
    z0 = float(rng.uniform(2, 20))
    m = compute_horizon((dsm, grid), x, y, z=z0, step_deg=3, max_distance_m=12.3)
    ref = R.ray_mask(dsm, grid, x, y, z0, m.az_deg, 12.3)
    np.testing.assert_allclose(m.el_deg, ref["el_deg"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(m.dist_m, ref["dist_m"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(m.z_m, ref["z_m"], rtol=0, atol=0)
    np.testing.assert_array_equal(m.edge, ref["edge"])
    # Barrier points lie on the ray at dist_m.
    th = np.radians(m.az_deg)
    ok = np.isfinite(m.dist_m)
    np.testing.assert_allclose(m.x_m[ok], x + np.sin(th[ok]) * m.dist_m[ok], atol=1e-9)
    np.testing.assert_allclose(m.y_m[ok], y + np.cos(th[ok]) * m.dist_m[ok], atol=1e-9)


def test_ray_mode_cell_centre_corners_equal_bruteforce():
    # From a cell centre, 45-degree rays pass exactly through cell corners.
    dsm, grid = _scene(7)
    x, y = grid.xy(14, 17)
    m = compute_horizon((dsm, grid), float(x), float(y), z=9.0, step_deg=5, max_distance_m=11)
    ref = R.ray_mask(dsm, grid, float(x), float(y), 9.0, m.az_deg, 11)
    np.testing.assert_allclose(m.el_deg, ref["el_deg"], atol=1e-9)


def test_ray_mode_long_range_curvature_equals_bruteforce():
    dsm, grid = _scene(3, shape=(40, 40), res=50.0)
    dsm *= 3
    rng = np.random.default_rng(5)
    x, y = _observer(dsm, grid, rng)
    for z0 in (5.0, 200.0):  # below and above most cells: both branches
        m = compute_horizon((dsm, grid), x, y, z=z0, step_deg=10, max_distance_m=1500,
                            curvature=True, refraction_coeff=0.13)
        ref = R.ray_mask(dsm, grid, x, y, z0, m.az_deg, 1500, curvature=True)
        np.testing.assert_allclose(m.el_deg, ref["el_deg"], atol=1e-9)
        np.testing.assert_allclose(m.dist_m, ref["dist_m"], atol=1e-6)


def test_early_exit_is_exact():
    dsm, grid = _scene(4)
    x, y = _observer(dsm, grid, np.random.default_rng(9))
    v, u = grid.rowcol(x, y)
    de, dn = _directions(np.radians(np.arange(0, 360, 7.0)))
    for k in range(de.size):
        fast = K.trace_ray(dsm, u, v, 3.0, grid.res, de[k], dn[k], 40.0,
                           np.nanmax(dsm) - 3.0, 0.0, False, NONE, NONE, -1)
        # hmax = +inf disables the early exit.
        slow = K.trace_ray(dsm, u, v, 3.0, grid.res, de[k], dn[k], 40.0, np.inf, 0.0, False,
                           NONE, NONE, -1)
        assert fast[:3] == slow[:3]


@pytest.mark.parametrize("seed", [0, 1])
def test_sector_mode_equals_shapely_bruteforce(seed):
    dsm, grid = _scene(seed, shape=(24, 26), nan_frac=0.02)
    rng = np.random.default_rng(200 + seed)
    x, y = _observer(dsm, grid, rng)
    z0 = float(rng.uniform(2, 20))
    m = compute_horizon((dsm, grid), x, y, z=z0, step_deg=15, max_distance_m=9.1, mode="sector")
    ref = [R.sector_horizon(dsm, grid, x, y, z0, a, 15, 9.1) for a in m.az_deg]
    np.testing.assert_allclose(m.el_deg, [r["el_deg"] for r in ref], atol=1e-9)
    np.testing.assert_allclose(m.dist_m, [r["dist_m"] for r in ref], atol=1e-9)


def test_sector_is_limit_of_dense_subrays():
    dsm, grid = _scene(5, shape=(24, 26))
    x, y = _observer(dsm, grid, np.random.default_rng(11))
    step = 10.0
    m = compute_horizon((dsm, grid), x, y, z=6.0, step_deg=step, max_distance_m=9.0, mode="sector")
    for k, az in enumerate(m.az_deg[::3]):
        sub = az - step / 2 + (np.arange(64) + 0.5) * step / 64
        rays = R.ray_mask(dsm, grid, x, y, 6.0, sub, 9.0)["el_deg"]
        sector = m.el_deg[3 * k]
        assert np.all(sector >= rays - 1e-9)
        assert sector - rays.max() < 0.5  # dense rays approach the sector from below


def test_offset_table_equals_trace_ray():
    dsm, grid = _scene(6, shape=(50, 50))
    de, dn = _directions(np.radians(np.arange(0, 360, 2.5)))
    start, dcol, drow, tin, tout = K.build_offset_table(de, dn, 18.0)
    rows = np.array([25, 3, 47], np.int64)
    cols = np.array([25, 40, 2], np.int64)
    zs = np.array([7.0, 20.0, 1.0])
    n, n_az = 3, de.size
    outs = [np.full((n, n_az), np.nan) for _ in range(2)]
    edge = np.zeros((n, n_az), bool)
    hmax = float(dsm.max())
    K.grid_rays(dsm, rows, cols, zs, grid.res, de, dn, start, dcol, drow, tin, tout, 18.0,
                hmax, 0.0, False, *outs, edge)
    for i in range(n):
        for k in range(n_az):
            t, d, h, e = K.trace_ray(dsm, cols[i] + 0.5, rows[i] + 0.5, zs[i], grid.res, de[k],
                                     dn[k], 18.0, hmax - zs[i], 0.0, False, NONE, NONE, -1)
            assert abs(outs[0][i, k] - t) <= 1e-12 * max(1, abs(t))
            assert e == edge[i, k]


def test_360_equals_0():
    dsm, grid = _scene(8)
    x, y = _observer(dsm, grid, np.random.default_rng(3))
    v, u = grid.rowcol(x, y)
    de, dn = _directions(np.radians(np.array([0.0, 360.0, 720.0])))
    res = [K.trace_ray(dsm, u, v, 4.0, grid.res, de[k], dn[k], 30.0, 30.0, 0.0, False, NONE,
                       NONE, -1)
           for k in range(3)]
    assert res[0] == res[1] == res[2]
    r0 = R.ray_horizon(dsm, grid, x, y, 4.0, 0.0, 15.0)
    r360 = R.ray_horizon(dsm, grid, x, y, 4.0, 360.0, 15.0)
    assert r0 == r360


@pytest.mark.parametrize("xy", [(5012.0, 8991.3), (5010.7, 8990.0), (5012.0, 8990.0)])
def test_observer_on_cell_edges_equals_bruteforce(xy):
    # On an edge or corner every cell containing the observer is skipped, and
    # rays along a grid line see the cells on both sides (closed cells).
    dsm, grid = _scene(9)
    m = compute_horizon((dsm, grid), *xy, z=8.0, step_deg=5, max_distance_m=10)
    ref = R.ray_mask(dsm, grid, *xy, 8.0, m.az_deg, 10)
    np.testing.assert_allclose(m.el_deg, ref["el_deg"], atol=1e-7)
    np.testing.assert_array_equal(m.edge, ref["edge"])
    s = compute_horizon((dsm, grid), *xy, z=8.0, step_deg=15, max_distance_m=8, mode="sector")
    sref = [R.sector_horizon(dsm, grid, *xy, 8.0, a, 15, 8)["el_deg"] for a in s.az_deg]
    np.testing.assert_allclose(s.el_deg, sref, atol=1e-7)


# ------------------------------------------------ pruned (fast) kernels == plain ones

def _pyramid(dsm):
    from gisvis.horizon.sweep import _pyramid_levels

    return K.build_pyramid(dsm, _pyramid_levels(dsm.shape))


def test_pyramid_equals_numpy_block_maxima():
    rng = np.random.default_rng(21)
    dsm = rng.uniform(-5, 30, (37, 50))
    dsm[rng.random(dsm.shape) < 0.05] = np.nan
    dsm[:4, :4] = np.nan  # an all-nodata block
    hmx, nanf, off, nr, nc, n_nan = _pyramid(dsm)
    assert n_nan == np.isnan(dsm).sum()
    for lv in range(1, off.size):
        b = 1 << lv
        for br in range(nr[lv]):
            for bc in range(nc[lv]):
                blk = dsm[br * b:(br + 1) * b, bc * b:(bc + 1) * b]
                i = off[lv] + br * nc[lv] + bc
                want = np.nanmax(blk) if np.isfinite(blk).any() else -np.inf
                assert hmx[i] == want
                assert nanf[i] == np.isnan(blk).any()


def _sectors(dsm, u, v, z0, res, step_deg, rad, a, fast):
    import math

    n = int(round(360 / step_deg))
    outs = [np.empty(n) for _ in range(5)]
    edge = np.zeros(n, bool)
    hmax = float(np.nanmax(dsm))
    if fast:
        hmx, nanf, off, nr, nc, _ = _pyramid(dsm)
        K.sector_station_fast(dsm, hmx, nanf, off, nr, nc, u, v, z0, res, 0.1,
                              math.radians(step_deg), n, rad, hmax, a, *outs, edge)
    else:
        K.sector_station(dsm, u, v, z0, res, 0.1, math.radians(step_deg), n, rad, hmax, a,
                         bool(np.isnan(dsm).any()), *outs, edge)
    return outs, edge


@pytest.mark.parametrize("seed", range(6))
def test_pruned_sector_walk_equals_plain(seed):
    # Random scenes with nodata, observers on cell centres / edges, curvature:
    # pruning by the pyramid and the boundary-ray seeds changes nothing.
    rng = np.random.default_rng(300 + seed)
    shape = tuple(rng.integers(8, 60, 2))
    dsm = rng.uniform(0, 12, shape)
    dsm[rng.random(shape) < [0.0, 0.05, 0.3][seed % 3]] = np.nan
    for _ in range(3):
        r, c = rng.integers(0, shape[0] - 3), rng.integers(0, shape[1] - 3)
        dsm[r:r + 3, c:c + 2] = rng.uniform(15, 40)
    res = [0.5, 1.0][seed % 2]
    for trial in range(4):
        u = rng.uniform(1, shape[1] - 1)
        v = rng.uniform(1, shape[0] - 1)
        if trial == 1:
            u, v = np.floor(u) + 0.5, np.floor(v) + 0.5
        elif trial == 2:
            u = float(np.floor(u))
        if np.isnan(dsm[int(v), int(u)]):
            continue
        step = [1.0, 5.0, 15.0, 90.0][trial]
        a = 1e-3 if trial == 3 else 0.0
        z0 = float(rng.uniform(0, 20))
        rad = float(rng.uniform(2, 40)) * res
        (ft, fd, fe, fn, fh), fedge = _sectors(dsm, u, v, z0, res, step, rad, a, True)
        (pt, pd, pe, pn, ph), pedge = _sectors(dsm, u, v, z0, res, step, rad, a, False)
        np.testing.assert_array_equal(fedge, pedge)
        for f, p in ((ft, pt), (fd, pd), (fe, pe), (fn, pn), (fh, ph)):
            np.testing.assert_allclose(f, p, rtol=0, atol=1e-12)


def test_pruned_sector_ties_pick_the_plain_walks_cell():
    # Integer heights: many cells tie exactly (e.g. all below the eye at the
    # range); the barrier point is still the one the ring walk keeps.
    rng = np.random.default_rng(8)
    dsm = rng.integers(0, 6, (30, 34)).astype(float)
    for u, v in ((12.3, 14.6), (15.5, 15.5), (20.0, 9.25)):
        for step in (5.0, 20.0):
            f, fe = _sectors(dsm, u, v, 7.0, 1.0, step, 9.0, 0.0, True)
            p, pe = _sectors(dsm, u, v, 7.0, 1.0, step, 9.0, 0.0, False)
            np.testing.assert_array_equal(fe, pe)
            np.testing.assert_allclose(f[0], p[0], rtol=0, atol=1e-12)
            np.testing.assert_allclose(f[1], p[1], rtol=0, atol=1e-12)
            # x/y may only differ between exactly tied, mirror-image cells.
            same = np.isclose(f[2], p[2], atol=1e-12) & np.isclose(f[3], p[3], atol=1e-12)
            assert same.mean() > 0.9


@pytest.mark.parametrize("nan_frac", [0.0, 0.002, 0.1, 1.0])
def test_block_prep_and_nodata_list_equal_numpy(nan_frac):
    # One pass: block maxima of the finite cells and per-block counts of the
    # non-finite ones; the nodata list reads only counted blocks, row by row.
    rng = np.random.default_rng(41)
    for shape, shift in (((37, 50), 2), ((64, 64), 5), ((5, 70), 4), ((100, 33), 5)):
        dsm = rng.uniform(-5, 30, shape)
        dsm[rng.random(shape) < nan_frac] = np.nan
        if nan_frac:
            dsm[:4, :4] = np.nan  # an all-nodata block at shift 2
            dsm[0, 1] = np.inf
            dsm[-1, -1] = -np.inf
        bm, bcnt = K.block_prep(dsm, shift)
        b = 1 << shift
        assert bm.shape == bcnt.shape == (-(-shape[0] // b), -(-shape[1] // b))
        for br in range(bm.shape[0]):
            for bc in range(bm.shape[1]):
                blk = dsm[br * b:(br + 1) * b, bc * b:(bc + 1) * b]
                fin = blk[np.isfinite(blk)]
                assert bm[br, bc] == (fin.max() if fin.size else -np.inf)
                assert bcnt[br, bc] == (~np.isfinite(blk)).sum()
        rr, cc, n_inf = K.block_nodata_cells(dsm, shift, bcnt)
        er, ec = np.nonzero(~np.isfinite(dsm))
        np.testing.assert_array_equal(rr, er)
        np.testing.assert_array_equal(cc, ec)
        assert n_inf == np.isinf(dsm).sum()
        if not np.isinf(dsm).any():
            nr, nc = K.nan_cells(dsm, int(np.isnan(dsm).sum()))
            np.testing.assert_array_equal(rr, nr)
            np.testing.assert_array_equal(cc, nc)


def _rays(dsm, us, vs, zs, res, de, dn, t_max, hmax, a, sbm, sshift, seeded=False,
          parallel=False):
    n = us.size
    outs = [np.full((n, de.size), np.nan) for _ in range(5)] + [np.zeros((n, de.size), bool)]
    nan = np.isnan(dsm)
    nan_r, nan_c = (np.ascontiguousarray(v, dtype=np.int64) for v in np.nonzero(nan))
    kern = K.batch_rays if parallel else K.batch_rays_serial
    kern(dsm, us, vs, zs, res, de[None, :], dn[None, :], np.zeros(n, np.int64), t_max, hmax, a,
         bool(nan.any()), nan_r, nan_c, sbm, sshift, seeded, *outs)
    return outs


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("nan_frac", [0.0, 0.01, 0.3])  # 0.3: > 256 nodata cells, scan mode
def test_suffix_bounded_exit_equals_unbounded(seed, nan_frac):
    # Sloped ground with tall thin spikes: the per-ray block bound stops rays
    # far sooner than the global maximum; results must not change at all.
    rng = np.random.default_rng(300 + seed)
    shape = (90, 110)
    rr, cc = np.mgrid[0:shape[0], 0:shape[1]]
    dsm = 0.3 * rr + rng.uniform(0, 2, shape)
    for _ in range(6):
        r, c = rng.integers(0, shape[0]), rng.integers(0, shape[1])
        dsm[r, c] = rng.uniform(40, 90)
    dsm[rng.random(shape) < nan_frac] = np.nan
    dsm[40:43, 50:53] = np.nan
    res = 0.5
    de, dn = _directions(np.radians(np.arange(0, 360, 2.5)))
    # Cell centres (rays through corners and along grid lines) and random points.
    us = np.concatenate([[55.5, 20.5, 55.0], rng.uniform(5, 105, 9)])
    vs = np.concatenate([[45.5, 70.5, 45.0], rng.uniform(5, 85, 9)])
    zs = rng.uniform(0, 60, us.size)
    zs[0] = 200.0  # above everything
    hmax = float(np.nanmax(dsm))
    for a in (0.0, 0.02):  # with curvature (exaggerated) too
        ref = _rays(dsm, us, vs, zs, res, de, dn, 70.0, np.inf, a, NOB, 0)  # no exit
        glob = _rays(dsm, us, vs, zs, res, de, dn, 70.0, hmax, a, NOB, 0)
        for shift in (1, 3, 5):
            sbm, _ = K.block_prep(dsm, shift)
            got = _rays(dsm, us, vs, zs, res, de, dn, 70.0, hmax, a, sbm, shift)
            seeded = _rays(dsm, us, vs, zs, res, de, dn, 70.0, hmax, a, sbm, shift, True)
            for g, w, q, sd in zip(got, ref, glob, seeded):
                np.testing.assert_array_equal(g, w)
                np.testing.assert_array_equal(g, q)
                np.testing.assert_array_equal(sd, w)


def _window_max_brute(a, w, w_cols=None):
    ref = np.full(a.shape, -np.inf)
    for r in range(a.shape[0]):
        for c in range(a.shape[1]):
            blk = a[r:r + w, c:c + (w if w_cols is None else w_cols)]
            if np.isfinite(blk).any():
                ref[r, c] = np.nanmax(blk)
    return ref


@pytest.mark.parametrize("shape, pad", [((29, 41), 0), ((29, 41), 5), ((3, 2), 1), ((40, 7), 30)])
def test_window_max_shapes_equal_brute_force_rounded_up(shape, pad):
    rng = np.random.default_rng(shape[0] + pad)
    a = rng.normal(scale=100.0, size=shape)  # float64 values off the float32 grid
    a[rng.random(shape) < 0.1] = np.nan
    a[0, 0] = 2.5  # exact in float32: must stay exact
    padded = np.pad(a, pad, constant_values=np.nan)
    shapes = np.array([(1, 1), (3, 12), (12, 3), (7, 7), (32, 5), (2, 32), (12, 12), (27, 27),
                       (41, 41), (83, 3)], np.int64)
    out = K.window_max_shapes(a, pad, shapes)
    assert out.dtype == np.float32 and out.shape == (len(shapes),) + padded.shape
    for s, (h, w) in enumerate(shapes):
        ref = _window_max_brute(padded, h, w)
        got = out[s].astype(np.float64)
        np.testing.assert_array_equal(np.isneginf(got), np.isneginf(ref))
        fin = np.isfinite(ref)
        # The smallest float32 at or above the float64 maximum.
        assert np.all(got[fin] >= ref[fin])
        below = np.nextafter(out[s], np.float32(-np.inf)).astype(np.float64)
        assert np.all(below[fin] < ref[fin])
    assert out[0, pad, pad] == 2.5


def test_window_max_shapes_rejects_empty_shapes():
    with pytest.raises(ValueError, match="1 x 1"):
        K.window_max_shapes(np.zeros((4, 4)), 0, np.array([(3, 0)], np.int64))


def test_chunk_boxes_hold_their_cells():
    de, dn = _directions(np.radians(np.arange(0, 360, 0.7)))
    start, dcol, drow, tin, tout = K.build_offset_table(de, dn, 40.0)
    cstart, cbr, cbc, csh = K.chunk_boxes(start, drow, dcol)
    ch = K.GRID_CHUNK
    areas = K.GRID_SHAPES[:, 0] * K.GRID_SHAPES[:, 1]
    for k in range(de.size):
        for q in range(cstart[k + 1] - cstart[k]):
            g = cstart[k] + q
            sl = slice(start[k] + q * ch, min(start[k] + (q + 1) * ch, start[k + 1]))
            assert sl.start < sl.stop
            assert np.all((drow[sl] >= cbr[g]) & (drow[sl] < cbr[g] + ch))
            assert np.all((dcol[sl] >= cbc[g]) & (dcol[sl] < cbc[g] + ch))
            # The chunk's own window shape holds its cells, and no smaller one does.
            n_r, n_c = K.GRID_SHAPES[csh[g]]
            assert np.all((drow[sl] < cbr[g] + n_r) & (dcol[sl] < cbc[g] + n_c))
            span_r = drow[sl].max() - cbr[g] + 1
            span_c = dcol[sl].max() - cbc[g] + 1
            fits = (K.GRID_SHAPES[:, 0] >= span_r) & (K.GRID_SHAPES[:, 1] >= span_c)
            assert areas[csh[g]] == areas[fits].min()
            assert drow[sl].min() == cbr[g] and dcol[sl].min() == cbc[g]
        assert start[k] + (cstart[k + 1] - cstart[k]) * ch >= start[k + 1]
    # On a 1-degree table almost every chunk gets a window well below the square.
    de, dn = _directions(np.radians(np.arange(360.0)))
    start, dcol, drow, _, _ = K.build_offset_table(de, dn, 600.0)
    csh = K.chunk_boxes(start, drow, dcol)[3]
    assert np.mean(areas[csh] <= 50) > 0.99


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("nan_frac", [0.0, 0.01, 0.3])  # 0.3: > 256 nodata cells, scan mode
def test_seeded_rays_equal_unseeded_bit_for_bit(seed, nan_frac):
    # Each ray starts from a lower bound taken at the previous azimuth's
    # obstruction distance and then steps over suffix entries that cannot
    # win; every output must equal the plain traversal (no early exit, no
    # seed) exactly.  Quantised heights at cell-centre and corner stations
    # make exact ties (nearest cell wins) common.
    rng = np.random.default_rng(500 + seed)
    shape = (96, 104)
    rr, _ = np.mgrid[0:shape[0], 0:shape[1]]
    dsm = np.round(0.02 * rr + rng.uniform(0, 1, shape))  # rising ground, integer heights
    for _ in range(25):
        r, c = rng.integers(0, shape[0] - 8, 2)
        dsm[r:r + rng.integers(1, 8), c:c + rng.integers(1, 8)] = float(rng.integers(3, 25))
    dsm[rng.random(shape) < nan_frac] = np.nan
    dsm[30:33, 60:62] = np.nan
    res = 0.5
    de, dn = _directions(np.radians(np.arange(0, 360, 1.5)))
    us = np.concatenate([[50.5, 20.5, 50.0, 71.0], rng.uniform(5, 99, 8)])
    vs = np.concatenate([[45.5, 70.5, 45.0, 20.0], rng.uniform(5, 91, 8)])
    zs = np.concatenate([[1.0, 2.0, 1.5, 4.0], rng.uniform(0, 12, 8)])  # some on the plateaus
    hmax = float(np.nanmax(dsm))
    for a in (0.0, 0.02):
        plain = _rays(dsm, us, vs, zs, res, de, dn, 80.0, np.inf, a, NOB, 0)
        if a == 0.0:
            plain0 = plain
        for shift in (2, 5):
            sbm, _ = K.block_prep(dsm, shift)
            for par in (False, True):
                got = _rays(dsm, us, vs, zs, res, de, dn, 80.0, hmax, a, sbm, shift, True, par)
                for g, w in zip(got, plain):
                    np.testing.assert_array_equal(g, w)
    # and the plain traversal against the brute force
    grid = Grid(0.0, shape[0] * res, res, shape[1], shape[0], None)
    for i in (0, 4):
        ref = R.ray_mask(dsm, grid, us[i] * res, (shape[0] - vs[i]) * res, zs[i],
                         np.arange(0, 360, 1.5), 40.0)
        np.testing.assert_allclose(np.degrees(np.arctan(plain0[0][i])), ref["el_deg"],
                                   atol=1e-9)
        np.testing.assert_array_equal(plain0[5][i], ref["edge"])


def test_ray_seed_is_a_strict_lower_bound():
    # _ray_seed's value is strictly below the traversal's value of some cell
    # of the same ray, so the seeded maximum is never above the true one.
    rng = np.random.default_rng(8)
    dsm = rng.uniform(0, 20, (60, 60))
    for k in range(200):
        u, v = rng.uniform(10, 50, 2)
        az = rng.uniform(0, 2 * np.pi)
        du, dv = np.sin(az), -np.cos(az)
        t = rng.uniform(0.1, 30)
        z0 = rng.uniform(0, 25)
        s = K._ray_seed(dsm, u, v, du, dv, z0, 0.5, t, 40.0, 0.0)
        full = K.trace_ray(dsm, u, v, z0, 0.5, du, -dv, 40.0, np.inf, 0.0, False, NONE, NONE,
                           -1)
        assert s < full[0] or s == -np.inf


@pytest.mark.parametrize("nan_frac", [0.0, 0.05, 0.4])  # 0.4: > 256 nodata cells, scan mode
def test_exit_corner_side_cell_on_every_kernel_path(nan_frac):
    # Rays from cell corners leave the DSM through corners of its edge; the
    # in-grid side cell there is touched at the corner point and must count
    # on every path (plain, suffix bound, suffix steps, seeds), also when it
    # lies in another suffix block than the last cell crossed (column 24: a
    # block boundary for shifts 1-3).
    rng = np.random.default_rng(41)
    shape = (24, 40)
    rr, cc = np.mgrid[0:shape[0], 0:shape[1]]
    dsm = 5.0 - 0.2 * (rr + cc) + rng.uniform(0, 0.1, shape)
    dsm[rng.random(shape) < nan_frac] = np.nan
    dsm[23, 24] = dsm[23, 23] + 0.3 if np.isfinite(dsm[23, 23]) else 0.0
    dsm[8, 8] = dsm[8, 7] = dsm[7, 8] = dsm[7, 7] = 1.0  # the observer's cells
    res = 0.5
    grid = Grid(0.0, shape[0] * res, res, shape[1], shape[0], "EPSG:28992")
    az = np.arange(0, 360, 45.0)
    de, dn = _directions(np.radians(az))
    us = np.array([8.0, 8.0, 30.0, 16.0])
    vs = np.array([8.0, 12.0, 20.0, 4.0])
    zs = np.array([6.0, 3.0, 2.0, -1.0])
    for t_max in (80.0, 16 * np.sqrt(2)):  # past the edge / ending on the exit corner
        refs = [R.ray_mask(dsm, grid, u * res, grid.y_top - v * res, z, az, t_max * res)
                for u, v, z in zip(us, vs, zs)]
        hmax = float(np.nanmax(dsm))
        variants = [_rays(dsm, us, vs, zs, res, de, dn, t_max, hmax, 0.0, NOB, 0)]
        for shift in (1, 3, 5):
            sbm, _ = K.block_prep(dsm, shift)
            variants.append(_rays(dsm, us, vs, zs, res, de, dn, t_max, hmax, 0.0, sbm, shift))
            variants.append(_rays(dsm, us, vs, zs, res, de, dn, t_max, hmax, 0.0, sbm, shift,
                                  True))
        for got in variants:
            tan, dist, _, _, h, edge = got
            for i, ref in enumerate(refs):
                np.testing.assert_allclose(np.degrees(np.arctan(tan[i])), ref["el_deg"],
                                           atol=1e-9)
                np.testing.assert_allclose(dist[i], ref["dist_m"], atol=1e-9)
                np.testing.assert_array_equal(h[i], ref["z_m"])
                np.testing.assert_array_equal(edge[i], ref["edge"])
        # The plain traversal with the nodata list.
        nan = np.isnan(dsm)
        nr, nc = (np.ascontiguousarray(v, dtype=np.int64) for v in np.nonzero(nan))
        n_nan = nr.size if nr.size <= 256 else -1
        dummy = np.zeros(1)
        for i in range(us.size):
            for k in range(az.size):
                # trace: rays along grid lines (0, 90, ...) see both sides.
                t, d, h, e = K.trace(dsm, us[i], vs[i], zs[i], res, de[k], dn[k], t_max,
                                     hmax - zs[i], 0.0, bool(nan.any()), nr, nc, n_nan,
                                     NOB, 0, dummy, dummy, dummy, -1.0)
                assert math.degrees(math.atan(t)) == pytest.approx(
                    refs[i]["el_deg"][k], abs=1e-9)
                assert e == refs[i]["edge"][k]
    # The first observer's 135-degree ray: the side cell (23, 24) sets it.
    ref = R.ray_horizon(dsm, grid, 8 * res, grid.y_top - 8 * res, 6.0, 135.0, 40.0)
    if np.isfinite(dsm[23, 24]):
        assert ref["z_m"] == dsm[23, 24]
        assert ref["dist_m"] == pytest.approx(16 * np.sqrt(2) * res, abs=1e-9)


@pytest.mark.parametrize("n", [7, 1 << 14, (1 << 14) + 5, 200_003])  # serial and threaded
def test_tan_to_deg_equals_math(n):
    rng = np.random.default_rng(n)
    t = rng.standard_normal(n) * rng.choice([1e-3, 0.3, 30.0], n)
    t[:5] = [-np.inf, np.inf, 0.0, -0.0, np.nan]
    ref = np.array([math.degrees(math.atan(v)) for v in t])
    got = t.copy()
    K.tan_to_deg(got)
    np.testing.assert_array_equal(got, ref)  # bit for bit, NaN stays NaN
    assert got[0] == -90.0 and got[1] == 90.0


@pytest.mark.parametrize("n_az, n", [(1, 1), (360, 13), (7, 3721)])  # partial 8-node blocks
def test_az_to_node_major_equals_transpose(n_az, n):
    rng = np.random.default_rng(n)
    tan = rng.standard_normal((n_az, n)) * 3.0
    tan.flat[:3] = [-np.inf, np.nan, 0.0][:tan.size]
    dist = rng.uniform(0.0, 300.0, (n_az, n))
    edge = rng.random((n_az, n)) < 0.5
    el = np.full((n, n_az), -1.0)
    d = np.full((n, n_az), -1.0)
    e = np.zeros((n, n_az), bool)
    K.az_to_node_major(tan, dist, edge, el, d, e)
    ref = np.array([[math.degrees(math.atan(v)) for v in row] for row in tan.T])
    np.testing.assert_array_equal(el, ref)  # the same conversion as tan_to_deg, bit for bit
    np.testing.assert_array_equal(d, dist.T)
    np.testing.assert_array_equal(e, edge.T)
