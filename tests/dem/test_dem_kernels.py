"""The numba kernels against plain-numpy brute force."""

import numpy as np
import pytest

from gisvis.dem import _kernels as K
from gisvis.dem import build_tin, tin_to_raster, points_to_dem, dedup_points
from gisvis.grid import aligned_grid, Grid

from dem_reference import X0, Y0, brute_force_tin_raster


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tin_kernel_equals_brute_force_on_random_cloud(seed):
    rng = np.random.default_rng(seed)
    n = 300
    x = X0 + rng.random(n) * 20
    y = Y0 + rng.random(n) * 15
    z = rng.normal(10, 3, n)
    tin = build_tin(x, y, z)
    grid = aligned_grid(x.min(), y.min(), x.max(), y.max(), 0.5)
    got = tin_to_raster(tin, grid)
    ref = brute_force_tin_raster(tin.vertices[:, 0], tin.vertices[:, 1], tin.vertices[:, 2],
                                 tin.triangles, grid)
    assert np.array_equal(np.isnan(got), np.isnan(ref))
    np.testing.assert_allclose(got, ref, atol=1e-9, rtol=0)
    assert np.isfinite(got).mean() > 0.8


def _lattice_tin(res_lattice=1.0, n=8, offset=0.0):
    g = np.mgrid[0:n + 1, 0:n + 1].reshape(2, -1).T * res_lattice + offset
    x, y = X0 + g[:, 0], Y0 + g[:, 1]
    z = 2.0 * g[:, 0] - 0.5 * g[:, 1] + 3.0
    return x, y, z


def test_every_centre_has_exactly_one_owner_on_a_lattice():
    # A square lattice is fully degenerate (every square cocircular) and puts cell
    # centres exactly on diagonals and on vertices: the tie rule must give each
    # centre inside the hull exactly one triangle.
    for res, offset in [(0.5, 0.0), (1.0, 0.5), (0.25, 0.0)]:
        x, y, z = _lattice_tin(offset=offset)
        tin = build_tin(x, y, z, origin=(X0, Y0))
        grid = Grid(X0 + 0.0, Y0 + 9.0, res, int(9 / res), int(9 / res))
        u, v = tin.local_xy()
        counts = np.zeros(grid.shape, int)
        empty = np.zeros((0, 0), np.int32)
        col0 = (grid.x0 - X0) / res
        row_top = (grid.y_top - Y0) / res
        for t in range(len(tin)):
            one = K._rasterize_tin_serial(u, v, tin.vertices[:, 2], tin.triangles[t:t + 1],
                                          tin.boundary[t:t + 1], col0, row_top, res,
                                          grid.height, grid.width, empty)
            counts += np.isfinite(one)
        xs, ys = grid.cell_centers()
        cx, cy = np.meshgrid(xs - X0, ys - Y0)
        lo, hi = offset, offset + 8.0
        strictly_inside = (cx > lo) & (cx < hi) & (cy > lo) & (cy < hi)
        outside = (cx < lo) | (cx > hi) | (cy < lo) | (cy > hi)
        on_hull = ~strictly_inside & ~outside
        assert (counts[strictly_inside] == 1).all(), (res, offset)
        assert (counts[outside] == 0).all()
        # hull edges have a single triangle and are inclusive: gridded input keeps
        # its outer rows (several claimants only at hull vertices, same value)
        assert (counts[on_hull] >= 1).all()
        dem = tin_to_raster(tin, grid)
        cz = 2.0 * cx - 0.5 * cy + 3.0
        ok = ~outside
        np.testing.assert_allclose(dem[ok], cz[ok], atol=1e-12, rtol=0)
        assert np.isnan(dem[outside]).all()


def test_result_independent_of_triangle_order_and_rotation(rng):
    x = X0 + rng.random(200) * 10
    y = Y0 + rng.random(200) * 10
    z = rng.random(200)
    tin = build_tin(x, y, z)
    grid = aligned_grid(x.min(), y.min(), x.max(), y.max(), 0.25)
    ref = tin_to_raster(tin, grid)
    tri = tin.triangles[rng.permutation(len(tin))]
    tri = np.roll(tri, 1, axis=1)[:, ::-1].copy()  # rotate and flip orientation
    shuffled = type(tin)(tin.vertices, np.ascontiguousarray(tri), tin.crs, tin.origin)
    assert np.array_equal(tin_to_raster(shuffled, grid), ref, equal_nan=True)


def test_boundary_bits_from_triangles_match_triangle_neighbours(rng):
    from gisvis.dem.tin import boundary_from_triangles
    x, y, z = rng.random(500), rng.random(500), rng.random(500)
    for me in (None, 0.08):
        tin = build_tin(x, y, z, max_edge_m=me)
        assert np.array_equal(boundary_from_triangles(tin.triangles), tin.boundary)
        if me is None:  # hull edges: as many as hull vertices
            from scipy.spatial import ConvexHull
            n_b = sum(int(b).bit_count() for b in tin.boundary)
            assert n_b == len(ConvexHull(tin.vertices[:, :2]).vertices)


def test_parallel_and_serial_kernels_agree(rng):
    x = rng.random(5000) * 100
    y = rng.random(5000) * 100
    z = rng.random(5000)
    tin = build_tin(x, y, z, origin=(0.0, 0.0))
    u, v = tin.local_xy()
    e = np.zeros((0, 0), np.int32)
    a = K._rasterize_tin(u, v, tin.vertices[:, 2], tin.triangles, tin.boundary, 0.0, 200.0,
                         0.5, 200, 200, e)
    b = K._rasterize_tin_serial(u, v, tin.vertices[:, 2], tin.triangles, tin.boundary, 0.0,
                                200.0, 0.5, 200, 200, e)
    assert np.array_equal(a, b, equal_nan=True)


def test_max_equals_numpy_groupby_max(rng):
    n = 4000  # ~1.7 points per cell: some cells stay empty
    x = X0 + rng.random(n) * 30
    y = Y0 + rng.random(n) * 20
    z = rng.normal(5, 2, n)
    dem, grid = points_to_dem((x, y, z), res_m=0.5, method="max")
    col = np.floor((x - grid.x0) / grid.res).astype(int)
    row = np.floor((grid.y_top - y) / grid.res).astype(int)
    ref = np.full(grid.shape, -np.inf)
    np.maximum.at(ref, (row, col), z)
    ref[np.isinf(ref)] = np.nan
    assert np.array_equal(dem, ref, equal_nan=True)
    assert np.isnan(dem).any() and np.isfinite(dem).mean() > 0.7


@pytest.mark.parametrize("how, ufunc", [("max", np.maximum), ("min", np.minimum), ("mean", None)])
def test_dedup_equals_numpy_unique_reference(rng, how, ufunc):
    n = 5000
    # 1 cm quantised coordinates: many exact duplicates, as in LAS files.
    x = X0 + rng.integers(0, 300, n) * 0.01
    y = Y0 + rng.integers(0, 300, n) * 0.01
    z = rng.normal(size=n)
    dx, dy, dz = dedup_points(x, y, z, how)
    keys, first, inv = np.unique(np.column_stack((x, y)), axis=0, return_index=True,
                                 return_inverse=True)
    inv = inv.ravel()
    if ufunc is None:
        ref = np.bincount(inv, weights=z) / np.bincount(inv)
    else:
        ref = np.full(len(keys), np.inf if how == "min" else -np.inf)
        ufunc.at(ref, inv, z)
    order = np.argsort(first)  # dedup keeps first occurrences in input order
    assert np.array_equal(dx, keys[order, 0]) and np.array_equal(dy, keys[order, 1])
    np.testing.assert_allclose(dz, ref[order], rtol=0, atol=1e-12)
    assert dx.size < n


def test_dedup_treats_negative_zero_as_zero():
    x = np.array([0.0, -0.0, 1.0, 0.0])
    y = np.array([0.0, 0.0, 0.0, 1.0])
    z = np.array([1.0, 5.0, 2.0, 3.0])
    dx, dy, dz = dedup_points(x, y, z, "max")
    assert dx.size == 3 and dz[0] == 5.0
