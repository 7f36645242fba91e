"""GeoPackage and GeoJSON writing (layer 2, io): the one vector writer of gisvis.

Sky masks (:mod:`gisvis.skymask`), the position layers
(:mod:`gisvis.pipelines.position_layers`), the batch summaries (:mod:`gisvis.batch`) and
the demo write their vector files here, so every file gets the same treatment:

* **Atomic, no clobber.**  A file is written under a temporary name beside the target
  and renamed into place only when complete (:func:`gisvis.provenance.atomic_output`);
  an existing file is replaced only with ``overwrite=True``.
* **GeoPackage** (:func:`write_gpkg`, or :func:`gpkg_writer` for layers that arrive in
  pieces): layers through pyogrio's Arrow path; a provenance record (software,
  parameters, input hashes) in ``gpkg_metadata`` / ``gpkg_metadata_reference``
  referencing every layer written (:func:`read_gpkg_provenance` reads it back); a
  default QGIS style for every known layer in ``layer_styles``
  (:func:`gisvis.io.styles.style_gpkg`).  SQLite syncs once, when the file is
  complete, not once per layer: the file is a temporary one until then.
* **GeoJSON** (:func:`write_geojson`): one RFC 7946 FeatureCollection in WGS 84
  lon/lat, polygon exteriors counter-clockwise; every feature has a ``layer`` property
  naming its layer and the layer's attributes (null ones left out); the collection
  carries ``name`` (the file's stem, the layer name GDAL and QGIS show) and, given a
  provenance record, a foreign member ``gisvis`` holding it.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import sqlite3
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from gisvis.provenance import atomic_output

__all__ = ["write_gpkg", "gpkg_writer", "GpkgWriter", "add_gpkg_metadata", "read_gpkg_provenance",
           "write_geojson", "geojson_text"]

#: ``md_standard_uri`` of the provenance records gisvis stores.
PROVENANCE_URI = "https://github.com/gisvis/gisvis#provenance"


# --------------------------------------------------------------------------- GeoPackage

@contextlib.contextmanager
def _fast_sqlite(page_size: int | None = None):
    """GDAL's SQLite writes without a sync per transaction, restored afterwards.

    Safe here: every GeoPackage is written as a temporary file, synced once and renamed
    into place only when complete (one sync instead of one per layer: ~8x faster on a
    many-layer file); for the same reason the rollback journal is kept in memory.
    ``page_size`` sets SQLite's page size of a file being created.
    """
    import pyogrio

    options = {"OGR_SQLITE_SYNCHRONOUS": "OFF", "OGR_SQLITE_JOURNAL": "MEMORY"}
    if page_size is not None:
        options["OGR_SQLITE_PRAGMA"] = f"page_size={int(page_size)}"
    old = {k: pyogrio.get_gdal_config_option(k) for k in options}
    pyogrio.set_gdal_config_options(options)
    try:
        yield
    finally:
        pyogrio.set_gdal_config_options(old)


class GpkgWriter:
    """Handle of :func:`gpkg_writer`: adds layers to the temporary GeoPackage.

    Attributes
    ----------
    path : pathlib.Path
        The temporary file (renamed to the target when the block exits cleanly).
    layers : list of str
        The layers written so far, in order.
    """

    def __init__(self, tmp: Path, page_size: int | None = None):
        self.path = tmp
        self.layers = []
        self.page_size = page_size

    def _page_size(self):
        # only a file being created takes a page size
        return None if self.path.exists() else self.page_size

    def _written(self, name):
        if name not in self.layers:
            self.layers.append(name)

    def write(self, name: str, frame) -> None:
        """Write ``frame`` as layer ``name``, or append its rows if the layer exists.

        Parameters
        ----------
        name : str
        frame : geopandas.GeoDataFrame or pandas.DataFrame
            A DataFrame without geometry becomes an attribute table.
        """
        import pyogrio

        with _fast_sqlite(self._page_size()):
            pyogrio.write_dataframe(frame, self.path, layer=name, driver="GPKG",
                                    append=self.path.exists(), use_arrow=True)
        self._written(name)

    def write_arrow(self, name: str, reader, *, geometry_type: str, crs,
                    geometry_name: str = "geom") -> None:
        """Stream Arrow record batches into one new layer, in one GDAL session.

        Memory stays at one batch while GDAL builds the spatial index once at the end
        (appending to a layer that has one fires its R-tree triggers row by row, 2-3x
        slower).

        Parameters
        ----------
        name : str
        reader : pyarrow.RecordBatchReader
            Batches whose ``geometry_name`` column holds WKB (null allowed).
        geometry_type : str
            OGR geometry type name, e.g. ``"Point Z"``.
        crs : pyproj.CRS or str
            The layer's CRS.
        geometry_name : str
        """
        from pyogrio.raw import write_arrow

        from gisvis.grid import to_crs

        with _fast_sqlite(self._page_size()):
            write_arrow(reader, self.path, layer=name, driver="GPKG",
                        geometry_name=geometry_name, geometry_type=geometry_type,
                        crs=to_crs(crs).to_wkt(), append=self.path.exists())
        self._written(name)


@contextlib.contextmanager
def gpkg_writer(path, *, overwrite: bool = False, append: bool = False,
                provenance_record: dict | None = None, styles: bool = True,
                page_size: int | None = None):
    """Context manager writing a GeoPackage layer by layer, atomically.

    Yields a :class:`GpkgWriter`; on a clean exit the provenance record is stored for
    every layer written, the QGIS styles of the known layers are added, the file is
    synced and renamed to ``path``.  On an exception nothing is left behind.

    Parameters
    ----------
    path : path-like
        ``.gpkg`` output.
    overwrite : bool
        Replace an existing file.
    append : bool
        Start from a copy of the existing file (its layers gain rows or new layers join
        them); the target is replaced only when complete.
    provenance_record : dict, optional
        Stored in ``gpkg_metadata`` (see :func:`add_gpkg_metadata`).
    styles : bool, default True
        Store QGIS default styles (:func:`gisvis.io.styles.style_gpkg`).
    page_size : int, optional
        SQLite page size of a new file (a power of two, 512 to 65536); large rows
        (a few KB) pack without waste in large pages.  Default SQLite's (4096).

    Raises
    ------
    OutputExistsError
        ``path`` exists and neither ``overwrite`` nor ``append`` is set.
    OutputWriteError
        Nothing was written, or the folder is not writable.
    """
    from gisvis.io.styles import style_gpkg

    path = Path(path)
    with atomic_output(path, overwrite or append) as tmp:
        if append and path.exists():
            shutil.copy2(path, tmp)
        w = GpkgWriter(tmp, page_size=page_size)
        yield w
        if tmp.exists():
            if provenance_record is not None:
                add_gpkg_metadata(tmp, provenance_record, w.layers)
            if styles:
                style_gpkg(tmp)
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())


def write_gpkg(path, layers: dict, *, overwrite: bool = False, append: bool = False,
               provenance_record: dict | None = None, styles: bool = True) -> Path:
    """Write layers into one GeoPackage, atomically, with provenance and QGIS styles.

    Parameters
    ----------
    path : path-like
        ``.gpkg`` output.
    layers : dict of str -> GeoDataFrame or DataFrame
        Layer name -> its features (a DataFrame without geometry becomes an attribute
        table), written in this order.
    overwrite, append, provenance_record, styles
        As in :func:`gpkg_writer`.

    Returns
    -------
    pathlib.Path
    """
    with gpkg_writer(path, overwrite=overwrite, append=append,
                     provenance_record=provenance_record, styles=styles) as w:
        for name, frame in layers.items():
            w.write(name, frame)
    return Path(path)


def add_gpkg_metadata(path, record: dict, tables) -> None:
    """Store a JSON provenance record in ``gpkg_metadata``, referenced by each table.

    The GeoPackage metadata extension (``gpkg_metadata``, ``gpkg_metadata_reference``,
    registered in ``gpkg_extensions``); the record is stored as ``application/json``
    with ``md_standard_uri`` :data:`PROVENANCE_URI`.

    Parameters
    ----------
    path : path-like
        An existing GeoPackage (normally the temporary file of :func:`gpkg_writer`).
    record : dict
        JSON-serialisable (e.g. :func:`gisvis.provenance.provenance`).
    tables : iterable of str
        The tables the record describes.
    """
    now = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")[:-4] + "Z"
    con = sqlite3.connect(path)
    try:
        with con:
            con.execute(
                "CREATE TABLE IF NOT EXISTS gpkg_metadata (id INTEGER CONSTRAINT m_pk PRIMARY KEY "
                "ASC NOT NULL, md_scope TEXT NOT NULL DEFAULT 'dataset', md_standard_uri TEXT NOT "
                "NULL, mime_type TEXT NOT NULL DEFAULT 'text/xml', "
                "metadata TEXT NOT NULL DEFAULT '')")
            con.execute(
                "CREATE TABLE IF NOT EXISTS gpkg_metadata_reference ("
                "reference_scope TEXT NOT NULL, "
                "table_name TEXT, column_name TEXT, row_id_value INTEGER, timestamp DATETIME NOT "
                "NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ','now')), md_file_id INTEGER NOT NULL, "
                "md_parent_id INTEGER, CONSTRAINT crmr_mfi_fk FOREIGN KEY (md_file_id) REFERENCES "
                "gpkg_metadata(id), CONSTRAINT crmr_mpi_fk FOREIGN KEY (md_parent_id) REFERENCES "
                "gpkg_metadata(id))")
            con.execute("CREATE TABLE IF NOT EXISTS gpkg_extensions (table_name TEXT, column_name "
                        "TEXT, extension_name TEXT NOT NULL, definition TEXT NOT NULL, scope TEXT "
                        "NOT NULL, CONSTRAINT ge_tce UNIQUE (table_name, column_name, "
                        "extension_name))")
            for t in ("gpkg_metadata", "gpkg_metadata_reference"):
                con.execute("INSERT OR IGNORE INTO gpkg_extensions VALUES (?, NULL, "
                            "'gpkg_metadata', 'http://www.geopackage.org/spec120/#extension_"
                            "metadata', 'read-write')", (t,))
            cur = con.execute(
                "INSERT INTO gpkg_metadata (md_scope, md_standard_uri, mime_type, metadata) "
                "VALUES ('dataset', ?, 'application/json', ?)",
                (PROVENANCE_URI, json.dumps(record, sort_keys=True)))
            md_id = cur.lastrowid
            for t in tables:
                con.execute("INSERT INTO gpkg_metadata_reference (reference_scope, table_name, "
                            "timestamp, md_file_id) VALUES ('table', ?, ?, ?)", (t, now, md_id))
    finally:
        con.close()


def read_gpkg_provenance(path, table: str | None = None) -> list:
    """The gisvis provenance records stored in a GeoPackage (optionally for one table).

    Parameters
    ----------
    path : path-like
    table : str, optional
        Only the records that reference this table.

    Returns
    -------
    list of dict
        Oldest first; empty for a file without records (or not a GeoPackage).

    Raises
    ------
    InputNotFoundError
        ``path`` is not a file.
    """
    from gisvis._validate import existing_file

    con = sqlite3.connect(f"file:{existing_file(path)}?mode=ro", uri=True)
    try:
        q = ("SELECT DISTINCT m.id, m.metadata FROM gpkg_metadata m JOIN gpkg_metadata_reference r "
             "ON r.md_file_id = m.id WHERE m.mime_type = 'application/json'")
        args = ()
        if table is not None:
            q += " AND r.table_name = ?"
            args = (table,)
        rows = con.execute(q + " ORDER BY m.id", args).fetchall()
    except sqlite3.DatabaseError:
        return []
    finally:
        con.close()
    return [json.loads(r[1]) for r in rows]


# --------------------------------------------------------------------------- GeoJSON

def _json_value(v):
    """A scalar as a JSON-ready Python value (None for NaN/inf and missing)."""
    if v is None:
        return None
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


def _column_values(s):
    """A column as a list of JSON-ready Python values, None for missing."""
    import pandas as pd

    a = s.to_numpy()
    if a.dtype.kind == "f":
        if np.isfinite(a).all():
            return a.tolist()
        vals = a.tolist()
        return [None if v != v or v in (math.inf, -math.inf) else v for v in vals]
    if a.dtype.kind in "iub":
        return a.tolist()
    a = s.to_numpy(dtype=object)
    miss = pd.isna(a)
    vals = a.tolist()
    if isinstance(s.dtype, pd.StringDtype):  # Python str already: nothing to convert
        return [None if m else v for v, m in zip(vals, miss)] if miss.any() else vals
    return [None if m else _json_value(v) for v, m in zip(vals, miss)]


def _wgs84_geojson(gdf):
    """GeoJSON geometry texts of a layer in WGS 84, polygon exteriors counter-clockwise."""
    import shapely

    g = gdf.to_crs("EPSG:4326") if gdf.crs is not None else gdf
    geoms = np.asarray(g.geometry.values, dtype=object)
    kinds = shapely.get_type_id(geoms)
    poly = (kinds == 3) | (kinds == 6)  # Polygon, MultiPolygon
    if poly.any():
        geoms = geoms.copy()
        geoms[poly] = shapely.orient_polygons(geoms[poly], exterior_cw=False)
    return g, shapely.to_geojson(geoms).tolist()


def geojson_text(layers: dict, *, name: str | None = None, provenance_record: dict | None = None,
                 drop_columns=()) -> str:
    """One RFC 7946 FeatureCollection of several layers, as text (module docstring).

    The features are encoded in one ``json`` call with a unique placeholder per
    geometry, then the placeholders are replaced by shapely's GeoJSON text: the same
    text as encoding feature by feature, without the per-call overhead.

    Parameters
    ----------
    layers : dict of str -> GeoDataFrame
        Layer name -> features, in any CRS (reprojected to WGS 84); in this order.
    name : str, optional
        The collection's ``name`` member.
    provenance_record : dict, optional
        Stored as the collection's foreign member ``gisvis``.
    drop_columns : iterable of str
        Attribute columns left out of every feature (binary columns always are:
        GeoJSON has no binary type).

    Returns
    -------
    str
    """
    import re
    import uuid

    import pandas as pd

    feats, geoms = [], []
    for lname, gdf in layers.items():
        g, gj = _wgs84_geojson(gdf)
        props = pd.DataFrame(g.drop(columns=[g.geometry.name, *drop_columns], errors="ignore"))
        # GeoJSON has no binary type: BLOB columns (e.g. a compact sky mask's profile) stay out
        binary = [c for c in props.columns if props[c].dtype == object and any(
            isinstance(v, (bytes, bytearray, memoryview)) for v in props[c].head(16))]
        props = props.drop(columns=binary)
        cols = list(props.columns)
        data = [_column_values(props[c]) for c in cols]
        for i, geom in enumerate(gj):
            rec = {"layer": lname}
            for c, col in zip(cols, data):
                if col[i] is not None:
                    rec[c] = col[i]
            feats.append({"type": "Feature", "properties": rec, "geometry": geom})
            geoms.append(geom)
    token = "gisvis-geometry-" + uuid.uuid4().hex + "-"
    for k, f in enumerate(feats):
        if f["geometry"] is not None:
            f["geometry"] = f"{token}{k}"
    text = json.JSONEncoder(allow_nan=False, separators=(",", ":")).encode(feats)
    pattern = re.compile('"' + re.escape(token) + r'(\d+)"')
    n_geom = sum(gm is not None for gm in geoms)
    text, n_sub = pattern.subn(lambda m: geoms[int(m.group(1))], text)
    if n_sub != n_geom:  # pragma: no cover - a 128-bit random token in the data
        raise RuntimeError("GeoJSON geometry placeholder collision")
    head = '{"type":"FeatureCollection"'
    if name is not None:
        head += ',"name":' + json.dumps(str(name))
    if provenance_record is not None:
        head += ',"gisvis":' + json.dumps(provenance_record, allow_nan=False, default=_json_value)
    return head + ',"features":' + text + "}"


def write_geojson(path, layers: dict, *, overwrite: bool = False,
                  provenance_record: dict | None = None, drop_columns=()) -> Path:
    """Write layers as one RFC 7946 FeatureCollection in WGS 84, atomically.

    Parameters
    ----------
    path : path-like
        ``.geojson`` output; its stem is the collection's ``name``.
    layers : dict of str -> GeoDataFrame
        See :func:`geojson_text`.
    overwrite : bool
        Replace an existing file.
    provenance_record : dict, optional
        The collection's ``gisvis`` member.
    drop_columns : iterable of str
        Attribute columns left out.

    Returns
    -------
    pathlib.Path
    """
    path = Path(path)
    text = geojson_text(layers, name=path.stem, provenance_record=provenance_record,
                        drop_columns=drop_columns)
    with atomic_output(path, overwrite) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path
