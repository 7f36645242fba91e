"""File input and output (layer 2): the only modules that open or write rasters, vectors and tables.

* :mod:`gisvis.io.raster` -- GeoTIFF / COG reading and writing (tiled, compressed, CRS,
  nodata, provenance tags), windowed writers.
"""

from gisvis._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "NODATA": "raster", "write_raster": "raster", "read_raster": "raster",
    "open_raster_grid": "raster", "raster_window_writer": "raster",
}, submodules=("raster",))
