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

Small single-table outputs (the position / shadow-match summaries) go
through :func:`write_geoparquet`, a thin atomic wrapper of
:meth:`geopandas.GeoDataFrame.to_parquet`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gisvis._validate import existing_file
from gisvis.errors import EmptyInputError, InputFormatError
from gisvis.provenance import atomic_output

__all__ = ["PARQUET_SUFFIXES", "is_parquet", "skymasks_to_table", "read_skymasks_parquet",
           "write_skymasks_parquet", "write_geoparquet", "read_parquet_provenance",
           "GeoParquetStream"]

PARQUET_SUFFIXES = (".parquet",)
GEOMETRY_COLUMNS = ("geometry", "footprint", "glyph", "skyline")
ARRAY_COLUMNS = ("az_deg", "el_deg", "dist_m", "x_m", "y_m", "z_m", "edge")
_PROV_KEY = b"gisvis_provenance"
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


class GeoParquetStream:
    """Write GeoDataFrames sharing one schema into one GeoParquet file, group by group.

    Each :meth:`write` is one row group; :meth:`close` writes the ``geo``
    metadata of the whole file (geometry types and bbox over all groups) and
    the extra key-value metadata.  The caller owns atomicity (write to a
    temporary path).
    """

    def __init__(self, path):
        self.path = Path(path)
        self._writer = None
        self._schema = None
        self._geo = None
        self._types = {}
        self._bbox = {}
        self.n_rows = 0

    def write(self, gdf) -> None:
        """Append ``gdf`` (same columns and CRS as the first) as a row group."""
        import pyarrow as pa
        import pyarrow.parquet as pq
        from geopandas.io.arrow import _geopandas_to_arrow

        try:
            tbl = _geopandas_to_arrow(gdf, index=False, geometry_encoding="WKB")
        except TypeError:  # geopandas < 1.0: WKB is the only encoding
            tbl = _geopandas_to_arrow(gdf, index=False)
        geo = json.loads(tbl.schema.metadata[b"geo"])
        for name, col in geo["columns"].items():
            self._types.setdefault(name, set()).update(col.get("geometry_types", []))
            b = col.get("bbox")
            if b and all(np.isfinite(b)):
                old = self._bbox.get(name)
                self._bbox[name] = b if old is None else [
                    min(old[0], b[0]), min(old[1], b[1]), max(old[2], b[2]), max(old[3], b[3])]
        if self._writer is None:
            # an all-null column has no type yet: store it as string
            fields = [pa.field(f.name, pa.string()) if pa.types.is_null(f.type) else f
                      for f in tbl.schema]
            # no metadata now: readers take "geo" from the footer, written at close with
            # the types and bbox of all groups (an embedded Arrow schema would shadow it)
            self._schema = pa.schema(fields)
            self._geo = geo
            self._writer = pq.ParquetWriter(self.path, self._schema, compression="zstd",
                                            store_schema=False)
        tbl = tbl.replace_schema_metadata(None).cast(self._schema)
        self._writer.write_table(tbl)
        self.n_rows += tbl.num_rows

    def close(self, metadata: dict | None = None) -> None:
        """Finish the file; ``metadata`` (str -> JSON-able) is stored as key-value metadata."""
        if self._writer is None:
            raise EmptyInputError("nothing to write")
        geo = self._geo
        for name, col in geo["columns"].items():
            col["geometry_types"] = sorted(self._types.get(name, ()))
            if name in self._bbox:
                col["bbox"] = self._bbox[name]
            else:
                col.pop("bbox", None)
        kv = {"geo": json.dumps(geo)}
        for k, v in (metadata or {}).items():
            kv[k] = v if isinstance(v, str) else json.dumps(v, sort_keys=True)
        self._writer.add_key_value_metadata(kv)
        self._writer.close()
        self._writer = None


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
        stream.close({_PROV_KEY.decode(): provenance_record or {}})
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

    path = existing_file(path)
    try:
        gdf = gpd.read_parquet(path, columns=["station_id", "obs_x_m", "obs_y_m", "obs_z_m",
                                              "params_json", "crs_wkt", "geometry",
                                              *ARRAY_COLUMNS])
    except Exception as exc:
        raise InputFormatError(f"{path}: not a gisvis sky mask GeoParquet ({exc})") from None
    out = []
    for r in gdf.itertuples(index=False):
        out.append(SkyMask(*(np.asarray(getattr(r, k), np.float64) for k in ARRAY_COLUMNS[:-1]),
                           edge=np.asarray(r.edge, bool),
                           observer=(r.obs_x_m, r.obs_y_m, r.obs_z_m),
                           crs=r.crs_wkt or gdf.crs, params=json.loads(r.params_json),
                           station_id=r.station_id))
    return out


def read_parquet_provenance(path) -> dict:
    """The gisvis provenance record stored in a GeoParquet file ({} if none)."""
    import pyarrow.parquet as pq
    md = pq.read_schema(path).metadata or {}
    raw = md.get(_PROV_KEY)
    return json.loads(raw) if raw else {}


def write_geoparquet(gdf, path, *, overwrite: bool = False,
                     provenance_record: dict | None = None) -> Path:
    """``gdf.to_parquet`` into ``path`` atomically, with the provenance as metadata.

    The CRS is kept (GeoParquet ``geo`` metadata, PROJJSON).
    """
    import pyarrow.parquet as pq

    path = Path(path)
    with atomic_output(path, overwrite) as tmp:
        gdf.to_parquet(tmp, index=False, compression="zstd")
        if provenance_record is not None:  # add our key to the file's metadata
            tbl = pq.read_table(tmp)
            md = dict(tbl.schema.metadata or {})
            md[_PROV_KEY] = json.dumps(provenance_record, sort_keys=True).encode()
            pq.write_table(tbl.replace_schema_metadata(md), tmp, compression="zstd")
    return path
