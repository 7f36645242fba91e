"""Many-item jobs (layer 9): one function per job, the same ``executor=`` for all.

* :func:`~.horizons.horizon_batch` -- sky masks of a station list.
* :func:`~.positions.position_batch` -- the paper's method over many phone sessions.
* :func:`~.shadow_matches.shadow_batch` -- shadow matching of many sessions.
* :func:`~.dem_streamed.build_dem_streamed` -- streamed city-size DEM builds.

Each takes ``executor=``: ``None`` (in process), ``"processes:N"`` (a local
pool of N worker processes), a :class:`distributed.Client`, or a scheduler
address ``"tcp://HOST:PORT"`` (parsed once by :func:`~.executors.check_executor`),
and each keeps a crash-safe checkpoint beside its output (``resume=``,
``overwrite=``): a rerun after an interruption skips the finished items.
The pieces they share:

* :mod:`.executors` -- :func:`~.executors.get_executor` and the generic
  :func:`~.executors.map_partitions`.
* :mod:`.partition` -- stations binned into square tiles with buffered DSM windows.
* :mod:`.checkpoint` -- crash-safe manifest + append-only journal with the per-partition
  SHA-256 of the part files.
* :mod:`.sessions` -- the sessions list and the checkpointed engine of the session batches.

Nothing here imports dask until a cluster is asked for.
"""

from gisvis._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "Checkpoint": "checkpoint", "CorruptPartError": "checkpoint", "read_state": "checkpoint",
    "run_key": "checkpoint",
    "DaskExecutor": "executors", "InProcessExecutor": "executors", "RunSummary": "executors",
    "check_executor": "executors", "get_executor": "executors",
    "map_partitions": "executors",
    "Partition": "partition", "auto_tiling": "partition", "buffered_window": "partition",
    "partition_stations": "partition", "raster_values_at": "partition",
    "station_tiles": "partition",
    "horizon_batch": "horizons", "read_stations": "horizons",
    "BatchResult": "sessions", "read_sessions": "sessions",
    "position_batch": "positions", "shadow_batch": "shadow_matches",
    "build_dem_streamed": "dem_streamed",
}, submodules=("checkpoint", "executors", "partition", "horizons", "sessions", "positions",
               "shadow_matches", "dem_streamed"))
