"""Horizons of many stations into one GeoPackage (layer 9): windowed, parallel, resumable.

:func:`horizon_batch` is the one entry point: it computes the sky mask of
every station of a table and writes them all into one GeoPackage with the
layers of :meth:`gisvis.skymask.SkyMask.write_gpkg` (every station in each
layer, keyed by ``station_id``), or into one GeoParquet table.

* **Windowed.**  Stations are grouped into square spatial tiles
  (``block_size_m``) and partitions of at most ``chunk_size`` stations; by
  default both come from :func:`gisvis.batch.partition.auto_tiling` (tiles
  ``4 * max_distance_m`` wide within a memory budget).  Each partition reads
  only its DSM window (the stations' bounding box grown by
  ``max_distance_m`` plus two cells), so DSMs larger than memory work.  A
  window reaches every cell a ray of ``max_distance_m`` can meet, so results
  equal a computation on the whole DSM, for any tiling.
* **Parallel.**  Each chunk goes through :func:`gisvis.horizon.sweep.compute_horizons`,
  whose numba kernel runs its stations in parallel (``prange``).
* **Checked first.**  Before any work every station is checked: stations
  outside the DSM or on a nodata cell fail the whole batch
  with one :class:`CoverageError` / :class:`NodataError` listing all offending ids.
* **Resumable.**  Work goes to a folder ``<output>.work/`` beside the output:
  one ``chunk_NNNNN.npz`` per finished chunk (written atomically), a
  ``manifest.json`` base state and an append-only journal (one checksummed,
  fsync'd line per finished chunk; a torn last line is ignored) that record the
  finished station ids and coordinates and a key hashing the parameters, the
  gisvis version and the DSM's SHA-256.  A rerun with the same key skips the
  finished stations (a chunk written but not yet journalled is recomputed,
  so no station is duplicated); a different key raises :class:`CheckpointError`
  unless ``overwrite=True`` or ``resume=False`` (which start afresh).  When all
  stations are done the GeoPackage is assembled in a temporary file, renamed to
  ``output`` and the work folder removed: the output never exists in partial
  form.  Rows are grouped by spatial block, not in input order; join on
  ``station_id``.  Two runs must not share one output at the same time.
  The manifest also records the SHA-256 of every chunk file
  (:class:`gisvis.batch.checkpoint.Checkpoint`): a missing, truncated or
  altered chunk is detected on resume and at assembly and its stations are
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
import time
from pathlib import Path

import numpy as np

from gisvis._validate import positive, positive_int
from gisvis.batch.checkpoint import work_dir_for
from gisvis.errors import (CheckpointError, CoverageError, CRSError, EmptyInputError,
                      InputFormatError, NodataError, ParameterError)
from gisvis.grid import Grid, to_crs
from gisvis.provenance import check_output, file_sha256, provenance

__all__ = ["read_stations", "horizon_batch", "work_dir_for"]

logger = logging.getLogger(__name__)

_ID_ALIASES = ("station_id", "id", "station", "name", "site", "point_id", "pid", "fid")
_X_ALIASES = ("x_m", "x", "easting", "east", "e", "lon", "longitude", "long", "lng")
_Y_ALIASES = ("y_m", "y", "northing", "north", "n", "lat", "latitude")
_Z_ALIASES = ("z_m", "z", "elevation", "elev", "altitude", "alt")
_H_ALIASES = ("height_m", "height", "observer_height_m", "obs_h_m", "antenna_height",
              "ant_height", "hgt")
_MANIFEST_VERSION = 2  # 2: chunk hashes
_FLUSH_STATIONS = 2_000  # stations buffered before a GeoPackage append of their polygons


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

    def read(self, r0, c0, h, w):
        g = self.grid
        r1, c1 = min(r0 + h, g.height), min(c0 + w, g.width)
        r0, c0 = max(r0, 0), max(c0, 0)
        if self.path is not None:
            from gisvis.io.raster import read_raster
            return read_raster(self.path, window=(r0, c0, r1 - r0, c1 - c0))
        return self.array[r0:r1, c0:c1], g.window(r0, c0, r1 - r0, c1 - c0)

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
def _compute_chunk(dsm: _DSM, stations, kw: dict) -> list:
    """Sky masks of one chunk of stations, on its DSM window."""
    from gisvis.horizon.sweep import compute_horizons

    xs = stations["x_m"].to_numpy(float)
    ys = stations["y_m"].to_numpy(float)
    if dsm.engine is not None:
        src = dsm.engine  # same results as on the window (tested)
    else:
        src = dsm.read(*_window_for(dsm.grid, xs, ys, kw["max_distance_m"]))
    zs = stations["z_m"].to_numpy(float) if "z_m" in stations else None
    hs = stations["height_m"].to_numpy(float) if "height_m" in stations else None
    if hs is not None:  # a missing per-station height falls back to the batch's
        hs = np.where(np.isfinite(hs), hs, kw["observer_height_m"])
    return compute_horizons(src, xs, ys, zs=zs, heights=hs,
                            station_ids=list(stations["station_id"]), progress=False, **kw)


def _partition_task(part, dsm_ref, kw):
    """Sky masks of one partition -> (npz bytes, meta); runs in process or on a worker.

    ``dsm_ref`` is a :class:`_DSM` (in process), a file path (read only in the
    partition's window) or an ``(array, Grid)`` scattered once to every worker.
    """
    t0 = time.perf_counter()
    src = dsm_ref if isinstance(dsm_ref, _DSM) else _DSM(dsm_ref)
    stations = part.data
    xs = stations["x_m"].to_numpy(float)
    ys = stations["y_m"].to_numpy(float)
    r0, c0, h, w = _window_for(src.grid, xs, ys, kw["max_distance_m"])
    # the window actually read (clipped to the DSM), for memory accounting
    r1, c1 = min(r0 + h, src.grid.height), min(c0 + w, src.grid.width)
    cells = max(r1 - max(r0, 0), 0) * max(c1 - max(c0, 0), 0)
    masks = _compute_chunk(src, stations, kw)
    return _chunk_bytes(masks), {"n": len(masks), "window_cells": int(cells),
                                 "compute_s": time.perf_counter() - t0}


def _chunk_bytes(masks) -> bytes:
    """The ``.npz`` bytes of a chunk of sky masks."""
    payload = {
        "station_id": np.array([m.station_id for m in masks]),
        "observer": np.array([m.observer for m in masks], float),
        "params_json": np.array([json.dumps(m.params, sort_keys=True) for m in masks]),
        "crs_wkt": np.array(masks[0].crs.to_wkt("WKT2_2019")),
    }
    for k in ("az_deg", "el_deg", "dist_m", "x_m", "y_m", "z_m", "edge"):
        payload[k] = np.stack([getattr(m, k) for m in masks])
    buf = io.BytesIO()
    np.savez(buf, **payload)
    return buf.getvalue()


def _masks_from_npz(src) -> list:
    from gisvis.skymask import SkyMask
    # Each ``z[key]`` decompresses the whole array again: read each once, and
    # parse the CRS once per chunk, not once per station.
    with np.load(src, allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    crs = to_crs(str(a["crs_wkt"]))
    obs = a["observer"].tolist()
    return [SkyMask(a["az_deg"][i], a["el_deg"][i], a["dist_m"][i], a["x_m"][i], a["y_m"][i],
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


def horizon_batch(dsm, stations, output, *, crs=None, observer_height_m: float = 1.5,
                  step_deg: float = 1.0, max_distance_m: float = 300.0, mode: str = "ray",
                  edge_policy: str = "ignore", north: str = "grid", curvature: bool = False,
                  refraction_coeff: float = 0.13, overwrite: bool = False, resume: bool = True,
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
    output : path-like
        ``.gpkg`` to write, or ``.parquet`` for GeoParquet (one row per station,
        see :mod:`gisvis.skymask.parquet`).
    crs : optional
        CRS of ``stations`` when the file has none (a CSV).
    observer_height_m, step_deg, max_distance_m, mode
        As in :func:`gisvis.horizon.sweep.compute_horizon`.
    edge_policy, north, curvature, refraction_coeff
        As in :func:`gisvis.horizon.sweep.compute_horizon`.  A station's
        ``height_m`` column overrides ``observer_height_m``; a ``z_m`` column
        gives the absolute observer height (NaN entries stand on the DSM).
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
        seconds, stations/s, worker peak memory).

    Raises
    ------
    CoverageError, NodataError
        Stations outside the DSM or on nodata; raised before any
        work, listing every offending station id.
    CheckpointError
        A checkpoint from a run with different parameters or DSM exists.
    OutputExistsError
        ``output`` exists and ``overwrite`` is False.
    ParameterError
        Bad parameters or ``executor``.
    """
    from gisvis.batch.checkpoint import Checkpoint, CorruptPartError, run_key
    from gisvis.batch.executors import RunSummary, check_executor, get_executor

    t_start = time.perf_counter()
    output = Path(output)
    if output.suffix.lower() not in (".gpkg", ".parquet"):
        raise ParameterError(f"{output}: batch output must be a .gpkg or .parquet")
    check_output(output, overwrite)
    check_executor(executor)
    if chunk_size is not None:
        positive_int("chunk_size", chunk_size)
    max_distance_m = positive("max_distance_m", max_distance_m)
    block_size_m = positive("block_size_m", block_size_m, allow_none=True)

    src = _DSM(dsm)
    block_size_m, chunk_size = _tiling(src.grid.res, max_distance_m, step_deg, memory_mb,
                                       block_size_m, chunk_size)
    st = read_stations(stations, crs=crs, dsm_crs=src.grid.crs)
    st = st.reset_index(drop=True)
    ids = st["station_id"].to_numpy()

    # Fail before any work, naming every bad station.
    inside = src.grid.contains(st["x_m"].to_numpy(), st["y_m"].to_numpy())
    if not inside.all():
        raise CoverageError(f"{(~inside).sum()} station(s) outside the DSM "
                            f"{tuple(round(b, 3) for b in src.grid.bounds)}: "
                            f"{_list_ids(ids[~inside])}")
    if "z_m" in st and st["z_m"].isna().all():
        st = st.drop(columns="z_m")
    # The sweep refuses observers on nodata cells (even with an absolute z).
    v = src.values_at(st["x_m"].to_numpy(), st["y_m"].to_numpy())
    if np.isnan(v).any():
        raise NodataError(f"{np.isnan(v).sum()} station(s) on DSM nodata (move them or fill "
                          f"the DSM): {_list_ids(ids[np.isnan(v)])}")

    kw = dict(observer_height_m=float(observer_height_m), step_deg=float(step_deg),
              max_distance_m=float(max_distance_m), mode=mode, edge_policy=edge_policy,
              north=north, curvature=bool(curvature), refraction_coeff=float(refraction_coeff))
    from gisvis import __version__
    dsm_id = src.identity()
    key_src = {"params": kw, "dsm": dsm_id, "software": __version__, "v": _MANIFEST_VERSION}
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
    summary = RunSummary(output=output, n_items=int(len(st)))
    # a recorded chunk whose file is missing or corrupt is recomputed
    summary.recomputed_partitions += len(ck.verify())
    summary.resumed_partitions = len(ck.chunks)
    summary.resumed_items = len(done)

    scale_m_ = None if scale_m is None else float(scale_m)
    with get_executor(executor) as ex:
        summary.ran_on(ex)
        if ex.kind == "dask":
            logger.info("horizon batch on %s (%d workers), dashboard %s", summary.executor,
                        summary.n_workers, summary.dashboard_link)
        dsm_ref = src if ex.kind != "dask" else (
            str(src.path) if src.path is not None else ex.scatter((src.array, src.grid)))
        for _attempt in range(4):
            t0 = time.perf_counter()
            _compute_missing(st, ck, ex, dsm_ref, kw, block_size_m, chunk_size, progress,
                             summary)
            summary.compute_seconds += time.perf_counter() - t0
            try:
                _assemble(output, ck, st, src, stations, kw, chunk_size, scale_m_, dsm_id,
                          overwrite)
                break
            except CorruptPartError as exc:  # changed under our feet: recompute it
                logger.warning("%s; recomputing it", exc)
                ck.drop([exc.name])
                summary.recomputed_partitions += 1
        else:
            raise CheckpointError(f"chunk files in {work} keep changing during assembly; is "
                                  "another run writing the same output?")
    summary.n_partitions = len(ck.chunks)
    ck.remove()
    summary.seconds = time.perf_counter() - t_start
    logger.info("horizon batch done: %s", summary.line())
    return summary


def _tiling(res_m, max_distance_m, step_deg, memory_mb, block_size_m, chunk_size):
    """``(block_size_m, chunk_size)``: the given ones, the rest from ``auto_tiling``."""
    from gisvis.batch.partition import auto_tiling

    if block_size_m is not None and chunk_size is not None:
        return float(block_size_m), int(chunk_size)
    try:
        n_az = max(1, int(round(360.0 / float(step_deg))))
    except (TypeError, ValueError, ZeroDivisionError, OverflowError):
        raise ParameterError(f"step_deg must be a positive number, got {step_deg!r}") from None
    # per station: 7 arrays of n_az float64, held as masks, as npz and in the kernel output
    tile_m, cap = auto_tiling(float(max_distance_m), float(res_m), 3 * 7 * 8 * n_az,
                              memory_mb=memory_mb)
    return (tile_m if block_size_m is None else float(block_size_m),
            cap if chunk_size is None else int(chunk_size))


def _compute_missing(st, ck, ex, dsm_ref, kw, block_size_m, chunk_size, progress, summary):
    """Compute every station the checkpoint lacks, recording each chunk as it arrives."""
    from tqdm.auto import tqdm

    from gisvis.batch.executors import map_partitions
    from gisvis.batch.partition import Partition

    done = ck.stations
    todo = st[~st["station_id"].isin(list(done))].reset_index(drop=True)
    if len(todo) == 0:
        return
    first = ck.next_index()
    parts = []
    for i, idx in enumerate(_chunks(todo, block_size_m, chunk_size)):
        sub = todo.iloc[idx]
        xs, ys = sub["x_m"].to_numpy(float), sub["y_m"].to_numpy(float)
        parts.append(Partition(index=i, name=f"{first + i:05d}", rows=np.asarray(idx),
                               tile=(0, 0), bounds=(float(xs.min()), float(ys.min()),
                                                    float(xs.max()), float(ys.max())),
                               data=pd_records(sub)))
    n_all = ck.next_index() + len(parts)

    def keys(p):
        return list(p.data["station_id"]), [_station_key(r) for r in p.data.to_dict("records")]

    t0 = time.perf_counter()
    with tqdm(total=len(st), initial=len(st) - len(todo), disable=not progress,
              unit="station", desc="horizons") as bar:
        n_parts = 0
        for p, meta in map_partitions(_partition_task, parts, args=(dsm_ref, kw), executor=ex,
                                      checkpoint=ck, keys=keys):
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


def _assemble(output, ck, st, src, stations, kw, chunk_size, scale_m, dsm_id, overwrite):
    """Write the GeoPackage from the recorded chunks, each station once (atomic)."""
    from gisvis.skymask.mask import DEFAULT_GLYPH_SCALE_M, write_skymasks_gpkg_streamed

    scale_m = DEFAULT_GLYPH_SCALE_M if scale_m is None else scale_m
    ids = st["station_id"].to_numpy()
    record = provenance({**kw, "n_stations": int(len(st)), "chunk_size": int(chunk_size),
                         "glyph_scale_m": scale_m},
                        [p for p in (src.path, stations) if isinstance(p, (str, os.PathLike))])
    record["dsm"] = dsm_id
    wanted = set(ids)
    if output.suffix.lower() == ".parquet":  # GeoParquet: one row per station (gisvis.batch)
        return _assemble_parquet(output, ck, wanted, record, scale_m, overwrite)

    write_skymasks_gpkg_streamed(lambda: _recorded_masks(ck, wanted), output, crs=src.grid.crs,
                                 provenance_record=record, overwrite=overwrite, scale_m=scale_m,
                                 flush_stations=_FLUSH_STATIONS)


def _recorded_masks(ck, wanted):
    """Each recorded chunk's masks (a list per chunk, in partition order), each station once.

    ``ck`` is the batch's :class:`~gisvis.batch.checkpoint.Checkpoint`,
    ``wanted`` the set of station ids of the batch.  Parts are read (and
    hash-checked) in partition order; a bad one raises
    :class:`~gisvis.batch.checkpoint.CorruptPartError` for the batch to
    recompute it.
    """
    seen = set()
    for name in sorted(ck.chunks, key=int):
        ms = []
        for m in _masks_from_npz(io.BytesIO(ck.read_part(name))):
            if m.station_id not in seen and m.station_id in wanted:
                seen.add(m.station_id)
                ms.append(m)
        yield ms
    missing = wanted - seen
    if missing:  # cannot happen unless the checkpoint was edited by hand
        raise CheckpointError(f"{len(missing)} station(s) missing from the checkpoint: "
                              f"{_list_ids(sorted(missing))}")


def _assemble_parquet(output, ck, wanted, record, scale_m, overwrite) -> None:
    """Final merge of a checkpointed horizon batch into GeoParquet (each station once)."""
    from gisvis.skymask.parquet import write_skymasks_parquet

    masks = (m for ms in _recorded_masks(ck, wanted) for m in ms)
    write_skymasks_parquet(masks, output, scale_m=scale_m, overwrite=overwrite,
                           provenance_record=record)
