"""GeoParquet output of the scale-out merges (``-o OUT.parquet``).

A GeoPackage holds one layer per kind of geometry; a GeoParquet file holds
one table, but it may have several geometry columns.  So a batch of sky masks
becomes **one row per station**:

* ``station_id``, the station attributes of the GeoPackage's ``station``
  layer (``obs_x_m, obs_y_m, obs_z_m``, the parameter columns, ``svf``,
  ``glyph_scale_m``, ``params_json``, ``crs_wkt``);
* geometry columns ``geometry`` (the observer, Point Z; primary),
  ``footprint``, ``glyph`` (polygons) and ``skyline`` (LineString Z), equal to
  the ``skymask_footprint``, ``skymask_glyph`` and ``skyline`` layers;
* list columns ``az_deg, el_deg, dist_m, x_m, y_m, z_m`` (float64) and
  ``edge`` (bool), one entry per azimuth: the ``barrier_points`` layer.

The file is written in row groups as the parts are merged (memory: one
group), into a temporary file renamed on success
(:func:`gisvis.provenance.atomic_output`), with the GeoParquet 1.1 ``geo``
metadata (CRS as PROJJSON on every geometry column, geometry types and
bounding boxes of the whole file) and the gisvis provenance record under the
``gisvis_provenance`` key.  :func:`read_skymasks_parquet` reads it back into
:class:`~gisvis.skymask.SkyMask` objects equal to the ones written.

The row groups go through :class:`gisvis.io.table.GeoParquetStream`; small
single-table outputs (the position / shadow-match summaries) through
:func:`gisvis.io.table.write_geoparquet`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gisvis._validate import existing_file
from gisvis.errors import EmptyInputError, InputFormatError
from gisvis.io.table import PROVENANCE_KEY, GeoParquetStream
from gisvis.provenance import atomic_output

__all__ = ["PARQUET_SUFFIXES", "is_parquet", "skymasks_to_table", "read_skymasks_parquet",
           "write_skymasks_parquet", "read_parquet_provenance"]

PARQUET_SUFFIXES = (".parquet",)
GEOMETRY_COLUMNS = ("geometry", "footprint", "glyph", "skyline")
ARRAY_COLUMNS = ("az_deg", "el_deg", "dist_m", "x_m", "y_m", "z_m", "edge")
_PROV_KEY = PROVENANCE_KEY.encode()
_STATIONS_PER_GROUP = 1000  # row group size: ~1000 x 360 azimuths per group


def is_parquet(path) -> bool:
    """True when ``path`` ends in ``.parquet``."""
    return Path(path).suffix.lower() in PARQUET_SUFFIXES


def skymasks_to_table(masks, *, scale_m: float):
    """One GeoDataFrame row per sky mask (see the module docstring).

    Parameters
    ----------
    masks : sequence of SkyMask
        Masks sharing one CRS.
    scale_m : float
        Glyph scale.

    Returns
    -------
    geopandas.GeoDataFrame
    """
    import geopandas as gpd
    from shapely import Point

    from gisvis.skymask.mask import _common_crs, _crs_wkt, _mask_shapes, _station_attrs

    masks, crs = _common_crs(masks)
    footprints, glyphs, skylines = _mask_shapes(masks, scale_m)
    wkt = _crs_wkt(crs)
    rows = [dict(_station_attrs(m, scale_m), crs_wkt=wkt) for m in masks]
    gdf = gpd.GeoDataFrame(rows, geometry=[Point(*m.observer) for m in masks], crs=crs)
    gdf["footprint"] = gpd.GeoSeries(footprints, crs=crs)
    gdf["glyph"] = gpd.GeoSeries(glyphs, crs=crs)
    gdf["skyline"] = gpd.GeoSeries(skylines, crs=crs)
    for k in ARRAY_COLUMNS:
        dt = bool if k == "edge" else np.float64
        gdf[k] = [np.asarray(getattr(m, k), dt) for m in masks]
    return gdf


def write_skymasks_parquet(masks, path, *, scale_m: float | None = None,
                           overwrite: bool = False, provenance_record: dict | None = None,
                           stations_per_group: int = _STATIONS_PER_GROUP) -> Path:
    """Write sky masks (an iterable, consumed lazily) into one GeoParquet file, atomically.

    Parameters
    ----------
    masks : iterable of SkyMask
        Masks sharing one CRS.
    path : path-like
        ``.parquet`` output.
    scale_m : float, optional
        Glyph scale (default :data:`gisvis.skymask.DEFAULT_GLYPH_SCALE_M`).
    overwrite : bool
        Replace an existing file.
    provenance_record : dict, optional
        Stored under the ``gisvis_provenance`` metadata key.
    stations_per_group : int
        Stations per row group (memory holds one group).

    Returns
    -------
    pathlib.Path
    """
    from gisvis.skymask import DEFAULT_GLYPH_SCALE_M

    scale_m = DEFAULT_GLYPH_SCALE_M if scale_m is None else float(scale_m)
    path = Path(path)
    with atomic_output(path, overwrite) as tmp:
        stream = GeoParquetStream(tmp)
        buf = []
        for m in masks:
            buf.append(m)
            if len(buf) >= stations_per_group:
                stream.write(skymasks_to_table(buf, scale_m=scale_m))
                buf.clear()
        if buf:
            stream.write(skymasks_to_table(buf, scale_m=scale_m))
        if stream.n_rows == 0:
            raise EmptyInputError("no stations to write")
        stream.close({PROVENANCE_KEY: provenance_record or {}})
    return path


def read_skymasks_parquet(path) -> list:
    """Read the sky masks of a GeoParquet file written by this module.

    Returns
    -------
    list of SkyMask
        In file order; equal to the masks written.

    Raises
    ------
    InputFormatError
        Missing file, or not a gisvis sky mask GeoParquet.
    """
    import geopandas as gpd

    from gisvis.skymask import SkyMask
    from gisvis.skymask.mask import checked_read

    path = existing_file(path)
    try:
        gdf = gpd.read_parquet(path, columns=["station_id", "obs_x_m", "obs_y_m", "obs_z_m",
                                              "params_json", "crs_wkt", "geometry",
                                              *ARRAY_COLUMNS])
    except Exception as exc:
        raise InputFormatError(f"{path}: not a gisvis sky mask GeoParquet ({exc})") from None
    out = []
    for r in gdf.itertuples(index=False):
        out.append(checked_read(path, lambda r=r: SkyMask(
            *(np.asarray(getattr(r, k), np.float64) for k in ARRAY_COLUMNS[:-1]),
            edge=np.asarray(r.edge, bool), observer=(r.obs_x_m, r.obs_y_m, r.obs_z_m),
            crs=r.crs_wkt or gdf.crs, params=json.loads(r.params_json),
            station_id=r.station_id)))
    return out


def read_parquet_provenance(path) -> dict:
    """The gisvis provenance record stored in a GeoParquet file ({} if none).

    Raises
    ------
    InputNotFoundError
        ``path`` is not a file.
    InputFormatError
        Not a Parquet file.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = existing_file(path)
    try:
        md = pq.read_schema(path).metadata or {}
    except pa.ArrowException as exc:
        raise InputFormatError(f"{path}: not a Parquet file ({exc})") from None
    raw = md.get(_PROV_KEY)
    return json.loads(raw) if raw else {}
