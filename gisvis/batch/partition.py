"""Spatial partitioning of stations: square tiles, each with a buffered raster window.

A batch over many stations is cut into *partitions*: stations are binned into
square tiles of ``tile_size_m`` (tile ``(ix, iy) = floor(x / tile_size_m),
floor(y / tile_size_m)``), tiles are ordered north to south, west to east,
and a tile holding more than ``max_per_partition`` stations is split into
runs of that many (in input order).  Each partition gets the raster window
(row_off, col_off, height, width) that covers its stations' bounding box grown
by ``buffer_m`` plus two cells: for a horizon batch ``buffer_m =
max_distance_m``, so the window holds every cell a ray can meet and a task
never needs more of the DSM than its window.

The same stations, tile size and cap always give the same partitions, which
is what lets a checkpointed batch name its parts reproducibly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gisvis._validate import finite, positive, positive_int
from gisvis.grid import Grid

__all__ = ["Partition", "station_tiles", "buffered_window", "partition_stations",
           "auto_tiling", "raster_values_at"]


@dataclass(frozen=True)
class Partition:
    """One unit of work of a partitioned batch.

    Attributes
    ----------
    index : int
        Position in the partition list (0-based).
    name : str
        Stable name, used for the part file and the checkpoint entry.
    rows : ndarray of int
        Row indices of the partition's stations in the input table.
    tile : (int, int)
        ``(ix, iy)`` of the tile the stations fall in.
    bounds : (float, float, float, float)
        ``(xmin, ymin, xmax, ymax)`` of the stations.
    window : (int, int, int, int) or None
        Raster window ``(row_off, col_off, height, width)`` the task reads
        (unclipped; None without a grid).
    data : object
        Payload sent to the task (e.g. the station records); not compared.
    """

    index: int
    name: str
    rows: np.ndarray
    tile: tuple
    bounds: tuple
    window: tuple | None = None
    data: object = field(default=None, compare=False, repr=False)

    @property
    def n(self) -> int:
        """Number of stations."""
        return int(len(self.rows))


def station_tiles(xs, ys, tile_size_m: float, max_per_partition: int) -> list[np.ndarray]:
    """Group station indices by square tile, at most ``max_per_partition`` each.

    Parameters
    ----------
    xs, ys : array_like
        Station coordinates (map units, metres).
    tile_size_m : float
        Tile side.
    max_per_partition : int
        Cap on stations per group (>= 1).

    Returns
    -------
    list of ndarray of int
        Index arrays, tiles north to south then west to east; inside a tile in
        input order.
    """
    tile_size_m = positive("tile_size_m", tile_size_m)
    positive_int("max_per_partition", max_per_partition)
    xs = np.asarray(xs, float)
    ys = np.asarray(ys, float)
    if xs.size == 0:
        return []
    bx = np.floor(xs / tile_size_m).astype(np.int64)
    by = np.floor(ys / tile_size_m).astype(np.int64)
    order = np.lexsort((np.arange(len(bx)), bx, -by))  # north to south, west to east
    sb, sx = by[order], bx[order]
    # starts of runs of equal tile keys
    new_tile = np.ones(len(order), bool)
    new_tile[1:] = (sb[1:] != sb[:-1]) | (sx[1:] != sx[:-1])
    starts = np.flatnonzero(new_tile)
    ends = np.append(starts[1:], len(order))
    out = []
    for s, e in zip(starts, ends):
        for a in range(s, e, int(max_per_partition)):
            out.append(order[a:min(a + int(max_per_partition), e)])
    return out


def buffered_window(grid: Grid, xs, ys, buffer_m: float) -> tuple[int, int, int, int]:
    """Window ``(row_off, col_off, height, width)`` covering points grown by ``buffer_m``.

    Two extra cells on each side make sure a cell cut by the buffer's edge is
    included.  The window is not clipped to the grid (readers clip).
    """
    pad = float(buffer_m) + 2 * grid.res
    c0 = math.floor((np.min(xs) - pad - grid.x0) / grid.res)
    c1 = math.ceil((np.max(xs) + pad - grid.x0) / grid.res)
    r0 = math.floor((grid.y_top - np.max(ys) - pad) / grid.res)
    r1 = math.ceil((grid.y_top - np.min(ys) + pad) / grid.res)
    return r0, c0, r1 - r0, c1 - c0


def partition_stations(xs, ys, *, tile_size_m: float, max_per_partition: int,
                       grid: Grid | None = None, buffer_m: float = 0.0, start: int = 0,
                       width: int = 5) -> list[Partition]:
    """Partition stations into spatial tiles with buffered windows.

    Parameters
    ----------
    xs, ys : array_like
        Station coordinates.
    tile_size_m : float
        Tile side (a horizon batch uses ``2 * max_distance_m`` by default).
    max_per_partition : int
        Cap on stations per partition.
    grid : Grid, optional
        Raster the tasks read; gives each partition its ``window``.
    buffer_m : float
        Reach around the stations the window must cover (``max_distance_m``).
    start : int
        Number of the first partition; names are ``f"{start + i:0{width}d}"``.
    width : int
        Zero padding of the names.

    Returns
    -------
    list of Partition
    """
    xs = np.asarray(xs, float)
    ys = np.asarray(ys, float)
    finite("buffer_m", buffer_m, nonneg=True)
    out = []
    for i, rows in enumerate(station_tiles(xs, ys, tile_size_m, max_per_partition)):
        px, py = xs[rows], ys[rows]
        tile = (int(np.floor(px[0] / tile_size_m)), int(np.floor(py[0] / tile_size_m)))
        win = buffered_window(grid, px, py, buffer_m) if grid is not None else None
        out.append(Partition(index=i, name=f"{start + i:0{width}d}", rows=rows, tile=tile,
                             bounds=(float(px.min()), float(py.min()), float(px.max()),
                                     float(py.max())), window=win))
    return out


def auto_tiling(buffer_m: float, res_m: float, bytes_per_item: float, *,
                memory_mb: float = 400.0, min_tile_m: float | None = None) -> tuple[float, int]:
    """Tile side and partition cap that keep the DSM read per station small.

    A partition reads its tile grown by ``buffer_m`` on each side, so the
    cells read per cell of tile are ``((T + 2 b) / T)^2``: 4 for the old
    ``T = 2 b``, 2.25 for ``T = 4 b``.  Larger tiles read less per station
    but hold a larger window (float32 on disk, float64 in memory: ~12 bytes
    a cell) and more stations (``bytes_per_item`` each) in memory at once.
    The tile is ``4 * buffer_m``, shrunk until the window takes at most half
    of ``memory_mb``; the cap lets the other half hold the results.

    Parameters
    ----------
    buffer_m : float
        Reach around the stations (``max_distance_m``).
    res_m : float
        DSM cell size.
    bytes_per_item : float
        Memory of one station's result (all copies).
    memory_mb : float
        Budget per task for window + results, MiB.
    min_tile_m : float, optional
        Smallest tile (default 64 cells).

    Returns
    -------
    tile_size_m : float
    max_per_partition : int
    """
    buffer_m = positive("buffer_m", buffer_m)
    res_m = positive("res_m", res_m)
    budget = positive("memory_mb", memory_mb) * 2**20 / 2
    min_tile_m = 64 * res_m if min_tile_m is None else positive("min_tile_m", min_tile_m)
    side_cells = math.sqrt(budget / 12.0)  # window side that fits the budget
    tile = min(4.0 * buffer_m, side_cells * res_m - 2 * buffer_m - 4 * res_m)
    tile = max(tile, min_tile_m)
    cap = int(max(256, min(16384, budget // max(float(bytes_per_item), 1.0))))
    return float(tile), cap


_VALUES_CACHE_MB = 32


def raster_values_at(path, rows, cols) -> np.ndarray:
    """Band-1 values of a raster file at integer cells, reading each block once.

    Equal to reading every cell on its own (``src.read(1, window=1 x 1)``) with
    nodata and non-finite values as NaN, but cells are grouped by the file's
    internal block, so 10^5 stations cost one decode per touched block instead
    of one read call each.

    Parameters
    ----------
    path : path-like
        A raster (a tiled GeoTIFF reads best).
    rows, cols : array_like of int
        Cell indices, inside the raster.

    Returns
    -------
    ndarray of float64
    """
    import rasterio
    from rasterio.windows import Window

    rows = np.asarray(rows, np.int64)
    cols = np.asarray(cols, np.int64)
    out = np.full(rows.shape, np.nan)
    if rows.size == 0:
        return out
    # each block is decoded once here: GDAL's block cache (5 % of RAM by default)
    # would only fill the process's memory
    with rasterio.Env(GDAL_CACHEMAX=_VALUES_CACHE_MB), rasterio.open(path) as src:
        bh, bw = src.block_shapes[0]
        nodata = src.nodata
        key = (rows // bh) * (src.width // bw + 1) + cols // bw
        order = np.argsort(key, kind="stable")
        k = key[order]
        starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
        ends = np.r_[starts[1:], k.size]
        for s, e in zip(starts, ends):
            idx = order[s:e]
            r, c = rows[idx], cols[idx]
            r0, c0 = int(r.min()), int(c.min())
            a = src.read(1, window=Window(c0, r0, int(c.max()) - c0 + 1, int(r.max()) - r0 + 1))
            out[idx] = a[r - r0, c - c0]
    if nodata is not None:
        out[out == nodata] = np.nan
    out[~np.isfinite(out)] = np.nan
    return out
