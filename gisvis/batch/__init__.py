"""Many-item jobs (layer 9): partitioned, checkpointed, resumable; in process or on dask.

* :mod:`.executors` -- in process, a LocalCluster, or an existing dask cluster, and the
  generic :func:`~.executors.map_partitions`.
* :mod:`.partition` -- stations binned into square tiles with buffered DSM windows.
* :mod:`.checkpoint` -- crash-safe manifest + append-only journal with the per-partition
  SHA-256 of the part files.
* :mod:`.horizons` -- sky masks of a station list.
* :mod:`.sessions`, :mod:`.positions`, :mod:`.shadow_matches` -- many phone sessions.
* :mod:`.dem_streamed` -- streamed city-size DEM builds.

Nothing here imports dask until a cluster is asked for.
"""

from gisvis._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "Checkpoint": "checkpoint", "CorruptPartError": "checkpoint", "read_state": "checkpoint",
    "run_key": "checkpoint",
    "DaskExecutor": "executors", "InProcessExecutor": "executors", "RunSummary": "executors",
    "get_executor": "executors", "map_partitions": "executors", "open_client": "executors",
    "Partition": "partition", "auto_tiling": "partition", "buffered_window": "partition",
    "partition_stations": "partition", "raster_values_at": "partition",
    "station_tiles": "partition",
    "horizon_batch": "horizons", "read_stations": "horizons",
    "run_horizon_batch": "_horizon_task",
    "run_position_batch": "positions", "run_shadow_batch": "shadow_matches",
    "build_dem_streamed": "dem_streamed", "run_dem_streamed": "dem_streamed",
}, submodules=("checkpoint", "executors", "partition", "horizons", "sessions", "positions",
               "shadow_matches", "dem_streamed"))
