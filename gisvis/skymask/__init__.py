"""Sky masks: the horizon of one station over 360 azimuths, and their files (layer 3).

* :mod:`gisvis.skymask.mask` -- :class:`SkyMask` (visibility tests, sky view factor,
  footprint / glyph / skyline shapes), CSV + JSON sidecar, GeoPackage and GeoJSON.
* :mod:`gisvis.skymask.parquet` -- GeoParquet files of many masks (batch outputs).
"""

from gisvis._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "SkyMask": "mask", "DEFAULT_GLYPH_SCALE_M": "mask", "LAYERS": "mask", "PARAM_COLUMNS": "mask",
    "GEOJSON_LAYERS": "mask", "SIDECAR_SUFFIX": "mask", "sidecar_path": "mask",
    "skymasks_to_geodataframes": "mask", "read_gpkg_provenance": "mask",
    "write_skymasks_gpkg": "mask", "write_skymasks_gpkg_streamed": "mask", "read_skymasks": "mask", "read_skymask": "mask",
    "write_skymasks_parquet": "parquet", "read_skymasks_parquet": "parquet",
    "read_parquet_provenance": "parquet", "is_parquet": "parquet",
}, submodules=("mask", "parquet"))
