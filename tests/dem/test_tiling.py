"""Tiled and multi-process runs equal the single untiled run exactly."""

import numpy as np
import pytest

from gisvis.dem import points_to_dem
from gisvis.dem.build import CloudExtent, TileEngine, _tiles, _hull_vertices, _in_hull

from dem_reference import X0, Y0


def _cloud(rng, n, w=60.0, h=45.0, quantum=None):
    x = X0 + rng.random(n) * w
    y = Y0 + rng.random(n) * h
    if quantum:  # LAS-like integer coordinates: exact duplicates, cocircular sets possible
        x = np.round(x / quantum) * quantum
        y = np.round(y / quantum) * quantum
    z = 5 + 3 * np.sin((x - X0) / 4) + rng.normal(0, 0.2, n)
    return x, y, z


@pytest.mark.parametrize("max_edge_m", [None, 1.5, 4.0])
@pytest.mark.parametrize("tile", [7.0, 16.5])
def test_tiles_equal_untiled_exactly(rng, max_edge_m, tile):
    x, y, z = _cloud(rng, 6000)
    full, grid = points_to_dem((x, y, z), max_edge_m=max_edge_m, workers=1)
    tiled, g2 = points_to_dem((x, y, z), max_edge_m=max_edge_m, tile_size_m=tile, workers=1)
    assert g2 == grid
    assert np.array_equal(tiled, full, equal_nan=True)
    assert np.isfinite(full).mean() > 0.5


def test_tiles_equal_untiled_with_holes_and_sparse_areas(rng):
    x, y, z = _cloud(rng, 8000, 80, 80)
    keep = ~(((x - X0 - 40) ** 2 + (y - Y0 - 30) ** 2) < 100)  # a pond without returns
    keep &= ~((x - X0 > 60) & (rng.random(x.size) < 0.9))      # a sparse strip
    x, y, z = x[keep], y[keep], z[keep]
    for me in (None, 3.0):
        full, _ = points_to_dem((x, y, z), max_edge_m=me, workers=1)
        tiled, _ = points_to_dem((x, y, z), max_edge_m=me, tile_size_m=12, workers=1)
        assert np.array_equal(tiled, full, equal_nan=True)


def test_two_processes_equal_one(rng):
    x, y, z = _cloud(rng, 30000, 100, 80)
    for me in (None, 2.0):
        one, _ = points_to_dem((x, y, z), max_edge_m=me, workers=1)
        two, _ = points_to_dem((x, y, z), max_edge_m=me, workers=2)
        tiles, _ = points_to_dem((x, y, z), max_edge_m=me, workers=2, tile_size_m=30)
        assert np.array_equal(two, one, equal_nan=True)
        assert np.array_equal(tiles, one, equal_nan=True)


def test_quantised_coordinates_tile_exactly(rng):
    x, y, z = _cloud(rng, 20000, 40, 40, quantum=0.01)
    full, _ = points_to_dem((x, y, z), max_edge_m=2.0, workers=1)
    tiled, _ = points_to_dem((x, y, z), max_edge_m=2.0, tile_size_m=10, workers=1)
    assert np.array_equal(tiled, full, equal_nan=True)


def test_small_buffer_is_grown_until_verified(rng):
    # A deliberately tiny buffer must be detected (a triangle whose circumdisk
    # leaves the buffer) and grown; the result stays exact.
    x, y, z = _cloud(rng, 3000, 40, 40)
    keep = ~((x - X0 > 15) & (x - X0 < 25))  # 10 m gap: long triangles across it
    x, y, z = x[keep], y[keep], z[keep]
    full, grid = points_to_dem((x, y, z), workers=1)
    eng = TileEngine(grid, None, CloudExtent.of(x, y), buffer_m=0.1)
    out = np.full(grid.shape, np.nan)

    def points_in(b):
        m = (x >= b[0]) & (x <= b[2]) & (y >= b[1]) & (y <= b[3])
        return x[m], y[m], z[m]

    for (r0, c0, h, w) in _tiles(grid, 8.0):
        out[r0:r0 + h, c0:c0 + w] = eng.run((r0, c0, h, w), points_in)
    assert eng.retries > 0
    assert np.array_equal(out, full, equal_nan=True)


def test_hull_helper_against_scipy(rng):
    from scipy.spatial import ConvexHull
    x, y = rng.normal(size=5000), rng.normal(size=5000)
    h = _hull_vertices(x, y)
    ref = ConvexHull(np.column_stack((x, y)))
    assert set(map(tuple, h)) == set(map(tuple, np.column_stack((x, y))[ref.vertices]))
    px, py = rng.normal(size=2000) * 2, rng.normal(size=2000) * 2
    MPath = pytest.importorskip("matplotlib.path").Path
    inside = MPath(h).contains_points(np.column_stack((px, py)))
    assert np.array_equal(_in_hull(h, px, py, tol=0.0), inside)


@pytest.mark.parametrize("dedup", ["max", "min", "mean"])
def test_default_parallel_strips_equal_untiled(rng, monkeypatch, dedup):
    """The default path (several forked strips, each deduplicating its own points)
    equals the whole cloud triangulated in one process, duplicates included."""
    import gisvis.dem.build as B

    monkeypatch.setattr(B, "_PARALLEL_POINTS", 1000)
    monkeypatch.setattr(B, "_STRIP_POINTS", 4000)
    x, y, z = _cloud(rng, 20000, 90, 60, quantum=0.01)
    dup = rng.integers(0, x.size, 3000)  # same x, y, other heights
    x, y = np.concatenate((x, x[dup])), np.concatenate((y, y[dup]))
    z = np.concatenate((z, z[dup] + rng.normal(0, 1, dup.size)))
    if B._resolve_workers(None, x.size) < 2:
        pytest.skip("one CPU (or no fork): the default is the serial path")
    for me in (None, 2.0):
        one, grid = points_to_dem((x, y, z), max_edge_m=me, dedup=dedup, workers=1)
        auto, g2 = points_to_dem((x, y, z), max_edge_m=me, dedup=dedup)
        assert g2 == grid
        assert np.array_equal(auto, one, equal_nan=True)
        assert np.isfinite(one).mean() > 0.5


def test_hull_distance_bound_is_exact_below_the_cap(rng):
    """The capped hull distance equals the brute-force distance to the hull ring
    wherever either is <= cap, and never exceeds it elsewhere."""
    from gisvis.dem import _kernels as K
    from gisvis.dem.build import _hull_indices

    x, y = rng.random(5000) * 100, rng.random(5000) * 60
    x[:50] = 50 + 40 * np.cos(np.linspace(0, 6.2, 50))  # a round part of the hull
    y[:50] = 30 + 40 * np.sin(np.linspace(0, 6.2, 50))
    hi = _hull_indices(x, y)
    px, py = x[hi], y[hi]
    # brute force: distance to each segment of the ring
    ax, ay = px[:, None], py[:, None]
    bx, by = np.roll(px, -1)[:, None], np.roll(py, -1)[:, None]
    ex, ey = bx - ax, by - ay
    t = np.clip(((x - ax) * ex + (y - ay) * ey) / (ex * ex + ey * ey), 0, 1)
    ref = np.sqrt((ax + t * ex - x) ** 2 + (ay + t * ey - y) ** 2).min(axis=0)
    ids = np.unique(K._extreme_points(x, y))
    order = np.argsort(np.arctan2(y[ids] - y[ids].mean(), x[ids] - x[ids].mean()))
    q = ids[order]
    for cap in (0.5, 3.0, 20.0):
        d = K._dist_to_ring_capped(x, y, px.copy(), py.copy(), x[q].copy(), y[q].copy(), cap)
        exact = (d <= cap) | (ref <= cap)
        assert np.allclose(d[exact], ref[exact], rtol=0, atol=1e-9)
        assert np.all(d[~exact] <= ref[~exact] + 1e-9)
        assert (~exact).any() and exact.any()
