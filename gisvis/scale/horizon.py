"""Distributed horizon batch: the task that runs one partition on a worker.

The batch itself (validation, checkpoint, assembly) is
:func:`gisvis.horizon.batch.horizon_batch`; give it ``client=``,
``workers=`` or ``scheduler=`` to run its partitions here on dask.
:func:`run_horizon_batch` is the same call returning a
:class:`~gisvis.scale.executors.RunSummary` (stations, partitions, seconds,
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
    from ..horizon import batch as B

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
                      **kwargs):
    """:func:`gisvis.horizon.batch.horizon_batch`, returning a run summary.

    Parameters
    ----------
    dsm, stations, output
        As in :func:`~gisvis.horizon.batch.horizon_batch`.
    client, workers, scheduler
        Executor (at most one; none = in-process), see
        :func:`gisvis.scale.executors.get_executor`.
    **kwargs
        Every other keyword of :func:`~gisvis.horizon.batch.horizon_batch`.

    Returns
    -------
    RunSummary
        ``.output`` is the GeoPackage; ``.line()`` one summary line.
    """
    import inspect

    from ..horizon import batch as B

    sig = inspect.signature(B.horizon_batch)
    unknown = set(kwargs) - set(sig.parameters)
    if unknown:
        from ..errors import ParameterError
        raise ParameterError(f"unknown keyword(s) for horizon_batch: {sorted(unknown)}")
    bound = sig.bind(dsm, stations, output, client=client, workers=workers,
                     scheduler=scheduler, **kwargs)
    bound.apply_defaults()
    args = dict(bound.arguments)
    return B._run_batch(args.pop("dsm"), args.pop("stations"), args.pop("output"), **args)
