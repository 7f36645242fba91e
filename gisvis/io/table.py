"""CSV, Parquet and GeoParquet writing (layer 2, io): the one table writer of gisvis.

Visibility predictions (:mod:`gisvis.method.predict`), observables
(:mod:`gisvis.gnss.observables`), sky masks (:mod:`gisvis.skymask`), the batch summaries
(:mod:`gisvis.batch`) and simulated sessions (:mod:`gisvis.simulate`) write their tables
here, so every file gets the same treatment:

* **Atomic, no clobber.**  A file is written under a temporary name beside the target
  and renamed into place only when complete (:func:`gisvis.provenance.atomic_output`);
  an existing file is replaced only with ``overwrite=True``
  (:class:`gisvis.errors.OutputExistsError` otherwise).
* **CSV** (:func:`write_csv`): UTF-8, ``"\\n"`` line endings on every platform, no index;
  a ``.gz`` name is gzip-compressed deterministically (no time stamp, no file name in
  the header), so equal tables give equal bytes.
* **Text** (:func:`write_text`): any other text file (a RINEX file, a log, a JSON
  sidecar), with the same ``.gz`` rule; :func:`write_csv` compresses through it.
* **Parquet** (:func:`write_parquet`): a pandas DataFrame or a pyarrow Table, with extra
  key-value metadata (e.g. a provenance record) beside the schema's own.
* **GeoParquet** (:func:`write_geoparquet` for one GeoDataFrame, :class:`GeoParquetStream`
  for one file written row group by row group): the GeoParquet ``geo`` metadata (CRS as
  PROJJSON), zstd-compressed, and the gisvis provenance record under
  :data:`PROVENANCE_KEY`.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np

from gisvis.errors import EmptyInputError
from gisvis.provenance import atomic_output

__all__ = ["write_text", "write_csv", "write_parquet", "write_geoparquet", "GeoParquetStream",
           "PROVENANCE_KEY"]

#: Parquet key-value metadata key of the gisvis provenance record (GeoParquet files).
PROVENANCE_KEY = "gisvis_provenance"


def _metadata_bytes(value) -> bytes:
    """A key-value metadata value: bytes as they are, str as UTF-8, anything else as JSON."""
    if isinstance(value, bytes):
        return value
    if isinstance(value, str):
        return value.encode()
    return json.dumps(value, sort_keys=True, default=str).encode()


# --------------------------------------------------------------------------- text and CSV

def write_text(path, text: str, *, overwrite: bool = False, encoding: str = "utf-8") -> Path:
    """Write a text file atomically; a ``.gz`` name is gzip-compressed deterministically.

    Parameters
    ----------
    path : path-like
        Output file; a name ending in ``.gz`` is gzip-compressed (level 9, no time stamp
        and no file name in the header: equal texts give equal bytes).
    text : str
        Written as it is (no line-ending translation).
    overwrite : bool, default False
        Replace an existing file.
    encoding : str, default "utf-8"

    Returns
    -------
    pathlib.Path

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``overwrite`` is False.
    OutputWriteError
        The folder is missing or not writable.
    """
    path = Path(path)
    data = text.encode(encoding)
    if path.suffix.lower() == ".gz":
        data = gzip.compress(data, compresslevel=9, mtime=0)
    with atomic_output(path, overwrite) as tmp:
        tmp.write_bytes(data)
    return path


def write_csv(df, path, *, overwrite: bool = False, float_format=None, index: bool = False,
              lineterminator: str = "\n", **to_csv) -> Path:
    """Write a DataFrame as CSV, atomically.

    Parameters
    ----------
    df : pandas.DataFrame
    path : path-like
        Output file; a name ending in ``.gz`` is gzip-compressed (level 9, no time stamp
        and no file name in the header: equal tables give equal bytes).
    overwrite : bool, default False
        Replace an existing file.
    float_format : str or callable, optional
        As in :meth:`pandas.DataFrame.to_csv`; None writes floats in round-trip precision.
    index : bool, default False
        Write the index as the first column.
    lineterminator : str, default ``"\\n"``
        Line ending, the same on every platform.
    **to_csv
        Further keyword arguments of :meth:`pandas.DataFrame.to_csv` (``columns``,
        ``na_rep``, ...); not ``compression`` (the file name decides).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``overwrite`` is False.
    OutputWriteError
        The folder is missing or not writable.
    """
    path = Path(path)
    kw = dict(index=index, float_format=float_format, lineterminator=lineterminator, **to_csv)
    if path.suffix.lower() == ".gz":
        return write_text(path, df.to_csv(None, **kw), overwrite=overwrite)
    with atomic_output(path, overwrite) as tmp:
        df.to_csv(tmp, compression=None, encoding="utf-8", **kw)
    return path


# --------------------------------------------------------------------------- Parquet

def write_parquet(table_or_df, path, *, overwrite: bool = False, metadata: dict | None = None,
                  compression: str | None = "snappy") -> Path:
    """Write a table as Parquet with pyarrow, atomically, with extra key-value metadata.

    Parameters
    ----------
    table_or_df : pyarrow.Table or pandas.DataFrame
        A DataFrame is converted without its index (``pa.Table.from_pandas(df,
        preserve_index=False)``), keeping pandas' own ``pandas`` metadata.
    path : path-like
        ``.parquet`` output.
    overwrite : bool, default False
        Replace an existing file.
    metadata : dict, optional
        Key -> value added to the schema's key-value metadata (after the table's own
        keys, replacing one of the same name): bytes are stored as they are, str as
        UTF-8, anything else as JSON (sorted keys; non-JSON values ``str``-ed).
    compression : str or None, default "snappy"
        Parquet codec (pyarrow's default); None for none.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``overwrite`` is False.
    OutputWriteError
        The folder is missing or not writable.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    table = table_or_df
    if not isinstance(table, pa.Table):
        table = pa.Table.from_pandas(table, preserve_index=False)
    if metadata:
        md = dict(table.schema.metadata or {})
        for k, v in metadata.items():
            md[k.encode() if isinstance(k, str) else k] = _metadata_bytes(v)
        table = table.replace_schema_metadata(md)
    with atomic_output(path, overwrite) as tmp:
        pq.write_table(table, tmp, compression=compression)
    return path


# --------------------------------------------------------------------------- GeoParquet

def write_geoparquet(gdf, path, *, overwrite: bool = False,
                     provenance_record: dict | None = None) -> Path:
    """``gdf.to_parquet`` into ``path`` atomically, with the provenance as metadata.

    Parameters
    ----------
    gdf : geopandas.GeoDataFrame
        Written without its index, zstd-compressed; the CRS is kept (GeoParquet ``geo``
        metadata, PROJJSON).
    path : path-like
        ``.parquet`` output.
    overwrite : bool, default False
        Replace an existing file.
    provenance_record : dict, optional
        Stored as JSON under the :data:`PROVENANCE_KEY` metadata key.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``overwrite`` is False.
    OutputWriteError
        The folder is missing or not writable.
    """
    import pyarrow.parquet as pq

    path = Path(path)
    with atomic_output(path, overwrite) as tmp:
        gdf.to_parquet(tmp, index=False, compression="zstd")
        if provenance_record is not None:  # add our key to the file's metadata
            tbl = pq.read_table(tmp)
            md = dict(tbl.schema.metadata or {})
            md[PROVENANCE_KEY.encode()] = _metadata_bytes(provenance_record)
            pq.write_table(tbl.replace_schema_metadata(md), tmp, compression="zstd")
    return path


class GeoParquetStream:
    """Write GeoDataFrames sharing one schema into one GeoParquet file, group by group.

    Each :meth:`write` is one row group (zstd-compressed); :meth:`close` writes the
    ``geo`` metadata of the whole file (geometry types and bbox over all groups) and the
    extra key-value metadata.  The caller owns atomicity: write to the temporary path of
    :func:`gisvis.provenance.atomic_output`.

    Parameters
    ----------
    path : path-like
        The file to write.

    Attributes
    ----------
    path : pathlib.Path
    n_rows : int
        Rows written so far.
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

    def write_arrow(self, table, *, crs, geometry_types: dict, bbox: dict | None = None) -> None:
        """Append a pyarrow Table whose geometry columns already hold WKB, as a row group.

        The fast path of streamed writers (no GeoDataFrame, no shapely round trip):
        the caller gives what :meth:`write` would find in the geometries.

        Parameters
        ----------
        table : pyarrow.Table or pyarrow.RecordBatch
            Same schema for every call; geometry columns are binary WKB (null allowed).
        crs : pyproj.CRS or str
            CRS of every geometry column (stored as PROJJSON).
        geometry_types : dict of str -> list of str
            Geometry column -> its GeoParquet geometry types (e.g. ``["Polygon"]``);
            the first column is the primary one.
        bbox : dict of str -> [xmin, ymin, xmax, ymax] or None, optional
            Bounding box of each geometry column's values in this group.
        """
        import pyarrow as pa
        import pyarrow.parquet as pq

        from gisvis.grid import to_crs

        tbl = pa.Table.from_batches([table]) if isinstance(table, pa.RecordBatch) else table
        if self._geo is None:
            projjson = to_crs(crs).to_json_dict()
            self._geo = {"version": "1.1.0", "primary_column": next(iter(geometry_types)),
                         "columns": {name: {"encoding": "WKB", "crs": projjson,
                                            "geometry_types": []}
                                     for name in geometry_types}}
        for name, types in geometry_types.items():
            self._types.setdefault(name, set()).update(types)
            b = (bbox or {}).get(name)
            if b and all(np.isfinite(b)):
                old = self._bbox.get(name)
                self._bbox[name] = list(b) if old is None else [
                    min(old[0], b[0]), min(old[1], b[1]), max(old[2], b[2]), max(old[3], b[3])]
        if self._writer is None:
            self._schema = tbl.schema.remove_metadata()
            self._writer = pq.ParquetWriter(self.path, self._schema, compression="zstd",
                                            store_schema=False)
        tbl = tbl.replace_schema_metadata(None).cast(self._schema)
        self._writer.write_table(tbl)
        self.n_rows += tbl.num_rows

    def close(self, metadata: dict | None = None) -> None:
        """Finish the file; ``metadata`` (str -> JSON-able) is stored as key-value metadata.

        Raises
        ------
        EmptyInputError
            Nothing was written.
        """
        if self._writer is None:
            raise EmptyInputError("nothing to write")
        geo = self._geo
        for name, col in geo["columns"].items():
            col["geometry_types"] = sorted(self._types.get(name, ()))
            if name in self._bbox:
                col["bbox"] = self._bbox[name]
            else:
                col.pop("bbox", None)
        kv = {"geo": json.dumps(geo).encode()}
        for k, v in (metadata or {}).items():
            kv[k] = _metadata_bytes(v)
        self._writer.add_key_value_metadata(kv)
        self._writer.close()
        self._writer = None
