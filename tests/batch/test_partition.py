"""Spatial partitions: every station once, tiles respected, windows reach the buffer."""

import numpy as np
import pytest

from gisvis.errors import ParameterError
from gisvis.grid import Grid, to_crs
from gisvis.batch.partition import buffered_window, partition_stations, station_tiles

G = Grid(0.0, 1000.0, 0.5, 2000, 2000, to_crs("EPSG:28992"))


def test_each_station_once_in_its_tile_and_capped():
    rng = np.random.default_rng(0)
    xs, ys = rng.uniform(0, 1000, 2000), rng.uniform(0, 1000, 2000)
    parts = partition_stations(xs, ys, tile_size_m=100.0, max_per_partition=7, grid=G,
                               buffer_m=30.0)
    rows = np.concatenate([p.rows for p in parts])
    assert np.array_equal(np.sort(rows), np.arange(2000))  # no loss, no duplicate
    for p in parts:
        assert 1 <= p.n <= 7
        tx, ty = np.floor(xs[p.rows] / 100), np.floor(ys[p.rows] / 100)
        assert (tx == p.tile[0]).all() and (ty == p.tile[1]).all()
        assert p.rows.tolist() == sorted(p.rows.tolist())  # input order inside a tile
    # brute force: tiles north to south, then west to east
    order = [(-p.tile[1], p.tile[0]) for p in parts]
    assert order == sorted(order)
    assert [p.name for p in parts[:3]] == ["00000", "00001", "00002"]


def test_window_holds_every_cell_within_reach():
    rng = np.random.default_rng(1)
    xs, ys = rng.uniform(200, 260, 5), rng.uniform(500, 540, 5)
    reach = 30.0
    r0, c0, h, w = buffered_window(G, xs, ys, reach)
    # brute force over all cells: any cell whose square comes within reach of a station
    rows, cols = np.mgrid[0:G.height:4, 0:G.width:4]
    cx, cy = G.xy(rows.ravel(), cols.ravel())
    d = np.min(np.hypot(cx[:, None] - xs, cy[:, None] - ys), axis=1)
    near = d <= reach + G.res  # centre within reach + half diagonal
    rr, cc = rows.ravel()[near], cols.ravel()[near]
    assert rr.min() >= r0 and rr.max() < r0 + h and cc.min() >= c0 and cc.max() < c0 + w
    assert h * w < (2 * reach / G.res + 60 / G.res + 10) ** 2  # and not much more


def test_same_input_same_partitions_and_bad_args():
    rng = np.random.default_rng(2)
    xs, ys = rng.uniform(0, 500, 300), rng.uniform(0, 500, 300)
    a = station_tiles(xs, ys, 50.0, 10)
    b = station_tiles(xs, ys, 50.0, 10)
    assert all(np.array_equal(u, v) for u, v in zip(a, b)) and len(a) == len(b)
    with pytest.raises(ParameterError):
        station_tiles(xs, ys, 0.0, 10)
    with pytest.raises(ParameterError):
        station_tiles(xs, ys, 10.0, 0)
    assert station_tiles([], [], 10.0, 3) == []


def test_auto_tiling_window_fits_budget():
    from gisvis.batch.partition import auto_tiling

    per_station = 3 * 7 * 8 * 360
    tile, cap = auto_tiling(300.0, 0.5, per_station, memory_mb=400)
    assert tile == 1200.0  # 4 x the buffer: (T + 2b)^2 / T^2 = 2.25 cells read per tile cell
    window_bytes = 12 * ((tile + 600 + 4 * 0.5) / 0.5) ** 2
    assert window_bytes <= 200 * 2**20 and cap * per_station <= 200 * 2**20 and cap >= 256
    # a long reach: the tile shrinks until the window fits half the budget
    tile, cap = auto_tiling(1000.0, 0.5, per_station, memory_mb=400)
    assert 12 * ((tile + 2000 + 2) / 0.5) ** 2 <= 200 * 2**20 and tile >= 32
    with pytest.raises(ParameterError):
        auto_tiling(0.0, 0.5, per_station)


def test_raster_values_at_equals_cell_reads(tmp_path):
    """Block-grouped reads == one 1 x 1 window read per cell (brute force)."""
    import rasterio
    from rasterio.windows import Window

    from gisvis.io.raster import write_raster
    from gisvis.batch.partition import raster_values_at

    g = Grid(0.0, 300.0, 0.5, 700, 600, to_crs("EPSG:28992"))
    a = np.random.default_rng(3).normal(size=g.shape).astype(np.float32)
    a[5:9, 300:420] = np.nan  # nodata
    p = tmp_path / "r.tif"
    write_raster(p, a, g)
    rng = np.random.default_rng(4)
    rows = rng.integers(0, g.height, 500)
    cols = rng.integers(0, g.width, 500)
    rows[:3], cols[:3] = 6, [300, 350, 419]
    want = np.empty(rows.size)
    with rasterio.open(p) as src:
        assert src.block_shapes[0][0] < g.height  # several blocks
        for i, (r, c) in enumerate(zip(rows, cols)):
            v = float(src.read(1, window=Window(int(c), int(r), 1, 1))[0, 0])
            want[i] = np.nan if (v == src.nodata or not np.isfinite(v)) else v
    got = raster_values_at(p, rows, cols)
    assert np.isnan(got[:3]).all()
    assert np.array_equal(got, want, equal_nan=True)
    assert raster_values_at(p, [], []).size == 0
