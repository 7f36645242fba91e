"""Read sky masks back from any file gisvis writes them to: the one reader entry point.

:func:`read_skymasks` (all masks) and :func:`read_skymask` (one) take

* ``.csv`` + sidecar and full ``.gpkg`` files (:mod:`gisvis.skymask.mask`:
  the ``station`` and ``barrier_points`` layers, exact masks; also the full
  layers of a batch written with ``layers="all"``);
* compact batch outputs (:mod:`gisvis.skymask.compact`), GeoPackage or
  GeoParquet: one row per station, read in batches of rows, so
  ``lazy=True`` gives a :class:`SkyMaskTable` that holds one batch at a time;
* full GeoParquet tables (:mod:`gisvis.skymask.parquet`).

:func:`read_failures` gives a batch output's ``failures`` table.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

from gisvis._validate import existing_file
from gisvis.errors import InputFormatError, ParameterError

__all__ = ["read_skymasks", "read_skymask", "SkyMaskTable", "read_failures", "open_skymasks"]

_BATCH_ROWS = 1000
_GPKG_COLUMNS = ("station_id", "obs_x_m", "obs_y_m", "obs_z_m", "obs_h_m", "z_given",
                 "conv_deg", "profile")
_PARQUET_COLUMNS = ("station_id", "obs_x_m", "obs_y_m", "obs_z_m", "obs_h_m", "z_given",
                    "conv_deg", "el_deg", "dist_code", "dist_scale_m", "edge")


def _gpkg_tables(path: Path) -> dict:
    """Table name -> column names of a SQLite file ({} if it is not one)."""
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    except sqlite3.Error:
        return {}
    try:
        names = [r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")]
        return {n: [r[1] for r in con.execute(f'PRAGMA table_info("{n}")')] for n in names}
    except sqlite3.DatabaseError:
        return {}
    except UnicodeDecodeError:  # a corrupt schema: its names are not text
        raise InputFormatError(f"{path}: corrupt GeoPackage (table names are not UTF-8)") from None
    finally:
        con.close()


class SkyMaskTable:
    """The compact masks of one batch output, read lazily (``read_skymasks(..., lazy=True)``).

    Iterating reads the rows in batches of 1,000 (memory: one batch);
    ``len()`` counts rows; :meth:`get` reads one station; :meth:`ids` the ids.

    Attributes
    ----------
    path : pathlib.Path
    record : dict
        The file's format record (:func:`gisvis.skymask.compact.format_record`):
        run parameters, azimuths, CRS.
    """

    def __init__(self, path: Path, kind: str, record: dict):
        from gisvis.grid import to_crs

        self.path = path
        self.kind = kind
        self.record = record
        self.crs = to_crs(record["crs_wkt"])

    def __repr__(self):
        return f"SkyMaskTable({str(self.path)!r}, {len(self)} stations)"

    def _mask(self, row):
        from gisvis.skymask.compact import mask_from_row
        from gisvis.skymask.mask import checked_read

        return checked_read(self.path, lambda: mask_from_row(row, self.record, self.crs))

    def _rows(self, where: str = "", args=()):
        if self.kind == "gpkg":
            from gisvis.skymask.compact import COMPACT_LAYER
            con = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True)
            try:
                cur = con.execute(f'SELECT {", ".join(_GPKG_COLUMNS)} FROM "{COMPACT_LAYER}"'
                                  + where, args)
                while True:
                    rows = cur.fetchmany(_BATCH_ROWS)
                    if not rows:
                        return
                    for r in rows:
                        yield dict(zip(_GPKG_COLUMNS, r))
            except sqlite3.DatabaseError as exc:
                raise InputFormatError(f"{self.path}: not a readable compact sky mask "
                                       f"GeoPackage ({exc})") from None
            finally:
                con.close()
        else:
            import pyarrow.parquet as pq
            f = pq.ParquetFile(self.path)
            for b in f.iter_batches(batch_size=_BATCH_ROWS, columns=list(_PARQUET_COLUMNS)):
                cols = {c: b.column(c) for c in _PARQUET_COLUMNS}
                el = cols["el_deg"]
                for i in range(b.num_rows):
                    row = {c: cols[c][i].as_py() for c in _PARQUET_COLUMNS
                           if c not in ("el_deg", "dist_code", "edge")}
                    if where and row["station_id"] != args[0]:
                        continue
                    row["el_deg"] = el[i].values.to_numpy(zero_copy_only=False)
                    row["dist_code"] = cols["dist_code"][i].values.to_numpy(zero_copy_only=False)
                    row["edge"] = cols["edge"][i].values.to_numpy(zero_copy_only=False)
                    yield row

    def __iter__(self):
        for row in self._rows():
            yield self._mask(row)

    def __len__(self):
        if self.kind == "gpkg":
            from gisvis.skymask.compact import COMPACT_LAYER
            con = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True)
            try:
                return int(con.execute(f'SELECT count(*) FROM "{COMPACT_LAYER}"').fetchone()[0])
            finally:
                con.close()
        import pyarrow.parquet as pq
        return int(pq.ParquetFile(self.path).metadata.num_rows)

    def ids(self) -> list:
        """Every station id, in file order."""
        if self.kind == "gpkg":
            from gisvis.skymask.compact import COMPACT_LAYER
            con = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True)
            try:
                return [r[0] for r in con.execute(f'SELECT station_id FROM "{COMPACT_LAYER}"')]
            finally:
                con.close()
        import pyarrow.parquet as pq
        return pq.read_table(self.path, columns=["station_id"])["station_id"].to_pylist()

    def get(self, station_id):
        """The mask of one station.

        Raises
        ------
        ParameterError
            No such station (the message names a few that exist).
        """
        sid = str(station_id)
        for row in self._rows(" WHERE station_id = ?", (sid,)):
            return self._mask(row)
        some = self.ids()[:5]
        raise ParameterError(f"{self.path}: no station {sid!r} (it holds {len(self)}, e.g. "
                             f"{', '.join(some)}); pass one of its station ids (--station)")


def open_skymasks(path):
    """The :class:`SkyMaskTable` of a compact batch output, or None for any other file."""
    from gisvis.skymask.compact import COMPACT_LAYER, FORMAT_KEY, read_format_record

    path = existing_file(path)
    ext = path.suffix.lower()
    if ext == ".gpkg":
        tables = _gpkg_tables(path)
        cols = tables.get(COMPACT_LAYER, [])
        if "profile" not in cols or ("station" in tables and "barrier_points" in tables):
            return None  # full layers, read exactly by gisvis.skymask.mask
        from gisvis.io.vector import read_gpkg_provenance
        recs = [r for r in read_gpkg_provenance(path, COMPACT_LAYER) if "skymask_format" in r]
        if not recs:
            raise InputFormatError(f"{path}: compact sky mask layer without its format record")
        return SkyMaskTable(path, "gpkg", read_format_record(recs[-1]["skymask_format"]))
    if ext == ".parquet":
        md = _parquet_metadata(path)
        raw = md.get(FORMAT_KEY.encode())
        if raw is None:
            return None
        return SkyMaskTable(path, "parquet", read_format_record(raw))
    return None


def _parquet_metadata(path) -> dict:
    import pyarrow as pa
    import pyarrow.parquet as pq
    try:
        return pq.read_schema(path).metadata or {}
    except (pa.ArrowException, OSError, UnicodeDecodeError) as exc:
        raise InputFormatError(f"{path}: not a Parquet file ({exc})") from None


def read_skymasks(path, *, layer_prefix: str = "", lazy: bool = False):
    """Read every sky mask of a file: CSV, GeoPackage or GeoParquet, full or compact.

    Parameters
    ----------
    path : path-like
    layer_prefix : str
        Layer name prefix of a full GeoPackage (:func:`gisvis.skymask.write_skymasks_gpkg`).
    lazy : bool
        For a compact batch output, return a :class:`SkyMaskTable` that reads
        rows in batches as it is iterated, instead of a list.

    Returns
    -------
    list of SkyMask, or SkyMaskTable
        Full files give masks equal to those written; compact ones the masks
        of :func:`gisvis.skymask.compact.mask_from_row`.

    Raises
    ------
    InputFormatError
        Missing, corrupt or foreign file (GeoJSON cannot be read back: it holds
        no per-azimuth data).
    """
    from gisvis.skymask import mask as M
    from gisvis.skymask.parquet import read_skymasks_parquet

    path = existing_file(path)
    table = open_skymasks(path)
    if table is not None:
        return table if lazy else list(table)
    if path.suffix.lower() == ".parquet":
        return read_skymasks_parquet(path)
    return M.read_full_skymasks(path, layer_prefix=layer_prefix)


def read_skymask(path, station_id=None, *, layer_prefix: str = ""):
    """Read one sky mask of any file :func:`read_skymasks` reads.

    Parameters
    ----------
    path : path-like
    station_id : str, optional
        Which station of a multi-station file; required when it holds more than one.

    Returns
    -------
    SkyMask
    """
    from gisvis.skymask import mask as M

    path = existing_file(path)
    table = open_skymasks(path)
    if table is not None:
        if station_id is None:
            if len(table) != 1:
                raise ParameterError(f"{path} holds {len(table)} stations "
                                     f"({', '.join(table.ids()[:10])}...); pass station_id")
            return next(iter(table))
        return table.get(station_id)
    if path.suffix.lower() == ".parquet":
        masks = read_skymasks(path)
        if station_id is not None:
            masks = [m for m in masks if m.station_id == str(station_id)]
        if not masks:
            raise ParameterError(f"{path}: no station {station_id!r}")
        if len(masks) > 1:
            raise ParameterError(f"{path} holds {len(masks)} stations; pass station_id")
        return masks[0]
    return M.read_full_skymask(path, station_id, layer_prefix=layer_prefix)


def read_failures(path):
    """The ``failures`` table of a batch output (``item_id, error_type, message``).

    Empty when the batch skipped nothing (or ran with ``on_error="fail"``).
    """
    import pandas as pd

    from gisvis.skymask.compact import FAILURES_KEY

    cols = ["item_id", "error_type", "message"]
    path = existing_file(path)
    if path.suffix.lower() == ".parquet":
        raw = _parquet_metadata(path).get(FAILURES_KEY.encode())
        rows = json.loads(raw) if raw else []
        return pd.DataFrame(rows, columns=cols)
    if "failures" not in _gpkg_tables(path):
        return pd.DataFrame(columns=cols)
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        rows = con.execute("SELECT item_id, error_type, message FROM failures").fetchall()
    finally:
        con.close()
    return pd.DataFrame(rows, columns=cols)

