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

from gisvis._lazy import attach

# names load on first use, as in every package: `import gisvis.pointcloud` reads no
# module of laspy, pyproj or scipy until a reader or filter is asked for
__getattr__, __dir__, __all__ = attach(__name__, {
    "PointCloud": "readers", "read_points": "readers", "iter_point_chunks": "readers",
    "read_header_bounds": "readers", "write_las": "readers", "write_ply": "readers",
    "SUPPORTED_EXTENSIONS": "readers",
    "PointFilters": "filters", "FilterReport": "filters", "filter_points": "filters",
    "outlier_mask": "filters", "NOISE_CLASSES": "filters",
}, submodules=("readers", "filters"))
