"""Distributed horizon batch: the task that runs one partition on a worker.

The batch itself (validation, checkpoint, assembly) is
:func:`gisvis.batch.horizons.horizon_batch`; give it ``client=``,
``workers=`` or ``scheduler=`` to run its partitions here on dask.
:func:`run_horizon_batch` is the same call returning a
:class:`~gisvis.batch.executors.RunSummary` (stations, partitions, seconds,
stations/s, resumed partitions, worker peak memory) instead of the path.

A task receives its partition (the station rows), the DSM (a file path, read
only in the partition's window; or an in-memory ``(array, Grid)`` scattered
once to every worker) and the sweep parameters, computes the sky masks with
numba on one thread, and returns the chunk's ``.npz`` bytes, which the
executor layer writes as the part file on the worker.
"""

from __future__ import annotations

import time

__all__ = ["run_horizon_batch"]


def _partition_task(part, dsm_ref, kw):
    """Sky masks of one partition -> (npz bytes, meta)."""
    from gisvis.batch import horizons as B

    t0 = time.perf_counter()
    src = dsm_ref if isinstance(dsm_ref, B._DSM) else B._DSM(dsm_ref)
    stations = part.data
    xs = stations["x_m"].to_numpy(float)
    ys = stations["y_m"].to_numpy(float)
    r0, c0, h, w = B._window_for(src.grid, xs, ys, kw["max_distance_m"])
    # the window actually read (clipped to the DSM), for memory accounting
    r1, c1 = min(r0 + h, src.grid.height), min(c0 + w, src.grid.width)
    cells = max(r1 - max(r0, 0), 0) * max(c1 - max(c0, 0), 0)
    masks = B._compute_chunk(src, stations, kw)
    return B._chunk_bytes(masks), {"n": len(masks), "window_cells": int(cells),
                                   "compute_s": time.perf_counter() - t0}


def run_horizon_batch(dsm, stations, output, *, client=None, workers=None, scheduler=None,
                      block_size_m=None, chunk_size=None, memory_mb: float = 400.0,
                      **kwargs):
    """:func:`gisvis.batch.horizons.horizon_batch`, returning a run summary.

    Parameters
    ----------
    dsm, stations, output
        As in :func:`~gisvis.batch.horizons.horizon_batch` (``output`` a
        ``.gpkg`` or ``.parquet``).
    client, workers, scheduler
        Executor (at most one; none = in-process), see
        :func:`gisvis.batch.executors.get_executor`.
    block_size_m, chunk_size : optional
        Tiling of the stations.  When neither is given they are chosen by
        :func:`gisvis.batch.partition.auto_tiling` (tiles ``4 *
        max_distance_m`` wide, capped so that window + results fit
        ``memory_mb``): each partition then reads 2.25 DSM cells per tile
        cell instead of 4 with ``horizon_batch``'s defaults (``2 *
        max_distance_m``, 256 stations).  Results are the same for any
        tiling.
    memory_mb : float
        Budget of one partition's window and results for the automatic tiling.
    **kwargs
        Every other keyword of :func:`~gisvis.batch.horizons.horizon_batch`.

    Returns
    -------
    RunSummary
        ``.output`` is the GeoPackage / GeoParquet; ``.line()`` one summary line.
    """
    import inspect

    from gisvis.batch import horizons as B
    from gisvis.errors import ParameterError

    sig = inspect.signature(B.horizon_batch)
    unknown = set(kwargs) - set(sig.parameters)
    if unknown:
        raise ParameterError(f"unknown keyword(s) for horizon_batch: {sorted(unknown)}")
    if block_size_m is None and chunk_size is None:
        block_size_m, chunk_size = _auto_tiling(dsm, kwargs, memory_mb)
    elif chunk_size is None:
        chunk_size = sig.parameters["chunk_size"].default
    bound = sig.bind(dsm, stations, output, client=client, workers=workers,
                     scheduler=scheduler, block_size_m=block_size_m, chunk_size=chunk_size,
                     **kwargs)
    bound.apply_defaults()
    args = dict(bound.arguments)
    return B._run_batch(args.pop("dsm"), args.pop("stations"), args.pop("output"), **args)


def _auto_tiling(dsm, kwargs, memory_mb):
    """(block_size_m, chunk_size) from :func:`~gisvis.batch.partition.auto_tiling`."""
    import math
    import os

    from gisvis.batch.partition import auto_tiling

    maxd = kwargs.get("max_distance_m", 300.0)
    step = kwargs.get("step_deg", 1.0)
    if isinstance(dsm, (str, os.PathLike)):
        from gisvis.io.raster import open_raster_grid
        res = open_raster_grid(dsm)[0].res
    else:
        try:
            res = dsm[1].res
        except (TypeError, IndexError, AttributeError):
            return None, 256  # horizon_batch reports the bad DSM
    try:
        n_az = max(1, int(round(360.0 / float(step))))
        ok = math.isfinite(float(maxd)) and float(maxd) > 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        return None, 256  # horizon_batch reports the bad parameter
    # per station: 7 arrays of n_az float64, held as masks, as npz and in the kernel output
    return auto_tiling(float(maxd), float(res), 3 * 7 * 8 * n_az, memory_mb=memory_mb)
