"""Streamed city-size DEM build (layer 9): spill points to per-tile files, then grid tile by tile.

:func:`build_dem_streamed` turns a point cloud of 10^8 points into a tiled
(COG) GeoTIFF with bounded memory, resumably:

1. **Spill pass.**  The file is read once in chunks
   (:func:`gisvis.pointcloud.iter_point_chunks`).  Each point is appended to
   the binary file of every output tile whose buffered bounds (tile grown by
   ``buffer_m``) contain it, so a tile's file holds exactly the points its
   triangulation needs.  Memory: one chunk.
2. **Tile pass.**  Each tile loads its file and is rasterized by the public
   :class:`gisvis.dem.build.TileEngine` (``method="tin"``) or
   :func:`gisvis.dem.build.points_to_dem` (``"max"``) on the tile's grid
   (same cell centres as the whole grid: the grid is aligned to multiples of
   ``res_m``).  Tiles run on the ``executor=`` of every batch: in process
   (``"tin"`` tiles spread over forked workers, one per core up to 4),
   ``"processes:N"``, a dask ``Client`` or ``"tcp://HOST:PORT"`` (dask
   workers then need the work folder, which lies beside the output, under the
   same path).  Memory: one tile plus buffer.
3. Finished tiles are written window by window with
   :func:`gisvis.io.raster.raster_window_writer` (atomic; COG by default).

**Checkpoint.**  The spill files and one part (.npy bytes) per finished tile
live in ``<output>.work/`` with a :class:`~gisvis.batch.checkpoint.Checkpoint`
(run key: the parameters, the input's SHA-256, the gisvis version).  A rerun
after an interruption skips the spill pass once it finished and every
recorded tile, as the other batches skip their finished items; other
parameters or another input raise :class:`~gisvis.errors.CheckpointError`
unless ``resume=False`` or ``overwrite=True``.  The work folder is removed
when the GeoTIFF is complete.

The result equals the untiled :func:`gisvis.dem.build.build_dem` bit for
bit: each tile goes through the same verified tile engine as
:func:`~gisvis.dem.build.build_dem`'s tiling (every triangle that sets an
interior cell has a circumdisk that reaches no unseen part of the data's
convex hull, and the buffer doubles until that holds).  The buffer starts at
``buffer_m`` (default ``max(10 * spacing, 4 * res_m, 3 * max_edge_m)``,
spacing = mean point spacing from the header count); the spill files hold a
little more (``buffer_m + 2 * res_m``), so a tile whose first buffer
verifies reads only its own file, and a tile whose buffer has to grow
gathers the points of its neighbours' files (each point from the file of the
tile it lies in, so none twice).  Sparse or very uneven clouds only cost
time, never correctness; ``method="max"`` needs no buffer.  The convex hull
(for clouds without ``max_edge_m``) is accumulated during the spill pass.
Exactly cocircular points, where the Delaunay triangulation is not unique,
are the one case this cannot cover (as for ``build_dem``).
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import shutil
import time
import zlib
from pathlib import Path

import numpy as np

from gisvis._validate import finite, one_of, positive
from gisvis.batch import _kernels as K
from gisvis.batch.checkpoint import work_dir_for
from gisvis.batch.executors import InProcessExecutor
from gisvis.errors import DegenerateGeometryError, EmptyInputError
from gisvis.grid import Grid, aligned_grid, to_crs

__all__ = ["build_dem_streamed", "work_dir_for"]

logger = logging.getLogger(__name__)


def _tile_windows(grid: Grid, n: int):
    nty, ntx = math.ceil(grid.height / n), math.ceil(grid.width / n)
    out = []
    for ty in range(nty):
        for tx in range(ntx):
            r0, c0 = ty * n, tx * n
            out.append((ty * ntx + tx, (r0, c0, min(n, grid.height - r0), min(n, grid.width - c0))))
    return out, nty, ntx


def _core_tiles(x, y, grid, tile_m, nty, ntx):
    """(ty, tx) of the tile each point lies in (points on the far edges: the last tile)."""
    tx = np.clip(np.floor((x - grid.x0) / tile_m), 0, ntx - 1).astype(np.int64)
    ty = np.clip(np.floor((grid.y_top - y) / tile_m), 0, nty - 1).astype(np.int64)
    return ty, tx


def _spill(input, spill, grid, n, nty, ntx, buf, crs, classes, chunk_size, progress,
           extent=None, need_hull=False, filters=None, window=None):
    """Append every point to the file of each tile whose buffered bounds hold it.

    ``extent`` (a :class:`gisvis.dem.build.CloudExtent`), when given, grows by every
    chunk (bounding box, count and, with ``need_hull``, the convex hull).
    """
    from tqdm.auto import tqdm

    from gisvis import pointcloud

    tile_m = n * grid.res
    counts = np.zeros(nty * ntx, np.int64)
    n_read = 0
    t0 = time.perf_counter()
    with tqdm(desc="spill points", unit="pt", unit_scale=True, disable=not progress) as bar:
        for part in pointcloud.iter_point_chunks(input, chunk_size=chunk_size, crs=crs,
                                                 classes=classes, bounds=window,
                                                 filters=filters):
            x, y, z = part.x, part.y, part.z
            n_read += x.size
            if extent is not None:
                extent.merge(x, y, need_hull)
            # one O(n) pass groups the points by tile (a point near an edge goes to each
            # tile whose buffered bounds hold it)
            off, xyz = K._bucket_by_tile(x, y, z, float(grid.x0), float(grid.y_top),
                                         float(tile_m), float(buf), nty, ntx)
            for t in np.flatnonzero(np.diff(off)):
                with open(spill / f"{t}.bin", "ab") as f:
                    xyz[off[t]:off[t + 1]].tofile(f)
            counts += np.diff(off)
            del xyz
            bar.update(x.size)
    logger.info("spilled %d points into %d tile files (%.2fx) in %.1f s", n_read,
                int((counts > 0).sum()), counts.sum() / max(n_read, 1), time.perf_counter() - t0)
    return counts, n_read


class _SpillPoints:
    """``points_in(bounds)`` for the tile engine, served from the spill files.

    A class rather than a closure so that dask can ship it to a worker.
    Bounds inside the tile's own spill region are served from its own file;
    wider bounds (a grown buffer) gather, from each tile file they touch,
    the points lying in that tile, so no point is taken twice.
    """

    def __init__(self, spill, grid_args, n, nty, ntx, spill_buf, tid, dedup):
        self.spill, self.grid_args, self.n = str(spill), grid_args, n
        self.nty, self.ntx, self.spill_buf, self.tid, self.dedup = nty, ntx, spill_buf, tid, dedup
        self.files_read = 0
        self._own = None

    def _load(self, t):
        path = os.path.join(self.spill, f"{t}.bin")
        if not os.path.exists(path):
            return np.empty((0, 3))
        self.files_read += 1
        return np.fromfile(path, dtype=np.float64).reshape(-1, 3)

    def __call__(self, b):
        from gisvis.dem.tin import dedup_points

        g = Grid(*self.grid_args)
        tile_m = self.n * g.res
        ty, tx = divmod(self.tid, self.ntx)
        # own spill region (tile grown by spill_buf), less a cell for rounding
        sb = self.spill_buf - g.res
        ox0, oy1 = g.x0 + tx * tile_m, g.y_top - ty * tile_m
        own = (ox0 - sb, oy1 - tile_m - sb, ox0 + tile_m + sb, oy1 + sb)
        if b[0] >= own[0] and b[1] >= own[1] and b[2] <= own[2] and b[3] <= own[3]:
            if self._own is None:
                self._own = self._load(self.tid)
            xyz = self._own
        else:
            tx0, tx1 = (int(np.clip(np.floor((v - g.x0) / tile_m), 0, self.ntx - 1))
                        for v in (b[0], b[2]))
            ty0, ty1 = (int(np.clip(np.floor((g.y_top - v) / tile_m), 0, self.nty - 1))
                        for v in (b[3], b[1]))
            parts = []
            for t_y in range(ty0, ty1 + 1):
                for t_x in range(tx0, tx1 + 1):
                    a = self._load(t_y * self.ntx + t_x)
                    if len(a):
                        cy, cx = _core_tiles(a[:, 0], a[:, 1], g, tile_m, self.nty, self.ntx)
                        parts.append(a[(cy == t_y) & (cx == t_x)])
            xyz = np.concatenate(parts) if parts else np.empty((0, 3))
        x, y, z = K._xyz_in_box(np.ascontiguousarray(xyz), float(b[0]), float(b[1]),
                                float(b[2]), float(b[3]))
        return dedup_points(x, y, z, self.dedup)


def _dem_tile(item, grid_args, method, max_edge_m, dedup, workers, tin=None):
    """Rasterize one tile from its spill file -> (float32 array, meta).

    ``tin`` = ``(extent, buffer_m, spill_buf, n, nty, ntx, serial, spill_dir)`` for
    ``method="tin"``: the tile goes through the verified tile engine.
    """
    from gisvis.dem.build import TileEngine, points_to_dem
    from gisvis.batch.executors import peak_rss_mb

    (tid, window), path = item
    g = Grid(*grid_args)
    tg = g.window(*window)
    h, w = window[2], window[3]
    t0 = time.perf_counter()
    n_pts = 0
    retries = 0
    out = np.full((h, w), np.nan, np.float32)
    if method == "tin" and tin is not None:
        extent, buffer_m, spill_buf, n, nty, ntx, serial, spill_dir = tin
        if path is not None and os.path.exists(path):
            n_pts = os.path.getsize(path) // 24
        engine = TileEngine(g, max_edge_m, extent, buffer_m=buffer_m, serial=serial)
        points_in = _SpillPoints(spill_dir, grid_args, n, nty, ntx, spill_buf, tid, dedup)
        try:
            out = engine.run(window, points_in).astype(np.float32)
        except DegenerateGeometryError:
            pass  # too few distinct points in the whole cloud: nodata
        retries = engine.retries
    elif path is not None and os.path.exists(path):
        xyz = np.fromfile(path, dtype=np.float64).reshape(-1, 3)
        n_pts = len(xyz)
        if n_pts >= 1:
            try:
                dem, _ = points_to_dem((xyz[:, 0].copy(), xyz[:, 1].copy(), xyz[:, 2].copy()),
                                       method=method, max_edge_m=max_edge_m, dedup=dedup,
                                       grid=tg, workers=workers)
                out = dem.astype(np.float32)
            except DegenerateGeometryError:
                pass  # collinear or too few distinct points: the tile stays nodata
        del xyz
    return out, {"points": n_pts, "seconds": time.perf_counter() - t0, "pid": os.getpid(),
                 "peak_rss_mb": peak_rss_mb(), "retries": retries}


def _tile_part_task(part, grid_args, method, max_edge_m, dedup, workers, tin=None):
    """One tile -> (part bytes, .npy, meta), for the checkpointed tile pass."""
    arr, meta = _dem_tile(part.data, grid_args, method, max_edge_m, dedup, workers, tin)
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    meta["any_value"] = bool(np.isfinite(arr).any())
    # Raw .npy bytes: zlib (even at level 1) cost a fifth of the tile pass; parts are
    # transient (removed with the work folder) and the GeoTIFF is compressed anyway.
    return buf.getvalue(), meta


def _tile_from_part(data: bytes) -> np.ndarray:
    if not data.startswith(b"\x93NUMPY"):  # a part compressed by an earlier version
        data = zlib.decompress(data)
    return np.load(io.BytesIO(data), allow_pickle=False)


def _spill_record(counts, n_read, extent) -> bytes:
    """The spill pass's result (tile point counts, points read, cloud extent) as bytes."""
    buf = io.BytesIO()
    ext = {} if extent is None else {
        "bbox": np.asarray(extent.bbox if extent.bbox is not None else [np.nan] * 4, float),
        "n": np.int64(extent.n),
        "hull": np.asarray(extent.hull if extent.hull is not None else np.empty((0, 2)), float)}
    np.savez(buf, counts=counts, n_read=np.int64(n_read), **ext)
    return buf.getvalue()


def _spill_from_record(data: bytes, with_extent: bool):
    from gisvis.dem.build import CloudExtent

    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        counts, n_read = z["counts"], int(z["n_read"])
        extent = None
        if with_extent:
            hull = z["hull"]
            extent = CloudExtent(tuple(float(v) for v in z["bbox"]), int(z["n"]),
                                 hull=hull if len(hull) else None)
    return counts, n_read, extent


_SPILL = "spill"  # checkpoint entry recording a finished spill pass


def _default_workers() -> int:
    """Forked tile workers of an in-process run: one per available core, at most 4."""
    import multiprocessing as mp

    if "fork" not in mp.get_all_start_methods():
        return 1
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    return max(1, min(cpus, 4))


class _ForkedTiles(InProcessExecutor):
    """In process, with the tiles spread over ``n`` forked worker processes.

    Triangle holds the GIL, so threads cannot share the tile pass; forked
    children inherit the spill index and the tile engine without pickling and
    send back only what each task returns (with a checkpoint: the part's hash
    and meta, the part file is written by the child).  The first item runs in
    this process, which loads the compiled kernels once before the fork.
    """

    label = "in-process (forked tile workers)"

    def __init__(self, n: int):
        self.n_workers = int(n)

    def map_unordered(self, fn, items, *args):
        items = list(items)
        if self.n_workers <= 1 or len(items) <= 2:
            yield from super().map_unordered(fn, items, *args)
            return
        from gisvis.procs import fork_map

        yield items[0], fn(items[0], *args)
        rest = items[1:]
        for k, payload in fork_map(fn, rest, self.n_workers, args=args, what="DEM tile worker"):
            yield rest[k], payload


def build_dem_streamed(input, output, *, res_m: float = 0.5, crs=None, method: str = "tin",
                       classes=None, max_edge_m=None, tile_size_m: float = 250.0,
                       buffer_m=None, cog: bool = True, overwrite: bool = False,
                       resume: bool = True, executor=None, progress: bool = True,
                       dedup: str = "max", chunk_size: int = 2_000_000,
                       keep_noise: bool = False, z_min=None, z_max=None, bounds=None):
    """Build a DEM/DSM GeoTIFF from a point cloud too large for memory.

    Parameters
    ----------
    input : path-like
        LAS/LAZ (streamed) or another format :func:`gisvis.pointcloud.read_points`
        reads (loaded once, then sliced).
    output : path-like
        Output GeoTIFF (tiled, deflate, nodata -9999; COG unless ``cog=False``).
    res_m : float
        Cell size, m.
    crs : optional
        CRS of the input when the file has none.
    method : {"tin", "max"}
        As in :func:`gisvis.dem.build.points_to_dem`.
    classes : sequence of int, optional
        Keep only these ASPRS classes.
    max_edge_m : float, optional
        Triangles with a longer edge leave their cells nodata.
    tile_size_m : float
        Side of the processing tiles (rounded to whole cells).
    buffer_m : float, optional
        First buffer of each tile's triangulation (points beyond the tile's
        edge); default ``max(10 * spacing, 4 * res_m, 3 * max_edge_m)`` (0 for
        ``"max"``).  A tile whose triangles cannot be verified with it doubles
        it (module docstring), so a small value costs time, not accuracy.
    cog : bool
        Write a Cloud Optimized GeoTIFF.
    overwrite : bool
        Replace an existing output; also discards a checkpoint made with other
        parameters.
    resume : bool
        Reuse the work folder of an interrupted run with the same parameters
        and input (finished spill pass and tiles are skipped); False starts afresh.
    executor : optional
        Where the tiles run: ``None`` (in process: ``"tin"`` tiles spread
        over forked worker processes, one per available core up to 4;
        ``method="max"`` tiles fork their own workers), ``"processes:N"``, a
        :class:`distributed.Client` or ``"tcp://HOST:PORT"``
        (:func:`gisvis.batch.executors.check_executor`).
    progress : bool
        tqdm bars for the spill and the tiles.
    dedup : {"max", "min", "mean"}
        Height kept where points share x, y.
    chunk_size : int
        Points read per chunk in the spill pass.
    keep_noise, z_min, z_max, bounds
        As in :func:`gisvis.dem.build_dem` (the point-local filters run on each chunk of
        the spill pass; the statistical outlier filter needs the cloud in memory and is
        not offered here).  What they removed goes to the provenance tag (not counted
        again when the spill pass is resumed).

    Returns
    -------
    RunSummary
        ``.output`` is ``output`` (the summary is path-like); ``n_items``
        counts points read, ``n_partitions`` tiles, ``resumed_partitions``
        the tiles taken from the checkpoint, ``recomputed_partitions`` the
        tiles whose buffer had to grow to verify (plus corrupt parts computed
        again), ``worker_peak_rss_mb`` maps process id to peak resident memory
        (MiB) of every process that ran tiles (this one included).  Its
        ``gisvis_provenance`` tag records the parameters; ``filter_line`` (when the
        spill pass ran, not resumed) says what the filters removed.

    Raises
    ------
    ParameterError, CRSError, EmptyInputError, InputFormatError,
    DegenerateGeometryError, OutputExistsError, CheckpointError
        No partial output is left behind on error; an interrupted run leaves
        ``<output>.work/`` for the rerun to resume from.
    """
    from tqdm.auto import tqdm

    from gisvis import __version__, pointcloud
    from gisvis.batch.checkpoint import Checkpoint, run_key, write_part
    from gisvis.batch.executors import (RunSummary, check_executor, get_executor,
                                        map_partitions, peak_rss_mb)
    from gisvis.batch.partition import Partition
    from gisvis.dem.build import METHODS, CloudExtent
    from gisvis.io.raster import raster_window_writer
    from gisvis.pointcloud.filters import PointFilters
    from gisvis.provenance import check_output, provenance

    t_start = time.perf_counter()
    res_m = positive("res_m", res_m)
    tile_size_m = positive("tile_size_m", tile_size_m)
    max_edge_m = positive("max_edge_m", max_edge_m, allow_none=True)
    one_of("method", method, METHODS)
    if buffer_m is not None:
        finite("buffer_m", buffer_m, nonneg=True)
    check_executor(executor)
    output = Path(output)
    check_output(output, overwrite)
    classes = None if classes is None else [int(c) for c in classes]

    filters = PointFilters(keep_noise=keep_noise, z_min=z_min, z_max=z_max)
    window = bounds
    bounds, n_header, file_crs = pointcloud.read_header_bounds(input, crs=crs, bounds=window)
    if window is not None:  # checked there, and clipped to the file's extent
        window = bounds
    file_crs = to_crs(file_crs)
    grid = aligned_grid(*bounds, res_m, file_crs)
    area = max((bounds[2] - bounds[0]) * (bounds[3] - bounds[1]), res_m ** 2)
    spacing = math.sqrt(area / max(n_header, 1))
    if buffer_m is not None:
        buf = float(buffer_m)
    elif method == "max":
        buf = 0.0
    else:
        buf = max(10 * spacing, 4 * res_m, 3 * max_edge_m if max_edge_m else 0.0)
    n = max(1, int(round(tile_size_m / res_m)))
    tiles, nty, ntx = _tile_windows(grid, n)
    params = {"step": "dem.build_streamed", "res_m": res_m, "crs": file_crs.to_string(),
              "method": method, "classes": classes, "max_edge_m": max_edge_m,
              "dedup": dedup, "tile_size_m": n * res_m, "buffer_m": buf,
              "nodata": -9999.0, "bounds": None if window is None else list(window),
              **{k: v for k, v in filters.settings().items() if not k.startswith("outlier")}}
    record = provenance(params, [input])  # hashes the input once, for the tag and the key
    tags = {"gisvis_provenance": json.dumps(record, sort_keys=True)}
    ident = {"name": Path(input).name, "sha256": record["inputs"][0]["sha256"]}
    # chunk_size sets the order of points in the spill files: part of the key
    key = run_key({"params": params, "input": ident, "chunk_size": int(chunk_size),
                   "software": __version__, "v": 1})
    work = work_dir_for(output)
    ck = Checkpoint.open(work, key=key, meta={"params": params, "input": ident}, resume=resume,
                         overwrite=overwrite, version=1, what="point cloud", prefix="tile_",
                         suffix=".npz")
    summary = RunSummary(output=output, n_partitions=len(tiles))
    summary.filter_line = None  # set by a spill pass that runs here (not on resume)
    summary.recomputed_partitions = len([b for b in ck.verify() if b != _SPILL])

    spill = work / "spill"
    extent = None
    spill_buf = buf
    if method == "tin":
        if max_edge_m is not None:  # the engine's emptiness argument needs this much
            buf = max(buf, max_edge_m + res_m)
        spill_buf = buf + 2 * res_m  # a margin so a first-try tile reads only its file
    if _SPILL in ck.chunks and spill.is_dir():
        counts, n_read, extent = _spill_from_record(ck.read_part(_SPILL), method == "tin")
        logger.info("spill pass resumed from %s", work)
    else:
        shutil.rmtree(spill, ignore_errors=True)  # a torn pass appended to some files
        spill.mkdir()
        if method == "tin":
            extent = CloudExtent(None)
        try:
            counts, n_read = _spill(input, spill, grid, n, nty, ntx, spill_buf, crs, classes,
                                    int(chunk_size), progress, extent=extent,
                                    need_hull=max_edge_m is None, filters=filters,
                                    window=window)
        except EmptyInputError:
            ck.remove()  # no point passed the filters: a property of the input, nothing to resume
            raise
        record["params"]["filters"] = filters.report.as_dict()
        tags = {"gisvis_provenance": json.dumps(record, sort_keys=True)}
        summary.filter_line = filters.report.line()
        sha = write_part(ck.part_path(_SPILL), _spill_record(counts, n_read, extent))
        ck.record(_SPILL, [], sha)
    summary.n_items = int(n_read)
    grid_args = (grid.x0, grid.y_top, grid.res, grid.width, grid.height, grid.crs)
    parts = [Partition(index=i, name=f"{tid:06d}", rows=np.array([tid]),
                       tile=divmod(tid, ntx), bounds=grid.window(*win).bounds, window=win,
                       data=((tid, win), str(spill / f"{tid}.bin") if counts[tid] else None))
             for i, (tid, win) in enumerate(tiles)]
    done = [p for p in parts if p.name in ck.chunks]
    summary.resumed_partitions = summary.resumed_items = len(done)
    any_value = False
    n_grown = 0
    t0 = time.perf_counter()
    if executor is None and method == "tin":
        executor = _ForkedTiles(_default_workers())
    with get_executor(executor) as ex:
        summary.ran_on(ex)
        dask = ex.kind == "dask"
        # in-process "max": points_to_dem forks its own workers; tiles in forked workers or
        # on dask: one single-threaded process per task
        serial = dask or getattr(ex, "n_workers", 1) > 1
        tin = None if method != "tin" else (extent, buf, spill_buf, n, nty, ntx, serial,
                                             str(spill))
        args = (grid_args, method, max_edge_m, dedup, 1 if dask else None, tin)
        with raster_window_writer(output, grid, tags=tags, cog=cog,
                                  overwrite=overwrite) as dst, \
                tqdm(total=len(parts), initial=len(done), desc="DEM tiles", unit="tile",
                     disable=not progress) as bar:
            for p in done:
                arr = _tile_from_part(ck.read_part(p.name))
                any_value = any_value or bool(np.isfinite(arr).any())
                dst.write_window(arr, p.window[0], p.window[1])
            for p, meta in map_partitions(_tile_part_task, parts, args=args, executor=ex,
                                          checkpoint=ck, keys=lambda q: ([q.name], None)):
                if meta["any_value"]:
                    any_value = True
                    dst.write_window(_tile_from_part(ck.read_part(p.name)), p.window[0],
                                     p.window[1])
                n_grown += meta.get("retries", 0) > 0
                pid = meta["pid"]
                summary.worker_peak_rss_mb[pid] = max(
                    summary.worker_peak_rss_mb.get(pid, 0.0), meta["peak_rss_mb"])
                bar.update(1)
            if not any_value:
                ck.remove()  # a property of the input, not an interruption: nothing to resume
                raise DegenerateGeometryError(
                    f"{input}: no cell centre lies in a triangle (points nearly collinear, "
                    f"or max_edge_m too small for the point spacing)")
    summary.compute_seconds = time.perf_counter() - t0
    summary.n_computed = int(n_read)
    summary.recomputed_partitions += int(n_grown)  # tiles whose buffer had to grow
    ck.remove()
    me = os.getpid()
    summary.worker_peak_rss_mb[me] = max(summary.worker_peak_rss_mb.get(me, 0.0), peak_rss_mb())
    summary.seconds = time.perf_counter() - t_start
    logger.info("streamed DEM: %d points, %d tiles of %d x %d cells (buffer %.1f m, grown "
                "for %d tiles), %.1f s, peak RSS %.0f MiB", summary.n_items, len(tiles), n, n,
                buf, n_grown, summary.seconds, max(summary.worker_peak_rss_mb.values()))
    return summary
