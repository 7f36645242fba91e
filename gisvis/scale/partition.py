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

from ..errors import ParameterError
from ..grid import Grid

__all__ = ["Partition", "station_tiles", "buffered_window", "partition_stations"]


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


def _positive(name, value):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) \
            or not math.isfinite(value) or value <= 0:
        raise ParameterError(f"{name} must be a positive number, got {value!r}")
    return float(value)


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
    tile_size_m = _positive("tile_size_m", tile_size_m)
    if isinstance(max_per_partition, bool) or not isinstance(max_per_partition, (int, np.integer)) \
            or max_per_partition < 1:
        raise ParameterError(f"max_per_partition must be a positive integer, "
                             f"got {max_per_partition!r}")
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
    if not (math.isfinite(buffer_m) and buffer_m >= 0):
        raise ParameterError(f"buffer_m must be >= 0, got {buffer_m!r}")
    out = []
    for i, rows in enumerate(station_tiles(xs, ys, tile_size_m, max_per_partition)):
        px, py = xs[rows], ys[rows]
        tile = (int(np.floor(px[0] / tile_size_m)), int(np.floor(py[0] / tile_size_m)))
        win = buffered_window(grid, px, py, buffer_m) if grid is not None else None
        out.append(Partition(index=i, name=f"{start + i:0{width}d}", rows=rows, tile=tile,
                             bounds=(float(px.min()), float(py.min()), float(px.max()),
                                     float(py.max())), window=win))
    return out
