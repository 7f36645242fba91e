"""Point clouds: one :class:`PointCloud` model, its readers and writers, and filters.

A data model (layer 3): the DEM engine (:mod:`gisvis.dem`) and the streamed batch build
read clouds through it; it imports only the core.

* :mod:`gisvis.pointcloud.readers` -- LAS/LAZ (1.0-1.4, point formats 0-10), COPC, PLY
  and XYZ/CSV/TXT into a :class:`PointCloud`; the LAS/LAZ layout is checked against the
  file's real size and a memory budget before anything is decompressed
  (:mod:`gisvis.pointcloud._laz`), so a corrupt file is an error, never an abort.
* :mod:`gisvis.pointcloud.filters` -- what a surveyor removes before a DSM: ASPRS noise
  classes, statistical outliers (as PDAL ``filters.outlier``), a height window.
* :mod:`gisvis.pointcloud._copc` -- COPC window reads: only the octree nodes a window meets.
"""

from gisvis.pointcloud.filters import (
    NOISE_CLASSES,
    FilterReport,
    PointFilters,
    filter_points,
    outlier_mask,
)
from gisvis.pointcloud.readers import (
    SUPPORTED_EXTENSIONS,
    PointCloud,
    iter_point_chunks,
    read_header_bounds,
    read_points,
    write_las,
    write_ply,
)

__all__ = [
    "PointCloud",
    "read_points",
    "iter_point_chunks",
    "read_header_bounds",
    "write_las",
    "write_ply",
    "SUPPORTED_EXTENSIONS",
    "PointFilters",
    "FilterReport",
    "filter_points",
    "outlier_mask",
    "NOISE_CLASSES",
]
