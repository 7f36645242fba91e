"""Scale-out: partitioned, checkpointed batches on dask.distributed.

* :mod:`.executors` -- in-process / LocalCluster (``workers=N``) / scheduler
  address (``scheduler="tcp://host:port"``) / ``client=``, and the generic
  :func:`~.executors.map_partitions` that future batches plug into.
* :mod:`.partition` -- stations binned into square tiles with buffered DSM
  windows.
* :mod:`.checkpoint` -- crash-safe manifest + append-only journal with the
  per-partition SHA-256 of the part files.
* :mod:`.geoparquet` -- GeoParquet output of the merges (``-o OUT.parquet``).
* :mod:`.horizon` -- the distributed horizon batch task
  (:func:`gisvis.horizon.batch.horizon_batch` with ``client=``...).
* :mod:`.dem` -- streamed city-size DEM build (:func:`~.dem.build_dem_streamed`),
  tiles verified like :func:`gisvis.dem.build.build_dem`'s.

Nothing here imports dask until a cluster is asked for.
"""

from .checkpoint import Checkpoint, CorruptPartError, read_state, run_key
from .executors import (DaskExecutor, InProcessExecutor, RunSummary, get_executor,
                        map_partitions, open_client)
from .partition import (Partition, auto_tiling, buffered_window, partition_stations,
                        raster_values_at, station_tiles)

__all__ = ["Checkpoint", "CorruptPartError", "read_state", "run_key", "DaskExecutor",
           "InProcessExecutor", "RunSummary", "get_executor", "map_partitions", "open_client",
           "Partition", "auto_tiling", "buffered_window", "partition_stations",
           "raster_values_at", "station_tiles", "run_horizon_batch", "build_dem_streamed"]


def __getattr__(name):
    if name == "run_horizon_batch":
        from .horizon import run_horizon_batch
        return run_horizon_batch
    if name == "build_dem_streamed":
        from .dem import build_dem_streamed
        return build_dem_streamed
    raise AttributeError(f"module 'gisvis.scale' has no attribute {name!r}")
