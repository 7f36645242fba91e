"""Horizons of many stations into one GeoPackage or GeoParquet (layer 9): windowed, parallel,
resumable, written while computing.

:func:`horizon_batch` is the one entry point: it computes the sky mask of
every station of a table and writes them all into one file.

* **Compact by default.**  One feature per station on the ``skymask_footprint``
  layer (:mod:`gisvis.skymask.compact`): the footprint polygon, the sky view
  factor, the obstruction share and the elevation profile (GeoPackage: one
  BLOB in the documented ``GSM1`` encoding; GeoParquet: list columns), about
  4 KB a station; the run parameters once, in the file's metadata.  The full
  layers of :meth:`gisvis.skymask.SkyMask.write_gpkg` (``skymask_glyph``,
  ``skyline``, ``barrier_points`` and ``station``, as before) are written
  when ``layers=`` asks for them (``"glyph,skyline,barrier"`` or ``"all"``).
  :func:`gisvis.skymask.read_skymasks` reads either back.
* **Windowed.**  Stations are grouped into square spatial tiles
  (``block_size_m``) and partitions of at most ``chunk_size`` stations; by
  default both come from :func:`gisvis.batch.partition.auto_tiling` (tiles
  ``4 * max_distance_m`` wide within a memory budget).  Each partition reads
  only its DSM window (the stations' bounding box grown by
  ``max_distance_m`` plus two cells), so DSMs larger than memory work.  A
  window reaches every cell a ray of ``max_distance_m`` can meet, so results
  equal a computation on the whole DSM, for any tiling.
* **Parallel.**  Each chunk goes through :func:`gisvis.horizon.horizon_arrays`,
  whose numba kernel runs its stations in parallel (``prange``); the task
  also builds the chunk's compact rows (footprints, encoded profiles), so
  with worker processes that work is parallel too.
* **Written while computing.**  A writer thread (:class:`_Sink`) takes each
  chunk as soon as the checkpoint records it and streams its rows into the
  compact layer of the temporary output (one GDAL session for the whole
  layer, or one GeoParquet row group per chunk); the full layers, when asked
  for, are added from the checkpoint at the end.  In process, a tile's
  stations go in pieces of 1,024 that share the tile's window (read once), so
  the writer has a piece to write while the next is computed; worker
  processes take whole tiles.
* **Checked first.**  Before any work every station is checked: stations
  outside the DSM or on a nodata cell fail the whole batch with one
  :class:`CoverageError` / :class:`NodataError` listing all offending ids
  (with a hint when x and y look swapped, or the CRS was assumed), or, with
  ``on_error="skip"``, are left out and listed in the ``failures`` table.
  A station table without a CRS is taken to be in the DSM's CRS, with a
  warning.
* **Resumable.**  Work goes to a folder ``<output>.work/`` beside the output:
  one ``chunk_NNNNN.npz`` per finished chunk (written atomically), a
  ``manifest.json`` base state and an append-only journal (one checksummed,
  fsync'd line per finished chunk; a torn last line is ignored) that record the
  finished station ids and coordinates and a key hashing the parameters, the
  gisvis version and the DSM's SHA-256.  A rerun with the same key skips the
  finished stations (a chunk written but not yet journalled is recomputed,
  so no station is duplicated); a different key raises :class:`CheckpointError`
  unless ``overwrite=True`` or ``resume=False`` (which start afresh).  The
  output is written as a temporary file, renamed to ``output`` when complete,
  and the work folder removed: the output never exists in partial form.  A
  run that was killed leaves its temporary file behind; the next run of the
  same output deletes it.  Rows are grouped by spatial block, not in input
  order; join on ``station_id``.  Two runs must not share one output at the
  same time.  The manifest also records the SHA-256 of every chunk file
  (:class:`gisvis.batch.checkpoint.Checkpoint`): a missing, truncated or
  altered chunk is detected on resume and when written and its stations are
  computed again.
* **Scale out.**  ``executor=`` runs the partitions in process (default),
  on ``"processes:N"`` local worker processes, on a :class:`distributed.Client`
  or on a running scheduler ``"tcp://host:port"``
  (:mod:`gisvis.batch.executors`).  A task (:func:`_partition_task`) reads
  only its DSM window and writes its chunk file itself; the client records it
  in the journal.  The output is identical for all executors.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import math
import os
import queue
import threading
import time
from pathlib import Path

import numpy as np

from gisvis._validate import positive, positive_int
from gisvis.batch.checkpoint import work_dir_for
from gisvis.errors import (CheckpointError, CoverageError, CRSError, EmptyInputError,
                      InputFormatError, NodataError, ParameterError)
from gisvis.grid import Grid, to_crs
from gisvis.provenance import check_output, file_sha256, provenance

__all__ = ["read_stations", "horizon_batch", "work_dir_for", "LAYER_CHOICES", "ON_ERROR",
           "FAILURE_COLUMNS"]

logger = logging.getLogger(__name__)

_ID_ALIASES = ("station_id", "id", "station", "name", "site", "point_id", "pid", "fid")
_X_ALIASES = ("x_m", "x", "easting", "east", "e", "lon", "longitude", "long", "lng")
_Y_ALIASES = ("y_m", "y", "northing", "north", "n", "lat", "latitude")
_Z_ALIASES = ("z_m", "z", "elevation", "elev", "altitude", "alt")
_H_ALIASES = ("height_m", "height", "observer_height_m", "obs_h_m", "antenna_height",
              "ant_height", "hgt")
_MANIFEST_VERSION = 2  # 2: chunk hashes
_FLUSH_STATIONS = 2_000  # stations buffered before a GeoPackage append of their polygons
# A compact row is ~3.8 KB: with SQLite's default 4 KB pages each takes a page and an
# overflow page (4.5 KB a station); 64 KB pages hold 16 rows each.
_GPKG_PAGE_SIZE = 65536
_PIECE_STATIONS = 1024  # in process: stations per piece of a tile (see _compute_missing)


def _pick(columns, aliases):
    low = {c.strip().lower(): c for c in columns}
    for a in aliases:
        if a in low:
            return low[a]
    return None


def _list_ids(ids, limit=20) -> str:
    ids = [str(i) for i in ids]
    more = f" and {len(ids) - limit} more" if len(ids) > limit else ""
    return ", ".join(ids[:limit]) + more


def read_stations(path, *, crs=None, dsm_crs=None):
    """Read observer stations from a CSV or a point vector file.

    Parameters
    ----------
    path : path-like or pandas.DataFrame
        * CSV with columns for id, x, y and optionally z (absolute observer
          height) or height (above the DSM surface).  Accepted names (any case):
          id: ``station_id, id, station, name, site, point_id, pid, fid``;
          x: ``x_m, x, easting, east, e, lon, longitude, long, lng``;
          y: ``y_m, y, northing, north, n, lat, latitude``;
          z: ``z_m, z, elevation, elev, altitude, alt``;
          height: ``height_m, height, observer_height_m, obs_h_m, antenna_height,
          ant_height, hgt``.  Without an id column rows are numbered from 1.
          A CSV has no CRS: pass ``crs``, or give a ``crs`` column (one value),
          or a ``.prj`` file beside it.
        * Any point vector file geopandas reads (GeoPackage, GeoJSON,
          Shapefile...): its CRS is used (``crs`` only fills in a missing one);
          ids and heights come from attribute columns with the names above, z
          from a z column or else from the points' Z.
        * A (Geo)DataFrame with such columns (a GeoDataFrame's CRS is used).
    crs : optional
        CRS of the input when it has none, e.g. ``"EPSG:28992"``.
    dsm_crs : optional
        Reproject the stations (pyproj, x/y order) into this CRS.  Heights are
        not transformed.

    Returns
    -------
    geopandas.GeoDataFrame
        Columns ``station_id`` (str, unique), ``x_m``, ``y_m``, optional ``z_m``
        and ``height_m``, and Point geometry, in ``dsm_crs`` when given.

    Raises
    ------
    InputFormatError, EmptyInputError
        Unreadable file, missing x/y columns, non-point geometry, non-numeric or
        non-finite coordinates, duplicate ids.
    CRSError
        No CRS can be found, or ``crs`` contradicts the file's.
    """
    import geopandas as gpd
    import pandas as pd

    src_crs = None
    from_geometry = False
    if isinstance(path, pd.DataFrame):
        df = path.copy()
        if isinstance(df, gpd.GeoDataFrame):
            src_crs = df.crs
            from_geometry = True
        name = "stations"
    else:
        p = Path(path)
        name = str(p)
        if not p.is_file():
            raise InputFormatError(f"{p}: no such file")
        if p.suffix.lower() in (".csv", ".txt"):
            try:
                df = pd.read_csv(p)
            except Exception as exc:
                raise InputFormatError(f"{p}: not a readable CSV ({exc})") from None
            prj = p.with_suffix(".prj")
            if prj.is_file():
                src_crs = prj.read_text().strip()
        else:
            try:
                df = gpd.read_file(p, engine="pyogrio")
            except Exception as exc:
                raise InputFormatError(f"{p}: not a readable vector file ({exc})") from None
            src_crs = df.crs
            from_geometry = True
    if len(df) == 0:
        raise EmptyInputError(f"{name}: no stations")

    crs_col = _pick(df.columns, ("crs", "epsg", "srs"))
    if from_geometry:
        if src_crs is None:
            if crs is None:
                raise CRSError(f"{name} has no CRS; pass crs= (--crs EPSG:...)")
            src_crs = crs
        elif crs is not None and not to_crs(crs) == to_crs(src_crs):
            raise CRSError(f"{name} is in {to_crs(src_crs).to_string()}, "
                           f"but crs={crs!r} was given; drop crs=")
    else:
        if crs is not None:
            src_crs = crs
        elif src_crs is None and crs_col is not None:
            vals = df[crs_col].dropna().astype(str).unique()
            if len(vals) != 1:
                raise CRSError(
                    f"{name}: column {crs_col!r} must hold one CRS, got {list(vals)[:5]}")
            src_crs = vals[0]
            if src_crs.isdigit():
                src_crs = f"EPSG:{src_crs}"
        if src_crs is None:
            xcol = _pick(df.columns, _X_ALIASES) or ""
            hint = " (lon/lat columns: probably --crs EPSG:4326)" if xcol.lower() in (
                "lon", "longitude", "long", "lng") else ""
            raise CRSError(f"{name}: a CSV has no CRS; pass crs= (CLI: --crs EPSG:XXXX), add a "
                           f"'crs' column or a .prj file beside it{hint}")
    src_crs = to_crs(src_crs)

    out = pd.DataFrame(index=range(len(df)))
    idc = _pick(df.columns, _ID_ALIASES)
    out["station_id"] = (df[idc].astype(str).str.strip().to_numpy() if idc is not None
                         else [str(i + 1) for i in range(len(df))])
    if from_geometry:
        geom = df.geometry
        if geom.isna().any() or not (geom.geom_type == "Point").all():
            raise InputFormatError(f"{name}: stations must be single points")
        out["x_m"] = geom.x.to_numpy(float)
        out["y_m"] = geom.y.to_numpy(float)
    else:
        xc, yc = _pick(df.columns, _X_ALIASES), _pick(df.columns, _Y_ALIASES)
        if xc is None or yc is None:
            raise InputFormatError(f"{name}: needs x and y columns (e.g. 'x', 'y'); got "
                                   f"{list(df.columns)}")
        try:
            out["x_m"] = pd.to_numeric(df[xc]).to_numpy(float)
            out["y_m"] = pd.to_numeric(df[yc]).to_numpy(float)
        except (ValueError, TypeError) as exc:
            raise InputFormatError(f"{name}: non-numeric coordinates ({exc})") from None
    zc, hc = _pick(df.columns, _Z_ALIASES), _pick(df.columns, _H_ALIASES)
    try:
        if zc is not None:
            out["z_m"] = pd.to_numeric(df[zc]).to_numpy(float)
        elif from_geometry and df.geometry.has_z.all():
            out["z_m"] = np.array([g.z for g in df.geometry], float)
        if hc is not None:
            out["height_m"] = pd.to_numeric(df[hc]).to_numpy(float)
    except (ValueError, TypeError) as exc:
        raise InputFormatError(f"{name}: non-numeric heights ({exc})") from None
    bad = ~(np.isfinite(out["x_m"]) & np.isfinite(out["y_m"]))
    if bad.any():
        raise InputFormatError(f"{name}: non-finite coordinates for station(s) "
                               f"{_list_ids(out['station_id'][bad])}")
    for col in ("z_m", "height_m"):  # empty (NaN) falls back to the DSM / the batch's height
        if col in out:
            v = np.asarray(out[col], float)
            bad = np.isinf(v) | (np.abs(np.nan_to_num(v)) > 1e5)
            if bad.any():
                raise InputFormatError(f"{name}: station(s) {_list_ids(out['station_id'][bad])} "
                                       f"have an infinite or impossible {col} (beyond 100 km)")
    dup = out["station_id"][out["station_id"].duplicated()].unique()
    if len(dup):
        raise InputFormatError(f"{name}: duplicate station ids {_list_ids(dup)}")

    gdf = gpd.GeoDataFrame(out, geometry=gpd.points_from_xy(out["x_m"], out["y_m"]), crs=src_crs)
    if dsm_crs is not None and not to_crs(dsm_crs) == src_crs:
        gdf = gdf.to_crs(to_crs(dsm_crs))
        gdf["x_m"] = gdf.geometry.x.to_numpy(float)
        gdf["y_m"] = gdf.geometry.y.to_numpy(float)
    return gdf


# -- DSM access ------------------------------------------------------------------------------
class _DSM:
    """A DSM file or in-memory (array, Grid), read by window."""

    def __init__(self, dsm):
        from gisvis.io.raster import open_raster_grid
        from gisvis.horizon.sweep import HorizonEngine
        self.engine = None
        if isinstance(dsm, HorizonEngine):
            # prepared once: chunks use it directly instead of windows
            if dsm.grid.crs is None:
                raise CRSError("the DSM grid has no CRS")
            self.path, self.array, self.grid, self.engine = None, dsm.dsm, dsm.grid, dsm
        elif isinstance(dsm, (str, os.PathLike)):
            self.path = Path(dsm)
            self.grid, _ = open_raster_grid(self.path)
            self.array = None
        else:
            from gisvis.io.raster import read_dsm

            if not isinstance(dsm, (tuple, list)):
                raise ParameterError("dsm must be a path or an (array, Grid) pair")
            # +-inf kept: the tasks replace them in the windows they use
            self.array, self.grid = read_dsm(tuple(dsm), finite=False)
            if self.grid.crs is None:
                raise CRSError("the DSM grid has no CRS")
            self.path = None

    def identity(self) -> dict:
        if self.path is not None:
            return {"name": self.path.name, "sha256": file_sha256(self.path)}
        h = hashlib.sha256(np.ascontiguousarray(self.array).tobytes())
        h.update(repr((self.grid.x0, self.grid.y_top, self.grid.res, self.grid.shape)).encode())
        return {"name": "<array>", "sha256": h.hexdigest()}

    #: In process, the partitions of one tile ask for the same window one after the
    #: other: keep the last one read (horizon_batch sets this; never on a worker).
    keep_last_window = False
    _last = None

    def read(self, r0, c0, h, w):
        key = (r0, c0, h, w)
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        g = self.grid
        r1, c1 = min(r0 + h, g.height), min(c0 + w, g.width)
        r0, c0 = max(r0, 0), max(c0, 0)
        if self.path is not None:
            from gisvis.io.raster import read_raster
            out = read_raster(self.path, window=(r0, c0, r1 - r0, c1 - c0))
        else:
            out = self.array[r0:r1, c0:c1], g.window(r0, c0, r1 - r0, c1 - c0)
        if self.keep_last_window:
            self._last = (key, out)
        return out

    def values_at(self, xs, ys):
        """DSM value of the cell holding each point (NaN for nodata)."""
        rows, cols = self.grid.rowcol(xs, ys)
        r = np.clip(np.floor(rows).astype(int), 0, self.grid.height - 1)
        c = np.clip(np.floor(cols).astype(int), 0, self.grid.width - 1)
        if self.array is not None:
            return self.array[r, c]
        from gisvis.batch.partition import raster_values_at  # one decode per touched block
        return raster_values_at(self.path, r, c)


def _window_for(grid: Grid, xs, ys, reach_m):
    """(row_off, col_off, height, width) covering the points grown by ``reach_m``."""
    from gisvis.batch.partition import buffered_window
    return buffered_window(grid, xs, ys, reach_m)


# -- chunks ----------------------------------------------------------------------------------
def _compute_chunk(dsm: _DSM, stations, kw: dict, full: bool = False, window=None) -> dict:
    """Horizons of one chunk of stations, on its DSM window.

    ``window`` (row_off, col_off, height, width), when given, covers the
    chunk's reach (its tile's window); default the chunk's own.  Returns the
    :func:`gisvis.horizon.horizon_arrays` dict (``station_id`` added); with
    ``full`` also ``masks``, the stations' SkyMask objects.
    """
    from gisvis.horizon import compute_horizons, horizon_arrays

    xs = stations["x_m"].to_numpy(float)
    ys = stations["y_m"].to_numpy(float)
    if dsm.engine is not None:
        src = dsm.engine  # same results as on the window (tested)
    else:
        src = dsm.read(*(window or _window_for(dsm.grid, xs, ys, kw["max_distance_m"])))
    zs = stations["z_m"].to_numpy(float) if "z_m" in stations else None
    hs = stations["height_m"].to_numpy(float) if "height_m" in stations else None
    if hs is not None:  # a missing per-station height falls back to the batch's
        hs = np.where(np.isfinite(hs), hs, kw["observer_height_m"])
    ids = [str(s) for s in stations["station_id"]]
    if not full:
        out = horizon_arrays(src, xs, ys, zs=zs, heights=hs, errors="raise", progress=False,
                             **kw)
        out["station_id"] = ids
        return out
    masks = compute_horizons(src, xs, ys, zs=zs, heights=hs, station_ids=ids, progress=False,
                             **kw)
    out = {k: np.stack([getattr(m, k) for m in masks]) for k in _FULL_ARRAYS}
    out.update(az_deg=masks[0].az_deg, observer=np.array([m.observer for m in masks], float),
               heights_m=np.array([m.params["observer_height_m"] for m in masks], float),
               z_given=np.array([m.params["z_given"] for m in masks], bool),
               convergence_deg=np.array([m.params["convergence_deg"] for m in masks], float),
               params={k: v for k, v in masks[0].params.items() if k not in _STATION_PARAMS},
               crs=masks[0].crs, station_id=ids, masks=masks)
    return out


_FULL_ARRAYS = ("el_deg", "dist_m", "x_m", "y_m", "z_m", "edge")
_STATION_PARAMS = ("x", "y", "z", "z_given", "observer_height_m", "convergence_deg")


def _one_line(exc) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _partition_task(part, dsm_ref, kw, opts=None):
    """Horizons of one partition -> (npz bytes, meta); runs in process or on a worker.

    ``dsm_ref`` is a :class:`_DSM` (in process), a file path (read only in the
    partition's window) or an ``(array, Grid)`` scattered once to every worker.
    ``opts``: ``full`` (keep everything the full layers need), ``tol_m``
    (footprint tolerance), ``on_error`` (``"skip"``: a station whose horizon
    fails is recorded in the chunk's failures instead of failing the batch).
    The compact columns (footprint, profile, svf) are made here, on the
    worker, so the writer only appends them.
    """
    from gisvis.errors import GisvisError
    from gisvis.skymask.compact import footprint_tolerance_m

    opts = dict(opts or {})
    full = bool(opts.get("full", False))
    t0 = time.perf_counter()
    src = dsm_ref if isinstance(dsm_ref, _DSM) else _DSM(dsm_ref)
    tol_m = opts.get("tol_m") or footprint_tolerance_m(src.grid.res)
    stations = part.data
    xs = stations["x_m"].to_numpy(float)
    ys = stations["y_m"].to_numpy(float)
    win = part.window  # the tile's, shared by its partitions (in process), or the own
    r0, c0, h, w = win or _window_for(src.grid, xs, ys, kw["max_distance_m"])
    # the window actually read (clipped to the DSM), for memory accounting
    r1, c1 = min(r0 + h, src.grid.height), min(c0 + w, src.grid.width)
    cells = max(r1 - max(r0, 0), 0) * max(c1 - max(c0, 0), 0)
    failures = []
    try:
        arrays = _compute_chunk(src, stations, kw, full, win)
    except GisvisError:
        if opts.get("on_error", "fail") != "skip":
            raise
        bad = np.zeros(len(stations), bool)
        for i in range(len(stations)):  # find the failing stations one by one
            try:
                _compute_chunk(src, stations.iloc[i:i + 1], kw, full, win)
            except GisvisError as exc:
                bad[i] = True
                failures.append((str(stations["station_id"].iloc[i]), type(exc).__name__,
                                 _one_line(exc)))
        rest = stations[~bad]
        arrays = _compute_chunk(src, rest, kw, full, win) if len(rest) else None
    data = _chunk_bytes(arrays, tol_m, full, failures, opts.get("compact", True))
    return data, {"n": 0 if arrays is None else len(arrays["station_id"]),
                  "window_cells": int(cells), "compute_s": time.perf_counter() - t0}


def _chunk_bytes(arrays, tol_m, full, failures, compact=True) -> bytes:
    """The ``.npz`` bytes of a chunk: the compact columns (+ the full masks' arrays).

    ``compact=False`` (a full GeoParquet table, which has no compact rows): only
    the full masks' arrays.
    """
    from gisvis.skymask.compact import footprint_wkb, svf_and_shares

    payload = {"fail_id": np.array([f[0] for f in failures], dtype=str),
               "fail_type": np.array([f[1] for f in failures], dtype=str),
               "fail_msg": np.array([f[2] for f in failures], dtype=str)}
    if arrays is not None and len(arrays["station_id"]) and not compact:
        masks = arrays["masks"]
        payload.update({k: np.asarray(arrays[k]) for k in _FULL_ARRAYS})
        payload.update(station_id=np.array(arrays["station_id"], dtype=str),
                       az_deg=np.asarray(arrays["az_deg"], float),
                       observer=np.asarray(arrays["observer"], float),
                       params_json=np.array([json.dumps(m.params, sort_keys=True)
                                             for m in masks]),
                       crs_wkt=np.array(masks[0].crs.to_wkt("WKT2_2019")),
                       run_params=np.array(json.dumps(_plain(arrays["params"]), sort_keys=True)))
    elif arrays is not None and len(arrays["station_id"]):
        a = arrays
        obs = np.asarray(a["observer"], float)
        wkb, bounds = footprint_wkb(obs, a["x_m"], a["y_m"], a["dist_m"],
                                    mode=a["params"]["mode"], tol_m=tol_m)
        svf, share = svf_and_shares(a["az_deg"], a["el_deg"])
        null = np.array([g is None for g in wkb], bool)
        lens = np.array([0 if g is None else len(g) for g in wkb], np.int64)
        payload.update(
            station_id=np.array(a["station_id"], dtype=str),
            obs_x_m=obs[:, 0], obs_y_m=obs[:, 1], obs_z_m=obs[:, 2],
            obs_h_m=np.asarray(a["heights_m"], float), z_given=np.asarray(a["z_given"], bool),
            conv_deg=np.asarray(a["convergence_deg"], float),
            svf=svf, obstr_share=share,
            fp_wkb=np.frombuffer(b"".join(g for g in wkb if g is not None), np.uint8),
            fp_off=np.concatenate([[0], np.cumsum(lens)]), fp_null=null, fp_bounds=bounds,
            az_deg=np.asarray(a["az_deg"], float),
            run_params=np.array(json.dumps(_plain(a["params"]), sort_keys=True)),
            edge=np.asarray(a["edge"], bool))
        if full:  # float64 arrays + what the full layers need
            masks = a["masks"]
            payload.update({k: np.asarray(a[k]) for k in _FULL_ARRAYS})
            payload["observer"] = obs
            payload["params_json"] = np.array([json.dumps(m.params, sort_keys=True)
                                               for m in masks])
            payload["crs_wkt"] = np.array(masks[0].crs.to_wkt("WKT2_2019"))
        else:
            payload["el_deg"] = np.asarray(a["el_deg"], np.float32)
            payload["dist_m"] = np.asarray(a["dist_m"], np.float32)
    buf = io.BytesIO()
    np.savez(buf, **payload)
    return buf.getvalue()


def _plain(params: dict) -> dict:
    return {k: (v.item() if isinstance(v, np.generic) else v) for k, v in params.items()}


def _load_npz(src) -> dict:
    # Each ``z[key]`` decompresses the whole array again: read each once.
    with np.load(src, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _masks_from_npz(a: dict) -> list:
    """The full SkyMasks of a chunk written with the full layers."""
    from gisvis.skymask import SkyMask

    if "station_id" not in a:
        return []
    crs = to_crs(str(a["crs_wkt"]))  # parsed once per chunk, not once per station
    obs = a["observer"].tolist()
    return [SkyMask(a["az_deg"], a["el_deg"][i], a["dist_m"][i], a["x_m"][i], a["y_m"][i],
                    a["z_m"][i], a["edge"][i], tuple(obs[i]), crs,
                    json.loads(str(a["params_json"][i])), str(a["station_id"][i]))
            for i in range(len(a["station_id"]))]


def _chunks(stations, block_size_m: float, chunk_size: int):
    """Index arrays of stations grouped by spatial block, at most chunk_size each."""
    from gisvis.batch.partition import station_tiles
    return station_tiles(stations["x_m"].to_numpy(float), stations["y_m"].to_numpy(float),
                         block_size_m, chunk_size)


def _station_key(row) -> list:
    def val(k):
        v = row.get(k) if hasattr(row, "get") else None
        return None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)
    return [float(row["x_m"]), float(row["y_m"]), val("z_m"), val("height_m")]


# -- layers, failures --------------------------------------------------------------------------
#: The layers ``layers=`` may name; ``footprint`` (the compact layer) is always written.
LAYER_CHOICES = ("footprint", "glyph", "skyline", "barrier")
#: GeoPackage layer of each full layer (as gisvis.skymask.LAYERS names them).
_FULL_LAYER_NAMES = {"glyph": "skymask_glyph", "skyline": "skyline", "barrier": "barrier_points"}
ON_ERROR = ("fail", "skip")
FAILURE_COLUMNS = ("item_id", "error_type", "message")
FAILURES_LAYER = "failures"


def _check_layers(layers) -> tuple:
    """``layers=`` as a tuple of :data:`LAYER_CHOICES` (footprint first, always present)."""
    if layers is None:
        return ("footprint",)
    if isinstance(layers, str):
        items = [p.strip().lower() for p in layers.split(",") if p.strip()]
    else:
        try:
            items = [str(p).strip().lower() for p in layers]
        except TypeError:
            raise ParameterError(f"layers must be a comma-separated list of "
                                 f"{', '.join(LAYER_CHOICES)} or 'all', got {layers!r}") from None
    if items == ["all"]:
        items = list(LAYER_CHOICES)
    bad = [p for p in items if p not in LAYER_CHOICES]
    if bad:
        raise ParameterError(f"unknown layer(s) {', '.join(bad)} in layers= (--layers); choose "
                             f"from {', '.join(LAYER_CHOICES)} or 'all'")
    return tuple(p for p in LAYER_CHOICES if p == "footprint" or p in items)


def _failures_frame(rows):
    import pandas as pd
    return pd.DataFrame({c: [r[i] for r in rows] for i, c in enumerate(FAILURE_COLUMNS)},
                        columns=list(FAILURE_COLUMNS))


def _remove_orphans(output: Path) -> list:
    """Delete the temporary files a killed earlier run left beside ``output``.

    :func:`gisvis.provenance.atomic_output` names them ``.<stem>.<random>.partial<suffix>``
    (plus SQLite's ``-journal`` / ``-wal``); only one run may write an output at a
    time, so any such file is an orphan.
    """
    removed = []
    for p in output.parent.glob(f".{output.stem}.*.partial{output.suffix}*"):
        try:
            p.unlink()
            removed.append(p.name)
        except OSError:
            pass
    if removed:
        logger.info("removed %d partial file(s) of an interrupted run: %s", len(removed),
                    ", ".join(sorted(removed)))
    return removed


# -- the batch ---------------------------------------------------------------------------------
def horizon_batch(dsm, stations, output, *, crs=None, observer_height_m: float = 1.5,
                  step_deg: float = 1.0, max_distance_m: float = 300.0, mode: str = "ray",
                  edge_policy: str = "ignore", north: str = "grid", curvature: bool = False,
                  refraction_coeff: float = 0.13, layers=None, on_error: str = "fail",
                  overwrite: bool = False, resume: bool = True,
                  chunk_size: int | None = None, block_size_m: float | None = None,
                  memory_mb: float = 400.0, progress: bool = True,
                  scale_m: float | None = None, executor=None):
    """Sky masks of many stations into one GeoPackage or GeoParquet (module docstring).

    Parameters
    ----------
    dsm : path-like, (ndarray, Grid) or HorizonEngine
        The surface model; a file is read window by window.  A
        :class:`~gisvis.horizon.sweep.HorizonEngine` is used as prepared (no
        window reads; same results and checkpoint key as its (array, Grid)).
    stations : path-like or DataFrame
        Stations, read by :func:`read_stations` (reprojected to the DSM's CRS).
        A table without a CRS (and no ``crs``) is taken to be in the DSM's
        CRS, with a warning.
    output : path-like
        ``.gpkg`` to write, or ``.parquet`` for GeoParquet.
    crs : optional
        CRS of ``stations`` when the file has none (a CSV).
    observer_height_m, step_deg, max_distance_m, mode
        As in :func:`gisvis.horizon.sweep.compute_horizon`.
    edge_policy, north, curvature, refraction_coeff
        As in :func:`gisvis.horizon.sweep.compute_horizon`.  A station's
        ``height_m`` column overrides ``observer_height_m``; a ``z_m`` column
        gives the absolute observer height (NaN entries stand on the DSM).
    layers : str or sequence of str, optional
        What to write besides the compact ``footprint`` layer (one feature
        per station, :mod:`gisvis.skymask.compact`; always written):
        ``"glyph"``, ``"skyline"``, ``"barrier"`` (the ``skymask_glyph``,
        ``skyline``, ``barrier_points`` and ``station`` layers as
        :func:`gisvis.skymask.write_skymasks_gpkg` writes them), a
        comma-separated string of them, or ``"all"``.  In GeoParquet any full
        layer gives the full one-row-per-station table of
        :mod:`gisvis.skymask.parquet` instead of the compact one.
    on_error : {"fail", "skip"}
        ``"fail"`` (default): a station outside the DSM, on nodata or whose
        horizon fails stops the batch (before any work for the first two),
        naming every such station.  ``"skip"``: such stations are left out and
        recorded in the ``failures`` table (GeoPackage attribute table;
        GeoParquet key-value metadata ``gisvis_failures``; columns
        ``item_id, error_type, message``) and in ``summary.failures``.
    overwrite : bool
        Replace an existing output; also discards a checkpoint made with other
        parameters.
    resume : bool
        Reuse the checkpoint of an interrupted run with the same parameters;
        False discards it.
    chunk_size : int, optional
        Stations per partition at most (one DSM window read and one checkpoint
        part each); default from :func:`gisvis.batch.partition.auto_tiling`.
    block_size_m : float, optional
        Side of the square tiles grouping stations; default from
        :func:`~gisvis.batch.partition.auto_tiling`: ``4 * max_distance_m``,
        shrunk until a tile's DSM window fits half of ``memory_mb``.  A
        partition reads its tile grown by ``max_distance_m`` on each side, so
        such tiles read 2.25 DSM cells per tile cell, against 4 for tiles of
        ``2 * max_distance_m``.  Results are the same for any tiling.
    memory_mb : float
        Budget of one partition's window and results for the default tiling.
    progress : bool
        Show a tqdm progress bar over stations.
    scale_m : float, optional
        Glyph scale of the ``skymask_glyph`` layer (default
        :data:`gisvis.skymask.DEFAULT_GLYPH_SCALE_M`).
    executor : optional
        Where the partitions run: ``None`` (in process), ``"processes:N"``, a
        :class:`distributed.Client` or a scheduler address
        ``"tcp://HOST:PORT"`` (:func:`gisvis.batch.executors.check_executor`).
        Dask workers must see the DSM and the output folder under the same
        paths.

    Returns
    -------
    RunSummary
        ``.output`` is ``output`` (the summary is path-like: ``os.fspath``
        gives it); ``.line()`` one summary line (stations, partitions, resumed,
        seconds, stations/s, worker peak memory); ``.failures`` the failures
        table (a DataFrame, empty unless ``on_error="skip"`` skipped some).

    Raises
    ------
    CoverageError, NodataError
        Stations outside the DSM or on nodata (``on_error="fail"``); raised
        before any work, listing every offending station id.
    CheckpointError
        A checkpoint from a run with different parameters or DSM exists.
    OutputExistsError
        ``output`` exists and ``overwrite`` is False.
    ParameterError
        Bad parameters, ``layers`` or ``executor``.
    """
    import warnings

    from gisvis._validate import one_of
    from gisvis.batch.checkpoint import Checkpoint, CorruptPartError, run_key
    from gisvis.batch.executors import RunSummary, check_executor, get_executor
    from gisvis.errors import GisvisWarning

    t_start = time.perf_counter()
    output = Path(output)
    if output.suffix.lower() not in (".gpkg", ".parquet"):
        raise ParameterError(f"{output}: batch output must be a .gpkg or .parquet")
    check_output(output, overwrite)
    check_executor(executor)
    layers = _check_layers(layers)
    one_of("on_error", on_error, ON_ERROR)
    if chunk_size is not None:
        positive_int("chunk_size", chunk_size)
    max_distance_m = positive("max_distance_m", max_distance_m)
    block_size_m = positive("block_size_m", block_size_m, allow_none=True)
    _remove_orphans(output)

    src = _DSM(dsm)
    full = any(p != "footprint" for p in layers)
    block_size_m, chunk_size = _tiling(src.grid.res, max_distance_m, step_deg, memory_mb,
                                       block_size_m, chunk_size, full)
    st_src, assumed = _read_stations_for(stations, crs, src.grid.crs)
    if assumed:
        warnings.warn(f"{_name_of(stations)} has no CRS: taken to be in the DSM's CRS "
                      f"({src.grid.crs.to_string()}); pass crs= (--crs EPSG:...) if it is not",
                      GisvisWarning, stacklevel=2)
    st = _to_crs(st_src, src.grid.crs).reset_index(drop=True)
    ids = st["station_id"].to_numpy()

    # Check every station before any work, naming every bad one.
    pre_failures = []
    inside = src.grid.contains(st["x_m"].to_numpy(), st["y_m"].to_numpy())
    if not inside.all():
        msg = _outside_message(st_src, st, inside, src.grid, assumed)
        if on_error == "fail":
            raise CoverageError(msg + _SKIP_HINT)
        logger.warning("%s; skipped (on_error='skip')", msg)
        pre_failures += [(str(i), "CoverageError", "outside the DSM") for i in ids[~inside]]
        st = st[inside].reset_index(drop=True)
    if "z_m" in st and st["z_m"].isna().all():
        st = st.drop(columns="z_m")
    if len(st):
        # The sweep refuses observers on nodata cells (even with an absolute z).
        v = src.values_at(st["x_m"].to_numpy(), st["y_m"].to_numpy())
        holes = np.isnan(v)
        if holes.any():
            bad_ids = st["station_id"].to_numpy()[holes]
            msg = (f"{holes.sum()} station(s) on DSM nodata (move them or fill the DSM): "
                   f"{_list_ids(bad_ids)}")
            if on_error == "fail":
                raise NodataError(msg + _SKIP_HINT)
            logger.warning("%s; skipped (on_error='skip')", msg)
            pre_failures += [(str(i), "NodataError", "on DSM nodata") for i in bad_ids]
            st = st[~holes].reset_index(drop=True)
    if len(st) == 0:
        raise EmptyInputError(f"none of the {len(ids)} station(s) can be computed: "
                              + "; ".join(f"{f[0]}: {f[2]}" for f in pre_failures[:20]))
    ids = st["station_id"].to_numpy()

    kw = dict(observer_height_m=float(observer_height_m), step_deg=float(step_deg),
              max_distance_m=float(max_distance_m), mode=mode, edge_policy=edge_policy,
              north=north, curvature=bool(curvature), refraction_coeff=float(refraction_coeff))
    from gisvis import __version__
    from gisvis.skymask.compact import footprint_tolerance_m
    dsm_id = src.identity()
    tol_m = footprint_tolerance_m(src.grid.res)
    key_src = {"params": kw, "dsm": dsm_id, "software": __version__, "v": _MANIFEST_VERSION,
               "chunks": ("full" if full else "compact") + (
                   "-nocompact" if full and output.suffix.lower() == ".parquet" else ""),
               "on_error": on_error}
    work = work_dir_for(output)
    ck = Checkpoint.open(work, key=run_key(key_src), meta={"params": kw, "dsm": dsm_id},
                         resume=resume, overwrite=overwrite, version=_MANIFEST_VERSION,
                         what="DSM")
    done = ck.stations
    records = st.to_dict("records")
    changed = [sid for sid, row in zip(ids, records)
               if sid in done and done[sid] != _station_key(row)]
    if changed:
        raise CheckpointError(f"station(s) {_list_ids(changed)} changed since the checkpoint "
                              f"in {work}; rerun with resume=False (--no-resume)")
    summary = RunSummary(output=output, n_items=int(len(ids) + len(pre_failures)))
    # a recorded chunk whose file is missing or corrupt is recomputed
    summary.recomputed_partitions += len(ck.verify())
    summary.resumed_partitions = len(ck.chunks)
    summary.resumed_items = len(done)

    scale_m_ = None if scale_m is None else float(scale_m)
    # a full GeoParquet table holds no compact rows: its chunks need none
    opts = {"full": full, "tol_m": tol_m, "on_error": on_error,
            "compact": not (full and output.suffix.lower() == ".parquet")}
    job = _Job(output=output, ck=ck, st=st, src=src, stations=stations, kw=kw,
               layers=layers, chunk_size=chunk_size, block_size_m=block_size_m,
               scale_m=scale_m_, dsm_id=dsm_id, overwrite=overwrite, progress=progress,
               summary=summary, opts=opts, pre_failures=pre_failures, tol_m=tol_m)
    with get_executor(executor) as ex:
        summary.ran_on(ex)
        if ex.kind == "dask":
            logger.info("horizon batch on %s (%d workers), dashboard %s", summary.executor,
                        summary.n_workers, summary.dashboard_link)
        job.ex = ex
        src.keep_last_window = ex.kind == "in-process"
        job.dsm_ref = src if ex.kind != "dask" else (
            str(src.path) if src.path is not None else ex.scatter((src.array, src.grid)))
        for _attempt in range(4):
            try:
                job.run()
                break
            except CorruptPartError as exc:  # changed under our feet: recompute it
                logger.warning("%s; recomputing it", exc)
                ck.drop([exc.name])
                summary.recomputed_partitions += 1
        else:
            raise CheckpointError(f"chunk files in {work} keep changing during assembly; is "
                                  "another run writing the same output?")
    summary.n_partitions = len(ck.chunks)
    summary.failures = _failures_frame(job.failures)
    ck.remove()
    summary.seconds = time.perf_counter() - t_start
    logger.info("horizon batch done: %s", summary.line())
    return summary


_SKIP_HINT = "; on_error='skip' (--on-error skip) computes the others and lists these"


def _name_of(stations) -> str:
    return str(stations) if isinstance(stations, (str, os.PathLike)) else "the station table"


def _read_stations_for(stations, crs, dsm_crs):
    """``(stations in their own CRS, crs_assumed)``; a table without a CRS takes the DSM's."""
    try:
        return read_stations(stations, crs=crs), False
    except CRSError as exc:
        if crs is not None or "has no CRS" not in str(exc):
            raise
    return read_stations(stations, crs=dsm_crs), True


def _to_crs(st, dsm_crs):
    """Stations reprojected (pyproj, x/y order) to the DSM's CRS; x_m, y_m updated."""
    if to_crs(dsm_crs) == st.crs:
        return st
    out = st.to_crs(to_crs(dsm_crs))
    out["x_m"] = out.geometry.x.to_numpy(float)
    out["y_m"] = out.geometry.y.to_numpy(float)
    return out


def _outside_message(st_src, st, inside, grid, assumed) -> str:
    """The CoverageError text: the stations, the DSM bounds and CRS, and a hint when x and y
    look swapped (they would fall inside exchanged) or the CRS was assumed."""
    ids = st["station_id"].to_numpy()
    bounds = tuple(round(b, 3) for b in grid.bounds)
    msg = (f"{(~inside).sum()} station(s) outside the DSM (bounds {bounds} in "
           f"{grid.crs.to_string()}): {_list_ids(ids[~inside])}")
    # x and y exchanged in the stations' own CRS, then into the DSM's
    out_rows = np.flatnonzero(~inside)
    sx = st_src["y_m"].to_numpy(float)[out_rows]
    sy = st_src["x_m"].to_numpy(float)[out_rows]
    try:
        if to_crs(st_src.crs) == grid.crs:
            tx, ty = sx, sy
        else:
            from pyproj import Transformer
            tr = Transformer.from_crs(to_crs(st_src.crs), grid.crs, always_xy=True)
            with np.errstate(all="ignore"):
                tx, ty = tr.transform(sx, sy, errcheck=False)
        swapped = grid.contains(np.asarray(tx, float), np.asarray(ty, float))
    except Exception:  # a failed transform only means no hint
        swapped = np.zeros(len(out_rows), bool)
    if swapped.any():
        msg += (f"; with x and y exchanged {swapped.sum()} of them would fall inside: are the "
                f"columns swapped (x = easting/longitude, y = northing/latitude)?")
    if assumed:
        msg += (f"; the table has no CRS, so the DSM's ({grid.crs.to_string()}) was assumed: "
                "pass crs= (--crs EPSG:...), e.g. EPSG:4326 for longitude/latitude")
    return msg


class _Job:
    """One attempt at a batch's output: the writer thread, the missing work, the extra layers."""

    def __init__(self, **kw):
        self.__dict__.update(kw)
        self.failures = []

    def run(self):
        parquet = self.output.suffix.lower() == ".parquet"
        if parquet and any(p != "footprint" for p in self.layers):
            return self._run_full_parquet()
        from gisvis.provenance import atomic_output
        from gisvis.io.table import PROVENANCE_KEY, GeoParquetStream
        from gisvis.io.vector import gpkg_writer

        record = self._record()
        if parquet:
            with atomic_output(self.output, self.overwrite) as tmp:
                stream = GeoParquetStream(tmp)
                sink = _Sink(self, stream=stream)
                self._feed(sink)
                from gisvis.skymask.compact import FAILURES_KEY, FORMAT_KEY
                stream.close({PROVENANCE_KEY: record, FORMAT_KEY: sink.format_record(),
                              FAILURES_KEY: [dict(zip(FAILURE_COLUMNS, f))
                                             for f in self.failures]})
            return
        full = any(p != "footprint" for p in self.layers)
        # large pages suit the compact rows, but slow the million small barrier-point rows
        # (each transaction journals whole pages): the full layers keep SQLite's default
        with gpkg_writer(self.output, overwrite=self.overwrite, provenance_record=record,
                         page_size=None if full else _GPKG_PAGE_SIZE) as w:
            sink = _Sink(self, gpkg=w)
            self._feed(sink)
            record["skymask_format"] = sink.format_record()
            if any(p != "footprint" for p in self.layers):
                from gisvis.skymask.mask import write_skymask_layers
                names = [_FULL_LAYER_NAMES[p] for p in self.layers if p != "footprint"]
                write_skymask_layers(w, lambda: _recorded_masks(self.ck, set(sink.seen)),
                                     [*names, "station"], crs=self.src.grid.crs,
                                     scale_m=record["params"]["glyph_scale_m"],
                                     flush_stations=_FLUSH_STATIONS)
            if self.opts["on_error"] == "skip":
                w.write(FAILURES_LAYER, _failures_frame(self.failures))

    def _record(self) -> dict:
        from gisvis.skymask.mask import DEFAULT_GLYPH_SCALE_M
        scale_m = DEFAULT_GLYPH_SCALE_M if self.scale_m is None else self.scale_m
        record = provenance({**self.kw, "n_stations": int(len(self.st)),
                             "chunk_size": int(self.chunk_size), "glyph_scale_m": scale_m,
                             "layers": list(self.layers), "on_error": self.opts["on_error"]},
                            [p for p in (self.src.path, self.stations)
                             if isinstance(p, (str, os.PathLike))])
        record["dsm"] = self.dsm_id
        return record

    def _feed(self, sink):
        """Recorded chunks first, then the missing ones as they finish; all through ``sink``."""
        with sink:
            for name in sorted(self.ck.chunks, key=int):
                sink.put(name)
            t0 = time.perf_counter()
            _compute_missing(self, sink)
            self.summary.compute_seconds += time.perf_counter() - t0
        fails = {f[0]: f for f in self.pre_failures}
        fails.update({f[0]: f for f in sink.failures if f[0] not in sink.seen})
        self.failures = list(fails.values())
        if not sink.seen:  # on_error="skip" and every station failed: no output
            raise EmptyInputError(
                f"none of the {len(self.failures)} station(s) could be computed: "
                + "; ".join(f"{f[0]}: {f[1]}: {f[2]}" for f in self.failures[:10]))
        missing = set(self.st["station_id"]) - sink.seen - set(fails)
        if missing:  # cannot happen unless the checkpoint was edited by hand
            raise CheckpointError(f"{len(missing)} station(s) missing from the checkpoint: "
                                  f"{_list_ids(sorted(missing))}")

    def _run_full_parquet(self):
        """GeoParquet with full layers: the full one-row-per-station table (as before)."""
        from gisvis.skymask.parquet import write_skymasks_parquet

        sink = _Sink(self)  # records only: the table is written from the checkpoint after
        self._feed(sink)
        record = self._record()
        wanted = set(sink.seen)
        masks = (m for ms in _recorded_masks(self.ck, wanted) for m in ms)
        write_skymasks_parquet(masks, self.output, scale_m=record["params"]["glyph_scale_m"],
                               overwrite=self.overwrite, provenance_record=record)


class _Sink:
    """The writer thread of a batch: appends each finished chunk's compact rows to the output.

    The main thread hands over chunk names (:meth:`put`) as the checkpoint
    records them; the thread reads each part (hash-checked), drops stations
    already written or not in the batch (so every station is written once)
    and streams the rows into the compact layer: a GeoPackage layer in one
    GDAL session (``gpkg``) or GeoParquet row groups (``stream``).  Without
    either it only tracks what the chunks hold.  An error in the thread is
    raised in the main thread by the next :meth:`put` or at exit.
    """

    def __init__(self, job, *, gpkg=None, stream=None):
        self.job = job
        self.gpkg = gpkg
        self.stream = stream
        self.wanted = set(job.st["station_id"])
        self.seen = set()
        self.failures = []
        self.params = None
        self.az_deg = None
        self.error = None
        self.closed = False  # the thread has taken the end (or abort) marker
        self.q = queue.Queue(maxsize=16)
        self.thread = threading.Thread(target=self._run, name="horizon-batch-writer",
                                       daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, et, ev, tb):
        self.q.put(_ABORT if et is not None else _END)
        self.thread.join()
        if et is None and self.error is not None:
            raise self.error
        return False

    def put(self, name):
        if self.error is not None:
            raise self.error
        self.q.put(name)

    def format_record(self) -> dict:
        from gisvis.skymask.compact import COMPACT_LAYER, format_record

        params = self.params or {**self.job.kw, "res_m": float(self.job.src.grid.res)}
        az = self.az_deg if self.az_deg is not None else (
            np.arange(int(round(360.0 / self.job.kw["step_deg"]))) * self.job.kw["step_deg"])
        names = [COMPACT_LAYER] + [_FULL_LAYER_NAMES[p] for p in self.job.layers
                                   if p != "footprint"]
        return format_record(params, az, self.job.src.grid.crs, self.job.tol_m, layers=names)

    def _chunks(self):
        """Decoded chunks in arrival order (dicts of arrays), rows filtered; until the end."""
        while True:
            name = self.q.get()
            if name is _END or name is _ABORT:
                self.closed = True
                if name is _ABORT:
                    raise _Aborted()
                return
            a = _load_npz(io.BytesIO(self.job.ck.read_part(name)))
            self.failures += list(zip(a["fail_id"].tolist(), a["fail_type"].tolist(),
                                      a["fail_msg"].tolist()))
            if "station_id" not in a:
                continue
            ids = a["station_id"].astype(object)
            keep = np.array([s not in self.seen and s in self.wanted for s in ids], bool)
            self.seen.update(ids[keep].tolist())
            if self.params is None:
                self.params = json.loads(str(a["run_params"]))
                self.az_deg = a["az_deg"]
            if keep.any():
                yield a, ids, keep

    def _run(self):
        try:
            if self.gpkg is not None:
                from gisvis.skymask.compact import COMPACT_LAYER
                schema = _gpkg_schema()
                batches = (_gpkg_batch(a, ids, keep, schema) for a, ids, keep in self._chunks())
                import pyarrow as pa
                self.gpkg.write_arrow(COMPACT_LAYER,
                                      pa.RecordBatchReader.from_batches(schema, batches),
                                      geometry_type="Polygon", crs=self.job.src.grid.crs)
            elif self.stream is not None:
                for a, ids, keep in self._chunks():
                    tbl, bbox = _parquet_batch(a, ids, keep)
                    self.stream.write_arrow(tbl, crs=self.job.src.grid.crs,
                                            geometry_types={"geometry": ["Polygon"]},
                                            bbox={"geometry": bbox})
            else:
                for _ in self._chunks():
                    pass
        except _Aborted:
            pass
        except BaseException as exc:  # handed to the main thread (unless it is failing)
            if not (self.closed and self.q.empty() and _aborted_cause(exc)):
                self.error = exc
        finally:
            while not self.closed:  # drain, so a put() never blocks on a dead writer
                item = self.q.get()
                self.closed = item is _END or item is _ABORT


_END = object()
_ABORT = object()


class _Aborted(Exception):
    """The main thread failed: stop writing."""


def _aborted_cause(exc) -> bool:
    """Whether ``exc`` (maybe wrapped by GDAL/pyogrio) comes from an :class:`_Aborted`."""
    while exc is not None:
        if isinstance(exc, _Aborted) or "_Aborted" in str(exc):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def _wkb_array(a, keep):
    """The chunk's footprint WKB as a pyarrow binary array (null where none), rows ``keep``."""
    import pyarrow as pa

    off = a["fp_off"]
    data = a["fp_wkb"].tobytes()
    vals = [None if a["fp_null"][i] else data[off[i]:off[i + 1]]
            for i in np.flatnonzero(keep)]
    return pa.array(vals, pa.binary())


def _attr_arrays(a, ids, keep):
    import pyarrow as pa
    cols = [pa.array(ids[keep].tolist(), pa.string())]
    for k in ("obs_x_m", "obs_y_m", "obs_z_m", "obs_h_m"):
        cols.append(pa.array(a[k][keep], pa.float64()))
    cols.append(pa.array(a["z_given"][keep], pa.bool_()))
    for k in ("conv_deg", "svf", "obstr_share"):
        cols.append(pa.array(a[k][keep], pa.float64()))
    return cols


def _attr_fields():
    import pyarrow as pa
    from gisvis.skymask.compact import ATTR_COLUMNS
    return [pa.field(c, pa.string() if c == "station_id" else
                     pa.bool_() if c == "z_given" else pa.float64()) for c in ATTR_COLUMNS]


def _gpkg_schema():
    import pyarrow as pa
    return pa.schema(_attr_fields() + [pa.field("profile", pa.binary()),
                                       pa.field("geom", pa.binary())])


def _gpkg_batch(a, ids, keep, schema):
    import pyarrow as pa

    from gisvis.skymask.compact import encode_profiles

    prof = encode_profiles(a["el_deg"][keep].astype(np.float32),
                           a["dist_m"][keep].astype(np.float32), a["edge"][keep])
    n, width = prof.shape
    offsets = pa.py_buffer((np.arange(n + 1, dtype=np.int32) * width).tobytes())
    prof_arr = pa.Array.from_buffers(pa.binary(), n, [None, offsets, pa.py_buffer(prof.tobytes())])
    return pa.record_batch(_attr_arrays(a, ids, keep) + [prof_arr, _wkb_array(a, keep)],
                           schema=schema)


def _list_array(values2d, typ):
    import pyarrow as pa
    n, m = values2d.shape
    offsets = pa.array(np.arange(n + 1, dtype=np.int32) * m)
    return pa.ListArray.from_arrays(offsets, pa.array(values2d.reshape(-1), typ))


def _parquet_batch(a, ids, keep):
    """``(pyarrow.Table, bbox)`` of a chunk's compact GeoParquet rows."""
    import pyarrow as pa

    from gisvis.skymask.compact import ATTR_COLUMNS

    from gisvis.skymask.compact import quantize_distances

    codes, scale = quantize_distances(np.asarray(a["dist_m"][keep], np.float32))
    cols = _attr_arrays(a, ids, keep)
    cols += [_list_array(np.asarray(a["el_deg"][keep], np.float32), pa.float32()),
             _list_array(codes, pa.uint16()), pa.array(scale, pa.float32()),
             _list_array(np.asarray(a["edge"][keep], bool), pa.bool_()),
             _wkb_array(a, keep)]
    names = list(ATTR_COLUMNS) + ["el_deg", "dist_code", "dist_scale_m", "edge", "geometry"]
    b = a["fp_bounds"][keep]
    ok = np.isfinite(b).all(axis=1)
    bbox = ([float(b[ok, 0].min()), float(b[ok, 1].min()), float(b[ok, 2].max()),
             float(b[ok, 3].max())] if ok.any() else None)
    return pa.table(cols, names=names), bbox


def _tiling(res_m, max_distance_m, step_deg, memory_mb, block_size_m, chunk_size,
            full=True):
    """``(block_size_m, chunk_size)``: the given ones, the rest from ``auto_tiling``.

    Full layers hold each station's 7 float64 arrays three times (kernel output,
    SkyMask, npz); compact chunks about twice (kernel output, then float32 arrays
    and the footprint), so twice as many stations share one window read.
    """
    from gisvis.batch.partition import auto_tiling

    if block_size_m is not None and chunk_size is not None:
        return float(block_size_m), int(chunk_size)
    try:
        n_az = max(1, int(round(360.0 / float(step_deg))))
    except (TypeError, ValueError, ZeroDivisionError, OverflowError):
        raise ParameterError(f"step_deg must be a positive number, got {step_deg!r}") from None
    # per station: 7 arrays of n_az float64, held as masks, as npz and in the kernel output
    copies = 3 if full else 1.5
    tile_m, cap = auto_tiling(float(max_distance_m), float(res_m), copies * 7 * 8 * n_az,
                              memory_mb=memory_mb)
    return (tile_m if block_size_m is None else float(block_size_m),
            cap if chunk_size is None else int(chunk_size))


def _compute_missing(job, sink):
    """Compute every station the checkpoint lacks; hand each chunk to ``sink`` as it is recorded."""
    from tqdm.auto import tqdm

    from gisvis.batch.executors import map_partitions
    from gisvis.batch.partition import Partition

    st, ck, summary = job.st, job.ck, job.summary
    done = ck.stations
    todo = st[~st["station_id"].isin(list(done))].reset_index(drop=True)
    if len(todo) == 0:
        return
    first = ck.next_index()
    parts = []
    # In process, a tile's stations go in pieces of _PIECE_STATIONS that share the tile's
    # window (read once, kept by _DSM): the writer thread writes one piece while the next
    # is computed.  Worker processes take whole tiles (each task reads its own window).
    piece = _PIECE_STATIONS if job.ex.kind == "in-process" and job.src.engine is None else None
    for idx in _chunks(todo, job.block_size_m, job.chunk_size):
        win = None
        if piece is not None and len(idx) > piece:
            t = todo.iloc[idx]
            win = _window_for(job.src.grid, t["x_m"].to_numpy(float), t["y_m"].to_numpy(float),
                              job.kw["max_distance_m"])
        for a in range(0, len(idx), piece or len(idx)):
            rows = idx[a:a + (piece or len(idx))]
            sub = todo.iloc[rows]
            xs, ys = sub["x_m"].to_numpy(float), sub["y_m"].to_numpy(float)
            i = len(parts)
            parts.append(Partition(index=i, name=f"{first + i:05d}", rows=np.asarray(rows),
                                   tile=(0, 0), bounds=(float(xs.min()), float(ys.min()),
                                                        float(xs.max()), float(ys.max())),
                                   window=win, data=pd_records(sub)))
    n_all = ck.next_index() + len(parts)

    def keys(p):
        return list(p.data["station_id"]), [_station_key(r) for r in p.data.to_dict("records")]

    t0 = time.perf_counter()
    with tqdm(total=len(st), initial=len(st) - len(todo), disable=not job.progress,
              unit="station", desc="horizons") as bar:
        n_parts = 0
        for p, meta in map_partitions(_partition_task, parts, args=(job.dsm_ref, job.kw,
                                                                     job.opts),
                                      executor=job.ex, checkpoint=ck, keys=keys):
            sink.put(p.name)
            n_parts += 1
            summary.n_computed += p.n
            summary.max_window_cells = max(summary.max_window_cells,
                                           int(meta.get("window_cells", 0)))
            pid = meta.get("pid")
            if pid is not None:
                summary.worker_peak_rss_mb[pid] = max(summary.worker_peak_rss_mb.get(pid, 0.0),
                                                      float(meta.get("peak_rss_mb", 0.0)))
            bar.set_postfix_str(f"parts {n_parts}/{len(parts)}", refresh=False)
            bar.update(p.n)
    logger.debug("%d chunks (%d..%d) in %.2f s", len(parts), first, n_all - 1,
                 time.perf_counter() - t0)


def pd_records(df):
    """The station rows a task needs (a plain DataFrame, no geometry)."""
    import pandas as pd
    cols = [c for c in ("station_id", "x_m", "y_m", "z_m", "height_m") if c in df]
    return pd.DataFrame({c: df[c].to_numpy() for c in cols})


def _recorded_masks(ck, wanted):
    """Each recorded chunk's full masks (a list per chunk, in partition order), each station once.

    ``ck`` is the batch's :class:`~gisvis.batch.checkpoint.Checkpoint`,
    ``wanted`` the set of station ids to write.  Parts are read (and
    hash-checked) in partition order; a bad one raises
    :class:`~gisvis.batch.checkpoint.CorruptPartError` for the batch to
    recompute it.
    """
    seen = set()
    for name in sorted(ck.chunks, key=int):
        ms = []
        for m in _masks_from_npz(_load_npz(io.BytesIO(ck.read_part(name)))):
            if m.station_id not in seen and m.station_id in wanted:
                seen.add(m.station_id)
                ms.append(m)
        yield ms
