"""File input and output (layer 2): the only modules that open or write rasters, vectors and tables.

* :mod:`gisvis.io.raster` -- GeoTIFF / COG reading and writing (tiled, compressed, CRS,
  nodata, provenance tags), windowed writers, and :func:`read_dsm`, the one DSM loader.
* :mod:`gisvis.io.vector` -- GeoPackage and GeoJSON writing (atomic, ``overwrite=``,
  provenance in ``gpkg_metadata``, QGIS styles in ``layer_styles``, RFC 7946 GeoJSON).
* :mod:`gisvis.io.styles` -- the QGIS styles (QML) of every known gisvis layer.
* :mod:`gisvis.io.table` -- text, CSV, Parquet and GeoParquet writing (atomic, ``overwrite=``,
  ``"\\n"`` line endings, key-value metadata, the provenance record in GeoParquet).
"""

from gisvis._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "NODATA": "raster", "write_raster": "raster", "read_raster": "raster", "read_dsm": "raster",
    "open_raster_grid": "raster", "raster_window_writer": "raster",
    "write_gpkg": "vector", "gpkg_writer": "vector", "add_gpkg_metadata": "vector",
    "read_gpkg_provenance": "vector", "write_geojson": "vector", "geojson_text": "vector",
    "style_gpkg": "styles", "layer_qml": "styles", "raster_qml": "styles",
    "write_raster_qml": "styles", "write_vector_qml": "styles", "known_layer": "styles",
    "write_text": "table", "write_csv": "table", "write_parquet": "table", "write_geoparquet": "table",
    "GeoParquetStream": "table",
}, submodules=("raster", "vector", "styles", "table"))
