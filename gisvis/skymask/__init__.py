"""Sky masks: the horizon of one station over 360 azimuths, and their files (layer 3).

* :mod:`gisvis.skymask.mask` -- :class:`SkyMask` (visibility tests, sky view factor,
  footprint / glyph / skyline shapes), CSV + JSON sidecar, GeoPackage and GeoJSON.
* :mod:`gisvis.skymask.parquet` -- GeoParquet files of many masks (batch outputs).
* :mod:`gisvis.skymask.compact` -- compact one-row-per-station masks (batch default).
* :mod:`gisvis.skymask.readers` -- :func:`read_skymasks` / :func:`read_skymask` of any of them.
"""

from gisvis._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "SkyMask": "mask", "DEFAULT_GLYPH_SCALE_M": "mask", "LAYERS": "mask", "PARAM_COLUMNS": "mask",
    "GEOJSON_LAYERS": "mask", "SIDECAR_SUFFIX": "mask", "sidecar_path": "mask",
    "skymasks_to_geodataframes": "mask", "read_gpkg_provenance": "mask",
    "write_skymasks_gpkg": "mask", "write_skymasks_gpkg_streamed": "mask",
    "write_skymask_layers": "mask",
    "read_skymasks": "readers", "read_skymask": "readers", "SkyMaskTable": "readers",
    "read_failures": "readers", "open_skymasks": "readers",
    "encode_profiles": "compact", "decode_profile": "compact", "COMPACT_LAYER": "compact",
    "write_skymasks_parquet": "parquet", "read_skymasks_parquet": "parquet",
    "read_parquet_provenance": "parquet", "is_parquet": "parquet",
}, submodules=("mask", "parquet", "compact", "readers"))
