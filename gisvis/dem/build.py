"""Point cloud -> TIN -> DEM raster (paper section 2.4: 0.5 m cells).

``method="tin"`` interpolates the Delaunay TIN linearly at every cell centre
(as ArcGIS "TIN to Raster" linear and ``gdal_grid -a linear``); ``"max"`` keeps
the highest point per cell (a quick DSM).  Cells that no triangle covers (and,
with ``max_edge_m``, cells under triangles with an edge longer than it: canals,
courtyards without returns) are nodata.

Tiling
------
Large clouds are processed tile by tile (and tiles or vertical strips run in
parallel processes: Triangle holds the GIL; by default every core, at most 4,
gets strips of at most ~2.5e6 points from 3e5 points on, each strip removing
its own duplicate points and writing into shared memory): for each tile of the output grid
the points inside the tile plus a buffer are triangulated and only the tile's
interior is kept.  The interior equals the untiled result exactly, because

* every tile works in the same local frame (the full grid's lower-left corner)
  and computes cell centres from integer cell indices, so the arithmetic is
  bit-identical, and each centre has exactly one owning triangle whatever the
  triangle order (see :mod:`gisvis.dem._kernels`);
* each triangle that sets an interior cell is checked to be a triangle of the
  full Delaunay triangulation: its circumdisk must contain none of the points
  the tile did not see.  In memory the unseen points themselves are tested;
  when streaming a file, the circumdisk must not reach the part of the data's
  convex hull outside the buffer;
* a cell left empty in a tile is empty in the full result: with ``max_edge_m``
  a covering triangle has its vertices within ``max_edge_m`` of the centre,
  inside the buffer; without it the cell must lie outside the data's convex
  hull.  (In memory, without ``max_edge_m``, tiles also get the points within a
  buffer's width of the hull, since the long slivers along the hull join points
  far apart.)

The buffer starts at ``max(3 * max_edge_m, 10 * spacing, 4 * res_m)`` (spacing =
mean point spacing; at least ``max_edge_m + res_m``) and doubles for a tile that
fails a check, so the guarantee does not depend on the guess.  Exactly
cocircular points, where the Delaunay triangulation is not unique, are the one
case it cannot cover.  Streaming a file without ``max_edge_m``, tiles along the
hull may need large buffers; pass ``max_edge_m`` for big tiled jobs.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import mmap
import os
import time
from pathlib import Path

import numpy as np

from gisvis._validate import one_of, positive, positive_int
from gisvis.errors import DegenerateGeometryError, EmptyInputError, ParameterError
from gisvis.grid import Grid, aligned_grid, crs_units, to_crs
from gisvis.dem import _kernels as K
from gisvis.dem.tin import TIN, _triangulate_local, _unpack, dedup_points, DEDUP_METHODS

__all__ = ["tin_to_raster", "points_to_dem", "build_dem", "CloudExtent", "TileEngine", "METHODS",
           "AUTO_TILE_POINTS"]

logger = logging.getLogger(__name__)

METHODS = ("tin", "max")
# Above this many points (header count) build_dem tiles automatically.
AUTO_TILE_POINTS = 40_000_000
_AUTO_TILE_TARGET = 10_000_000  # points per automatic tile
_NO_OWNER = np.zeros((0, 0), np.int32)


# --------------------------------------------------------------------------- validation

def _check_params(res_m, method, dedup, max_edge_m, tile_size_m=None):
    positive("res_m", res_m)
    one_of("method", method, METHODS)
    one_of("dedup", dedup, sorted(DEDUP_METHODS))
    positive("max_edge_m", max_edge_m, allow_none=True)
    positive("tile_size_m", tile_size_m, allow_none=True)


def _window_frame(grid: Grid, origin) -> tuple[float, float]:
    """(col0, row_top) of ``grid`` in the local frame of ``origin``, in cells."""
    col0 = (grid.x0 - origin[0]) / grid.res
    row_top = (grid.y_top - origin[1]) / grid.res
    # Snap near-integers so centres are computed from exact integers.
    if abs(col0 - round(col0)) < 1e-9:
        col0 = float(round(col0))
    if abs(row_top - round(row_top)) < 1e-9:
        row_top = float(round(row_top))
    return col0, row_top


def _lower_left(grid: Grid) -> tuple[float, float]:
    return (grid.x0, grid.y_top - grid.height * grid.res)


# --------------------------------------------------------------------------- public API

def tin_to_raster(tin: TIN, grid: Grid) -> np.ndarray:
    """Interpolate a TIN linearly at the cell centres of a grid.

    Parameters
    ----------
    tin : TIN
        The surface (see :func:`gisvis.dem.build_tin`).
    grid : Grid
        Output grid (same CRS as the TIN).

    Returns
    -------
    ndarray, shape (grid.height, grid.width), float64
        Heights; NaN where no triangle covers a cell centre.
    """
    if not isinstance(tin, TIN):
        raise ParameterError(f"expected a TIN, got {type(tin).__name__}")
    u, v = tin.local_xy()
    col0, row_top = _window_frame(grid, tin.origin)
    z = np.ascontiguousarray(tin.vertices[:, 2])
    return K._rasterize_tin(u, v, z, tin.triangles, tin.boundary_bits(), col0, row_top,
                            float(grid.res), grid.height, grid.width, _NO_OWNER)


def points_to_dem(cloud_or_arrays, *, res_m: float = 0.5, method: str = "tin", max_edge_m=None,
                  dedup: str = "max", grid: Grid | None = None, crs=None,
                  tile_size_m=None, workers=None) -> tuple[np.ndarray, Grid]:
    """Rasterize points into a DEM/DSM in memory.

    Parameters
    ----------
    cloud_or_arrays : PointCloud, ndarray (N, 3) or (x, y, z)
        The points (map units, metres).
    res_m : float
        Cell size (> 0); ignored when ``grid`` is given.
    method : {"tin", "max"}
        ``"tin"``: linear interpolation on the Delaunay TIN; ``"max"``: highest
        point per cell.
    max_edge_m : float, optional
        ``"tin"`` only: triangles with an edge longer than this leave their
        cells nodata (gaps in the cloud, outside of the hull).
    dedup : {"max", "min", "mean"}
        Height kept where points share x, y.
    grid : Grid, optional
        Output grid; default the grid aligned to multiples of ``res_m``
        covering the points.
    crs : optional
        CRS of the points (default: the cloud's); stored in the returned grid.
    tile_size_m : float, optional
        Triangulate in tiles of this size (with verified buffers); the result is
        identical, memory per tile is smaller.
    workers : int, optional
        Processes that triangulate in parallel (vertical strips, of at most
        about 2.5e6 points each, or tiles with verified buffers; identical
        result).  Triangle holds the GIL, so only forked processes help.
        Default: every available core (at most 4) from 300 000 points on,
        else 1; ``workers=1`` triangulates the whole cloud in this process.

    Returns
    -------
    dem : ndarray, shape (rows, cols), float64
        Heights with NaN for nodata.
    grid : Grid

    Raises
    ------
    ParameterError, EmptyInputError, InputFormatError, DegenerateGeometryError
    """
    _check_params(res_m if grid is None else grid.res, method, dedup, max_edge_m, tile_size_m)
    x, y, z, crs = _unpack(cloud_or_arrays, None, None, crs)
    if grid is None:
        grid = aligned_grid(float(x.min()), float(y.min()), float(x.max()), float(y.max()),
                            float(res_m), crs)
    elif grid.crs is None and crs is not None:
        grid = Grid(grid.x0, grid.y_top, grid.res, grid.width, grid.height, crs)
    if method == "max":
        col0, row_top = _window_frame(grid, _lower_left(grid))
        ox, oy = _lower_left(grid)
        dem = K._rasterize_max(x - ox, y - oy, z, col0, row_top, float(grid.res),
                               grid.height, grid.width)
        return dem, grid
    nw = _resolve_workers(workers, x.size)
    if tile_size_m is None and nw == 1:
        x, y, z = dedup_points(x, y, z, dedup)
        if x.size < 3:
            raise DegenerateGeometryError(f"need at least 3 distinct points, got {x.size}")
        return _tin_window(x, y, z, grid, (0, 0, grid.height, grid.width), max_edge_m), grid
    # Tiles and strips deduplicate their own points (in the workers): duplicates share
    # x, y, so they all fall in the same windows, and keep their relative order.
    if tile_size_m is None:  # vertical strips, a whole number per worker
        k = nw * max(1, math.ceil(x.size / (nw * _STRIP_POINTS)))
        edges = np.linspace(0, grid.width, k + 1).round().astype(int)
        windows = [(0, int(a), grid.height, int(b - a)) for a, b in zip(edges[:-1], edges[1:])
                   if b > a]
    else:
        windows = list(_tiles(grid, tile_size_m))
    engine = TileEngine(grid, max_edge_m, CloudExtent.of(x, y), serial=nw > 1, points=(x, y, z),
                        dedup=dedup)
    if max_edge_m is None:
        engine._hull_dist()  # once, before the workers fork

    def points_in(b):
        m = (x >= b[0]) & (x <= b[2]) & (y >= b[1]) & (y <= b[3])
        return x[m], y[m], z[m]

    # Forked workers write their windows straight into a shared buffer (no pickling).
    shared = nw > 1 and len(windows) > 1
    dem = _shared_nan(grid.shape) if shared else np.full(grid.shape, np.nan)
    for (r0, c0, h, w), tile in _run_windows(engine, windows, points_in, nw,
                                             out=dem if shared else None):
        if tile is not None:
            dem[r0:r0 + h, c0:c0 + w] = tile
    return dem, grid


# Points per window when points_to_dem splits the grid into strips for its workers
# (Triangle on 5e6 points costs 18 % more CPU than on two halves; smaller gains nothing).
_STRIP_POINTS = 2_500_000
# Below this many points the default is one process (forking costs more than it saves).
_PARALLEL_POINTS = 300_000
_MAX_DEFAULT_WORKERS = 4


def _shared_nan(shape) -> np.ndarray:
    """A NaN-filled float64 array in anonymous shared memory (seen by forked children)."""
    import mmap

    n = int(np.prod(shape))
    buf = mmap.mmap(-1, max(n, 1) * 8)
    a = np.frombuffer(buf, dtype=np.float64, count=n).reshape(shape)
    a.fill(np.nan)
    return a


def _available_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _resolve_workers(workers, n_points) -> int:
    """Worker processes.

    ``None``: every available core (at most 4) from :data:`_PARALLEL_POINTS`
    points on, else 1; 1 as well where processes cannot be forked.
    """
    import multiprocessing as mp

    if workers is None:
        workers = (min(_available_cpus(), _MAX_DEFAULT_WORKERS)
                   if n_points >= _PARALLEL_POINTS else 1)
    positive_int("workers", workers)
    if workers > 1 and "fork" not in mp.get_all_start_methods():
        return 1
    return int(workers)


@functools.lru_cache(maxsize=None)
def _warm_serial_kernels():
    """Load the single-threaded kernels in this process (once), with real signatures."""
    rng = np.random.default_rng(0)
    x, y, z = rng.random(64) * 8, rng.random(64) * 8, rng.random(64)
    grid = aligned_grid(0.0, 0.0, 8.0, 8.0, 0.5)
    for max_edge_m in (None, 4.0):
        engine = TileEngine(grid, max_edge_m, CloudExtent.of(x, y), buffer_m=1.0, serial=True)

        def points_in(b):
            m = (x >= b[0]) & (x <= b[2]) & (y >= b[1]) & (y <= b[3])
            return dedup_points(x[m], y[m], z[m], "max")

        engine.run((0, 0, 8, 8), points_in)


def _window_task(w, engine, points_in, out):
    """One window's raster (a child's task); with ``out`` (shared memory) written there."""
    tile = engine.run(w, points_in)
    if out is not None:  # shared memory: send only the window back
        out[w[0]:w[0] + w[2], w[1]:w[1] + w[3]] = tile
        tile = None
    return w, tile


def _run_windows(engine, windows, points_in, workers, start_method="fork", out=None):
    """Yield (window, array) for every window, using ``workers`` processes.

    With ``out`` (an array in shared memory, :func:`_shared_nan`) forked
    workers write their windows into it and yield ``(window, None)``.

    Triangle holds the GIL, so threads do not help; forked processes share the
    points without copying and send back one tile at a time
    (:func:`gisvis.procs.fork_map`).  Workers run the single-threaded kernels
    (OpenMP is not fork-safe).  Workers that read files are spawned instead
    (``start_method="spawn"``): the LAZ decompressor's thread pool does not
    survive a fork.
    """
    if workers <= 1 or len(windows) <= 1:
        for w in windows:
            yield w, engine.run(w, points_in)
        return
    from gisvis.procs import fork_map

    if start_method == "fork":
        _warm_serial_kernels()  # else every forked child loads them again
    shared = out if start_method == "fork" else None
    for _, payload in fork_map(_window_task, windows, workers, args=(engine, points_in, shared),
                               start_method=start_method, what="DEM worker"):
        yield payload


# --------------------------------------------------------------------------- engine

def _tin_window(x, y, z, grid, window, max_edge_m, owner=None, serial=False):
    """Triangulate (x, y, z) in the frame of ``grid`` and rasterize one window."""
    ox, oy = _lower_left(grid)
    u = x - ox
    v = y - oy
    tri, bnd = _triangulate_local(u, v, max_edge_m)
    r0, c0, h, w = window
    kernel = K._rasterize_tin_serial if serial else K._rasterize_tin
    out = kernel(u, v, z, tri, bnd, float(c0), float(grid.height - r0), float(grid.res),
                 h, w, _NO_OWNER if owner is None else owner)
    return (out, u, v, tri) if owner is not None else out


class CloudExtent:
    """Bounding box and point count of a whole cloud, and its convex hull on demand.

    What a :class:`TileEngine` must know about the points outside a tile to
    prove the tile's triangles are those of the whole triangulation.  Built
    from points in memory (:meth:`of`) or grown chunk by chunk while a cloud
    streams past (:meth:`merge`, as :func:`gisvis.batch.dem_streamed.build_dem_streamed`
    does).

    Parameters
    ----------
    bbox : (float, float, float, float), optional
        ``(xmin, ymin, xmax, ymax)``; None before the first chunk.
    n : int
        Number of points.
    hull : ndarray, shape (K, 2), optional
        Convex hull vertices.
    source : (ndarray, ndarray), optional
        In-memory ``(x, y)`` to compute the hull from lazily.
    """

    def __init__(self, bbox=None, n=0, hull=None, source=None):
        self.bbox = bbox
        self.n = n
        self._hull = hull
        self._source = source  # (x, y) to compute the hull from lazily

    @classmethod
    def of(cls, x, y):
        bbox = (float(x.min()), float(y.min()), float(x.max()), float(y.max()))
        return cls(bbox, x.size, source=(x, y))

    def hull_indices(self):
        """Indices of the hull vertices in the in-memory points (None when streamed)."""
        if self._source is None and getattr(self, "_hull_idx", None) is None:
            return None
        if getattr(self, "_hull_idx", None) is None:
            x, y = self._source
            self._hull_idx = _hull_indices(x, y)
            self._hull = np.column_stack((x[self._hull_idx], y[self._hull_idx]))
            self._source = None
        return self._hull_idx

    @property
    def hull(self):
        if self._hull is None and self._source is not None:
            self.hull_indices()
        return self._hull

    def merge(self, x, y, need_hull):
        """Grow by another chunk of points (streaming)."""
        b = (float(x.min()), float(y.min()), float(x.max()), float(y.max()))
        if self.bbox is None:
            self.bbox = b
        else:
            self.bbox = (min(self.bbox[0], b[0]), min(self.bbox[1], b[1]),
                         max(self.bbox[2], b[2]), max(self.bbox[3], b[3]))
        if need_hull:
            hx, hy = _hull_vertices(x, y).T
            if self._hull is not None:
                hx = np.concatenate((self._hull[:, 0], hx))
                hy = np.concatenate((self._hull[:, 1], hy))
            self._hull = _hull_vertices(hx, hy)
        self.n += x.size


def _hull_vertices(x, y) -> np.ndarray:
    """Convex hull vertices (counter-clockwise, (k, 2)) of a point set."""
    idx = _hull_indices(x, y)
    return np.column_stack((x[idx], y[idx]))


def _hull_indices(x, y) -> np.ndarray:
    """Indices of the convex hull vertices, counter-clockwise (Andrew's monotone chain)."""
    cand = np.arange(x.size)
    # Akl-Toussaint: points strictly inside the polygon of the 8 extremes cannot be
    # on the hull; drop them before sorting.
    if x.size > 64:
        ids = np.unique(K._extreme_points(x, y))
        px, py = x[ids], y[ids]
        order = np.argsort(np.arctan2(py - py.mean(), px - px.mean()))
        px, py = np.ascontiguousarray(px[order]), np.ascontiguousarray(py[order])
        if px.size >= 3:
            cand = np.flatnonzero(K._outside_convex(x, y, px, py))
    cand = cand[np.lexsort((y[cand], x[cand]))]
    # drop exact duplicates (keep the first in sorted order)
    if cand.size > 1:
        dup = (x[cand[1:]] == x[cand[:-1]]) & (y[cand[1:]] == y[cand[:-1]])
        cand = cand[np.concatenate(([True], ~dup))]
    if cand.size < 3:
        return cand

    def chain(seq):
        out = []
        for i in seq:
            while len(out) >= 2:
                a, b = out[-2], out[-1]
                if (x[b] - x[a]) * (y[i] - y[a]) - (y[b] - y[a]) * (x[i] - x[a]) > 0:
                    break
                out.pop()
            out.append(i)
        return out

    lower, upper = chain(cand), chain(cand[::-1])
    return np.array(lower[:-1] + upper[:-1], dtype=np.int64)


def _clip_convex(poly, rect):
    """Sutherland-Hodgman: convex polygon (k, 2) clipped to a rectangle."""
    x0, y0, x1, y1 = rect
    pts = [tuple(p) for p in poly]
    for axis, val, keep_ge in ((0, x0, True), (0, x1, False), (1, y0, True), (1, y1, False)):
        if not pts:
            break
        out = []
        for i in range(len(pts)):
            p, q = pts[i - 1], pts[i]
            pin = (p[axis] >= val) if keep_ge else (p[axis] <= val)
            qin = (q[axis] >= val) if keep_ge else (q[axis] <= val)
            if qin:
                if not pin:
                    out.append(_cut(p, q, axis, val))
                out.append(q)
            elif pin:
                out.append(_cut(p, q, axis, val))
        pts = out
    return np.array(pts, dtype=float).reshape(-1, 2)


def _cut(p, q, axis, val):
    t = (val - p[axis]) / (q[axis] - p[axis])
    return (p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]))


def _disks_meet_polygon(cx, cy, r, poly):
    """True for disks that intersect a convex polygon (counter-clockwise or degenerate)."""
    k = len(poly)
    if k == 1:
        return (cx - poly[0, 0]) ** 2 + (cy - poly[0, 1]) ** 2 <= r * r
    inside = np.ones(cx.size, bool) if k >= 3 else np.zeros(cx.size, bool)
    near = np.zeros(cx.size, bool)
    for i in range(k):
        a, b = poly[i], poly[(i + 1) % k]
        ex, ey = b[0] - a[0], b[1] - a[1]
        if k >= 3:
            inside &= ex * (cy - a[1]) - ey * (cx - a[0]) >= 0
        L2 = ex * ex + ey * ey
        t = np.clip(((cx - a[0]) * ex + (cy - a[1]) * ey) / L2 if L2 > 0 else 0.0, 0.0, 1.0)
        dx, dy = a[0] + t * ex - cx, a[1] + t * ey - cy
        near |= dx * dx + dy * dy <= r * r
    return inside | near


def _in_hull(hull, x, y, tol):
    """True where (x, y) is inside the convex hull or within ``tol`` of it."""
    if hull is None or len(hull) < 3:
        return np.zeros(x.size, bool)
    inside = np.ones(x.size, bool)
    for i in range(len(hull)):
        a, b = hull[i], hull[(i + 1) % len(hull)]
        ex, ey = b[0] - a[0], b[1] - a[1]
        cross = ex * (y - a[1]) - ey * (x - a[0])
        inside &= cross >= -tol * math.hypot(ex, ey)
    return inside


class TileEngine:
    """Rasterize one tile exactly as the untiled run would (see module docstring).

    Each tile is triangulated with the points within a buffer around it; the
    buffer doubles until every triangle that sets an interior cell has a
    circumdisk that reaches no unseen part of the cloud (so it is a triangle
    of the whole Delaunay triangulation).  :attr:`retries` counts the tiles
    whose buffer had to grow.

    Parameters
    ----------
    grid : Grid
        The whole output grid (tiles are windows of it).
    max_edge_m : float or None
        Longest kept triangle edge, m.
    extent : CloudExtent
        The whole cloud's extent (and hull, without ``max_edge_m``).
    buffer_m : float, optional
        First buffer, m; default ``max(10 * spacing, 4 * res, 3 * max_edge_m)``.
    serial : bool
        Use the single-threaded rasterizer (when tiles run in parallel processes).
    points : (ndarray, ndarray, ndarray), optional
        All points in memory, to verify against the actual unseen points.
    dedup : {"max", "min", "mean"}, optional
        With ``points``: they may hold duplicates, and each tile's points are
        deduplicated with this rule (``points_in`` then returns raw points).
    """

    def __init__(self, grid: Grid, max_edge_m, extent: CloudExtent, buffer_m=None, serial=False,
                 points=None, dedup=None):
        self.grid = grid
        self.serial = serial
        # In memory, (x, y, z) of all (deduplicated) points: tiles then also get the
        # hull vertices (so near-hull cells need no huge buffer), and triangles are
        # verified against the actual unseen points rather than the area they lie in.
        self.points = points
        self.dedup = None if points is None else dedup
        self.max_edge_m = max_edge_m
        self.extent = extent
        bx0, by0, bx1, by1 = extent.bbox
        area = max((bx1 - bx0) * (by1 - by0), grid.res ** 2)
        spacing = math.sqrt(area / max(extent.n, 1))
        if buffer_m is None:
            buffer_m = max(10 * spacing, 4 * grid.res)
            if max_edge_m is not None:
                buffer_m = max(buffer_m, 3 * max_edge_m)
        if max_edge_m is not None:  # the emptiness argument needs this
            buffer_m = max(buffer_m, max_edge_m + grid.res)
        self.buffer_m = float(buffer_m)
        self.retries = 0

    def _hull_dist(self, buf=None):
        """Distance of every in-memory point to the hull, exact where <= ``buf``.

        Points deep inside the polygon of the cloud's 8 extreme points only get a
        lower bound (one pass over 8 edges instead of all hull edges).
        """
        buf = self.buffer_m if buf is None else buf
        if getattr(self, "_hdist", None) is None or self._hdist_cap < buf:
            X, Y, _ = self.points
            hi = self.extent.hull_indices()
            ids = np.unique(K._extreme_points(X, Y))
            qx, qy = X[ids], Y[ids]
            order = np.argsort(np.arctan2(qy - qy.mean(), qx - qx.mean()))
            self._hdist_cap = 4.0 * buf
            self._hdist = K._dist_to_ring_capped(
                X, Y, np.ascontiguousarray(X[hi]), np.ascontiguousarray(Y[hi]),
                np.ascontiguousarray(qx[order]), np.ascontiguousarray(qy[order]),
                self._hdist_cap)
        return self._hdist

    def _bounds(self, window, buf):
        g = self.grid.window(*window)
        left, bottom, right, top = g.bounds
        return (left - buf, bottom - buf, right + buf, top + buf)

    def run(self, window, points_in):
        """Rasterize one window of the grid.

        Parameters
        ----------
        window : (int, int, int, int)
            ``(row_off, col_off, height, width)`` in :attr:`grid`.
        points_in : callable
            ``points_in((xmin, ymin, xmax, ymax))`` returns the deduplicated
            ``(x, y, z)`` arrays of the cloud inside those bounds.

        Returns
        -------
        ndarray, shape (height, width)
            Heights, NaN where no kept triangle covers a cell centre.

        Raises
        ------
        DegenerateGeometryError
            Fewer than 3 distinct points, or collinear points, in the whole cloud.
        """
        buf = self.buffer_m
        full = self.extent.bbox
        while True:
            b = self._bounds(window, buf)
            covers_all = b[0] <= full[0] and b[1] <= full[1] and b[2] >= full[2] and b[3] >= full[3]
            x, y, z = points_in(b)
            self._seen = None
            if self.points is not None and not covers_all:
                X, Y, Z = self.points
                self._seen = (X >= b[0]) & (X <= b[2]) & (Y >= b[1]) & (Y <= b[3])
                if self.max_edge_m is None:
                    # Without max_edge, cells along the hull lie under long slivers whose
                    # vertices run along the boundary: add the points near the hull.
                    near = (self._hull_dist(buf) <= buf) & ~self._seen
                    x, y, z = (np.concatenate((x, X[near])), np.concatenate((y, Y[near])),
                               np.concatenate((z, Z[near])))
                    self._seen |= near
            if self.dedup is not None:
                x, y, z = dedup_points(x, y, z, self.dedup)
            r0, c0, h, w = window
            if x.size < 3:
                if self.max_edge_m is not None and not covers_all:
                    # A kept triangle over an interior cell has its vertices in b.
                    return np.full((h, w), np.nan)
                if covers_all:
                    raise DegenerateGeometryError(
                        f"need at least 3 distinct points, got {x.size}")
                buf *= 2
                continue
            owner = np.empty((h, w), np.int32)
            try:
                out, u, v, tri = _tin_window(x, y, z, self.grid, window, self.max_edge_m, owner,
                                             self.serial)
            except DegenerateGeometryError:
                if covers_all:
                    raise
                buf *= 2
                continue
            if covers_all or self._verified(out, owner, u, v, tri, b, window):
                return out
            self.retries += 1
            buf *= 2
            logger.debug("tile %s: buffer grown to %.1f m", window, buf)

    def _verified(self, out, owner, u, v, tri, b, window):
        ox, oy = _lower_left(self.grid)
        # Points not given to this tile lie in the data extent minus the buffered
        # bounds: up to four rectangles (local frame).  No circumdisk may reach them.
        fx0, fy0, fx1, fy1 = (v - o for v, o in zip(self.extent.bbox, (ox, oy, ox, oy)))
        bx0, by0, bx1, by1 = (v - o for v, o in zip(b, (ox, oy, ox, oy)))
        rects = []
        if bx0 > fx0:
            rects.append((fx0, fy0, bx0, fy1))
        if bx1 < fx1:
            rects.append((bx1, fy0, fx1, fy1))
        cx0, cx1 = max(fx0, bx0), min(fx1, bx1)
        if by0 > fy0:
            rects.append((cx0, fy0, cx1, by0))
        if by1 < fy1:
            rects.append((cx0, by1, cx1, fy1))
        flag = np.zeros(tri.shape[0], bool)
        flag[owner[owner >= 0]] = True
        used = np.flatnonzero(flag)
        if used.size and rects:
            px, py, r = K._circumcircles(u, v, tri, used)
            hit = np.zeros(used.size, bool)
            for (x0, y0, x1, y1) in rects:
                qx = np.clip(px, x0, x1)
                qy = np.clip(py, y0, y1)
                hit |= (qx - px) ** 2 + (qy - py) ** 2 <= r * r
            if hit.any() and self.points is not None:
                X, Y, _ = self.points
                if K._unseen_point_in_disks(X - ox, Y - oy, self._seen,
                                            px[hit], py[hit], r[hit]):
                    return False
            elif hit.any():
                # Second look: points lie in the convex hull, not in the whole
                # bounding box; hull slivers bulge into the empty margin.
                hull = self.extent.hull
                if hull is None or len(hull) < 3:
                    return False
                hull = hull - np.array([ox, oy])
                for rect in rects:
                    poly = _clip_convex(hull, rect)
                    if len(poly) and _disks_meet_polygon(px[hit], py[hit], r[hit], poly).any():
                        return False
        if self.max_edge_m is None:
            empty = np.isnan(out)
            if empty.any():
                rr, cc = np.nonzero(empty)
                g = self.grid.window(*window)
                xs, ys = g.xy(rr, cc)
                if _in_hull(self.extent.hull, xs, ys, tol=1e-6 * self.grid.res).any():
                    return False
        return True


def _tiles(grid: Grid, tile_size_m):
    """Windows (row_off, col_off, height, width) of square tiles covering the grid."""
    n = max(1, int(round(tile_size_m / grid.res)))
    for r0 in range(0, grid.height, n):
        for c0 in range(0, grid.width, n):
            yield (r0, c0, min(n, grid.height - r0), min(n, grid.width - c0))


# --------------------------------------------------------------------------- files

def build_dem(input, output, *, res_m: float = 0.5, crs=None, method: str = "tin", classes=None,
              max_edge_m=None, dedup: str = "max", tile_size_m=None, cog: bool = False,
              overwrite: bool = False, quiet: bool = False, tin_output=None,
              workers=None, keep_noise: bool = False, z_min=None, z_max=None,
              outlier_k=None, outlier_std: float = 2.0, bounds=None) -> Path:
    """Build a DEM/DSM GeoTIFF from a point cloud file.

    Parameters
    ----------
    input : path-like
        LAS/LAZ/PLY/XYZ/CSV point cloud (see :func:`gisvis.pointcloud.read_points`).
    output : path-like
        Output GeoTIFF (tiled, deflate-compressed, nodata -9999).
    res_m : float
        Cell size in metres (paper: 0.5), whatever the CRS: in a CRS in feet the
        cells are ``res_m / 0.3048`` ft (``max_edge_m`` and ``tile_size_m`` too),
        heights stay in the cloud's unit, and the provenance records the metres
        given and ``crs_unit``.  A geographic CRS is refused (``CRSError``).
    crs : optional
        CRS of the input when the file has none (e.g. ``"EPSG:28992"``).
    method : {"tin", "max"}
        See :func:`points_to_dem`.
    classes : sequence of int, optional
        Keep only these ASPRS classes (e.g. ``[2, 6]`` ground and buildings).
    max_edge_m : float, optional
        Triangles with a longer edge become nodata.
    dedup : {"max", "min", "mean"}
        Height kept where points share x, y.
    tile_size_m : float, optional
        ``"tin"``: process in tiles of this size, streaming the file once per
        tile (for clouds larger than memory); automatic above
        :data:`AUTO_TILE_POINTS` points.  The output is identical.  ``"max"``
        always streams the file once and holds only the raster.
    cog : bool
        Write a Cloud Optimized GeoTIFF.
    overwrite : bool
        Replace an existing output.
    quiet : bool
        No progress bar.
    tin_output : path-like, optional
        Also save the TIN (``.ply``/``.vtk``/``.vtp``); ``"tin"`` without
        ``tile_size_m`` only.
    workers : int, optional
        Processes for triangulation (see :func:`points_to_dem`); tiles are
        spread over them.
    keep_noise : bool
        Keep ASPRS noise classes 7 and 18 (default: dropped).
    z_min, z_max : float, optional
        Height window: keep ``z_min <= z <= z_max`` (the cloud's vertical units).
    outlier_k : int, optional
        Statistical outlier filter with this many neighbours (PDAL
        ``filters.outlier``; off when None).  Needs the cloud in memory, so not
        with ``tile_size_m``.
    outlier_std : float
        Outlier threshold in standard deviations above the mean neighbour distance.
    bounds : (xmin, ymin, xmax, ymax), optional
        Read and grid only this window (COPC: only the octree nodes it meets).
        The filters (:mod:`gisvis.pointcloud.filters`) run after ``classes`` and
        ``bounds``; what each removed goes to the provenance tag and, unless
        ``quiet``, one line on stderr.

    Returns
    -------
    pathlib.Path
        The output path.  The grid is aligned to multiples of ``res_m`` and
        covers the file's extent (from its header); the GeoTIFF's
        ``gisvis_provenance`` tag records the version, parameters and input hash.

    Raises
    ------
    ParameterError, CRSError, EmptyInputError, InputFormatError,
    DegenerateGeometryError, OutputExistsError, OutputWriteError
        No partial output is left behind on any error.
    """
    import sys

    from gisvis import pointcloud
    from gisvis.pointcloud.filters import PointFilters
    from gisvis.provenance import check_output, file_sha256, provenance
    from gisvis.io.raster import write_raster

    _check_params(res_m, method, dedup, max_edge_m, tile_size_m)
    filters = PointFilters(keep_noise=keep_noise, z_min=z_min, z_max=z_max,
                           outlier_k=outlier_k, outlier_std=outlier_std)
    if filters.needs_whole_cloud and tile_size_m is not None:
        raise ParameterError("outlier_k (--outlier-k) needs the whole cloud in memory; "
                             "it cannot be combined with tile_size_m (--tile-size-m)")
    output = Path(output)
    check_output(output, overwrite)
    if tin_output is not None:
        if method != "tin":
            raise ParameterError("tin_output needs method='tin'")
        if tile_size_m is not None:
            raise ParameterError("tin_output cannot be combined with tile_size_m "
                                 "(the TIN of a tiled run is never built as a whole)")
        if Path(tin_output).suffix.lower() not in (".ply", ".vtk", ".vtp"):
            raise ParameterError(f"tin_output must end in .ply, .vtk or .vtp, got {tin_output}")
        check_output(tin_output, overwrite)
    classes = None if classes is None else [int(c) for c in classes]
    window = bounds
    bounds, n_points, file_crs = pointcloud.read_header_bounds(input, crs=crs, bounds=window)
    if window is not None:  # checked there, and clipped to the file's extent
        window = bounds
    file_crs = to_crs(file_crs)
    # _m parameters are metres whatever the CRS: the grid and the TIN work in the CRS's unit
    units = crs_units(file_crs)
    given_m = {"res_m": float(res_m), "max_edge_m": max_edge_m, "tile_size_m": tile_size_m}
    f = units.horizontal_m
    if f != 1.0:
        res_m = float(res_m) / f
        max_edge_m = None if max_edge_m is None else float(max_edge_m) / f
        tile_size_m = None if tile_size_m is None else float(tile_size_m) / f
    grid = aligned_grid(*bounds, float(res_m), file_crs)
    if tile_size_m is None and n_points > AUTO_TILE_POINTS and method == "tin" \
            and tin_output is None and not filters.needs_whole_cloud:
        area = max((bounds[2] - bounds[0]) * (bounds[3] - bounds[1]), 1.0)
        tile_size_m = math.sqrt(area * _AUTO_TILE_TARGET / n_points)
    params = {"step": "dem.build", "res_m": given_m["res_m"], "crs": file_crs.to_string(),
              "method": method, "classes": classes, "max_edge_m": given_m["max_edge_m"],
              "dedup": dedup, "tile_size_m": given_m["tile_size_m"] if given_m["tile_size_m"]
              is not None or tile_size_m is None else tile_size_m * f,
              "crs_unit": units.horizontal, "nodata": -9999.0,
              "bounds": None if window is None else [float(v) for v in window]}

    # The input's SHA-256 (for the provenance tag) is computed in a thread while the
    # cloud is read and triangulated: hashlib releases the GIL (a 2e7-point LAS: ~1 s).
    from concurrent.futures import ThreadPoolExecutor

    hasher = ThreadPoolExecutor(1)
    sha = hasher.submit(file_sha256, input) if Path(input).is_file() else None
    hasher.shutdown(wait=False)

    def tags():  # after the read: the filters' counts are part of the record
        rec = provenance({**params, "filters": filters.report.as_dict()}, [])
        rec["inputs"] = [{"name": Path(input).name,
                          "sha256": None if sha is None else sha.result()}]
        return {"gisvis_provenance": json.dumps(rec, sort_keys=True)}  # = provenance_json

    def done(path):
        if not quiet:
            print(filters.report.line(), file=sys.stderr)
        return Path(path)

    if method == "max":  # one streaming pass; only the raster is held in memory
        dem = np.full(grid.shape, np.nan)
        (ox, oy), (col0, row_top) = _lower_left(grid), _window_frame(grid, _lower_left(grid))
        parts = ([pointcloud.read_points(input, crs=crs, classes=classes, bounds=window,
                                         filters=filters)] if filters.needs_whole_cloud else
                 pointcloud.iter_point_chunks(input, crs=crs, classes=classes, bounds=window,
                                              filters=filters))
        for part in parts:
            K._max_into(dem, part.x - ox, part.y - oy, part.z, col0, row_top, float(grid.res))
        return done(write_raster(output, dem, grid, tags=tags(), cog=cog, overwrite=overwrite))
    if tile_size_m is None:
        t0 = time.perf_counter()
        cloud = pointcloud.read_points(input, crs=crs, classes=classes, bounds=window,
                                       filters=filters)
        t_read = time.perf_counter() - t0
        if tin_output is not None:
            from gisvis.dem.tin import build_tin
            tin = build_tin(cloud, crs=file_crs, dedup=dedup, max_edge_m=max_edge_m,
                            origin=_lower_left(grid))
            dem = tin_to_raster(tin, grid)
        else:
            dem, _ = points_to_dem(cloud, method="tin", max_edge_m=max_edge_m, dedup=dedup,
                                   grid=grid, workers=workers)
        t_build = time.perf_counter() - t0 - t_read
        if np.isnan(dem).all():
            raise DegenerateGeometryError(
                f"{input}: no cell centre lies in a triangle (points nearly collinear, "
                f"or max_edge_m too small for the point spacing)")
        if tin_output is not None:
            # The mesh is written first and removed again if the DEM fails.
            tin.save(tin_output, overwrite=overwrite)
            try:
                write_raster(output, dem, grid, tags=tags(), cog=cog, overwrite=overwrite)
            except BaseException:
                Path(tin_output).unlink(missing_ok=True)
                raise
            return done(output)
        t1 = time.perf_counter()
        tg = tags()
        t_hash = time.perf_counter() - t1
        path = write_raster(output, dem, grid, tags=tg, cog=cog, overwrite=overwrite)
        logger.info("dem build stages: read %.2f s (%d points), build %.2f s, hash wait %.2f s, "
                    "write %.2f s", t_read, len(cloud), t_build, t_hash,
                    time.perf_counter() - t1 - t_hash)
        return done(path)
    return done(_build_tiled(input, output, grid, crs, classes, max_edge_m, dedup, tile_size_m,
                             cog, overwrite, quiet, tags, workers, filters, window))


class _FilePoints:
    """Callable streaming the (deduplicated) points of a file inside some bounds.

    A class rather than a closure so that spawned worker processes can receive it.
    ``filters`` (point-local :class:`gisvis.pointcloud.filters.PointFilters`) and
    ``window`` (the ``bounds=`` of the build) apply as in the untiled read.
    """

    def __init__(self, path, crs, classes, dedup, filters=None, window=None):
        self.path, self.crs, self.classes, self.dedup = path, crs, classes, dedup
        self.filters, self.window = filters, window

    def __call__(self, b):
        from gisvis import pointcloud

        if self.window is not None:
            w = self.window
            b = (max(b[0], w[0]), max(b[1], w[1]), min(b[2], w[2]), min(b[3], w[3]))
            if b[0] > b[2] or b[1] > b[3]:
                return np.empty(0), np.empty(0), np.empty(0)
        xs, ys, zs = [], [], []
        try:
            for part in pointcloud.iter_point_chunks(
                    self.path, crs=self.crs, classes=self.classes, bounds=b,
                    filters=None if self.filters is None else self.filters.copy()):
                xs.append(part.x)
                ys.append(part.y)
                zs.append(part.z)
        except EmptyInputError:
            pass
        if not xs:
            return np.empty(0), np.empty(0), np.empty(0)
        return dedup_points(np.concatenate(xs), np.concatenate(ys), np.concatenate(zs),
                            self.dedup)


def _build_tiled(input, output, grid, crs, classes, max_edge_m, dedup, tile_size_m, cog,
                 overwrite, quiet, tags, workers, filters=None, window=None):
    from tqdm.auto import tqdm

    from gisvis import pointcloud
    from gisvis.io.raster import raster_window_writer

    need_hull = max_edge_m is None
    extent = CloudExtent(None)
    # this pass also counts what the filters remove (the tiles' reads count nothing)
    for part in pointcloud.iter_point_chunks(input, crs=crs, classes=classes, bounds=window,
                                             filters=filters):
        extent.merge(part.x, part.y, need_hull)
    windows = list(_tiles(grid, tile_size_m))
    nw = _resolve_workers(workers, extent.n) if len(windows) > 1 else 1
    engine = TileEngine(grid, max_edge_m, extent, serial=nw > 1)

    points_in = _FilePoints(input, crs, classes, dedup, filters, window)

    any_value = False
    with raster_window_writer(output, grid, tags=tags() if callable(tags) else tags, cog=cog,
                              overwrite=overwrite) as dst:
        with tqdm(total=len(windows), desc="DEM tiles", unit="tile", disable=quiet) as bar:
            for window, tile in _run_windows(engine, windows, points_in, nw, "spawn"):
                any_value = any_value or bool(np.isfinite(tile).any())
                dst.write_window(tile, window[0], window[1])
                bar.update(1)
        if not any_value:
            raise DegenerateGeometryError(
                f"{input}: no cell centre lies in a triangle (points nearly collinear, "
                f"or max_edge_m too small for the point spacing)")
    return Path(output)
