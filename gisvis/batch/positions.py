"""Many positioning sessions at once (layer 9): in process or on dask; resumable.

:func:`position_batch` runs :func:`gisvis.pipelines.position.run_position` on
every session of a folder or a CSV list (:func:`gisvis.batch.sessions.read_sessions`),
one partition per session, through :func:`gisvis.batch.executors.map_partitions`
on the ``executor=`` of every batch (``None``, ``"processes:N"``, a dask
``Client`` or ``"tcp://HOST:PORT"``):

* **Outputs.**  Each session writes ``OUT_DIR/<session_id>.gpkg``,
  ``.geojson`` and ``.json`` itself (atomically, by
  :func:`gisvis.pipelines.position_layers.write_position_outputs`; on dask the worker
  writes them, so workers must see ``OUT_DIR`` under the same path).  At the
  end ``OUT_DIR/sessions_summary.csv`` (one row per session: status, error,
  station, truth, both solutions' means and accuracy) and
  ``OUT_DIR/sessions_summary.gpkg`` (layers ``wls_all`` and ``selected``: one
  point per session at the solution's mean) are written atomically.
* **Checkpoint.**  ``OUT_DIR/sessions_summary.work/`` holds a
  :class:`~gisvis.batch.checkpoint.Checkpoint`: the part of a finished session
  is the bytes of its ``OUT.json`` (SHA-256 in the manifest).  The run key
  hashes the parameters, the default DSM / navigation files and the gisvis
  version; each session's key hashes its own files (log, navigation, DSM) and
  truth.  A rerun of the same command after a kill (client, worker or
  machine) skips the recorded sessions and computes the others: no session
  is lost or duplicated.  A recorded session whose part is corrupt, or whose
  ``OUT.json`` no longer matches the recorded hash (or whose ``.gpkg`` /
  ``.geojson`` is gone), is recomputed.  Other parameters raise
  :class:`~gisvis.errors.CheckpointError` (``resume=False`` or
  ``overwrite=True`` start afresh); a session whose files changed too.
* **Failures.**  By default (``on_error="fail"``) a failing session stops the
  batch with an error that names it.  With ``on_error="skip"`` it is
  reported (status ``"failed"`` and its one-line error, a row of the
  ``failures`` table) and the others go on;
  failed sessions are not recorded, so a rerun tries them again, and the work
  folder is kept until every session succeeded.
* **Outputs never clobbered.**  Without ``overwrite``, session outputs or a
  summary already in ``OUT_DIR`` that are not this batch's own (no accepted
  checkpoint) raise :class:`~gisvis.errors.OutputExistsError` before any work.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from gisvis._validate import finite
from gisvis.errors import ParameterError
from gisvis.batch.sessions import (RESULT_COLUMNS, SESSION_COLUMNS, BatchResult, failures_frame,
                                   read_sessions, run_session_batch, session_part_name,
                                   session_specs, summary_frame, write_points_gpkg,
                                   write_summary_csv)

__all__ = ["read_sessions", "position_batch", "BatchResult", "SESSION_COLUMNS",
           "RESULT_COLUMNS", "SUMMARY_NAME", "work_dir_for", "session_part_name"]

logger = logging.getLogger(__name__)

#: Stem of the merged outputs in ``OUT_DIR``.
SUMMARY_NAME = "sessions_summary"
# run_position keywords the batch sets itself (per session or from its own arguments)
_RESERVED = ("log", "output", "overwrite", "quiet", "station_id", "truth")
_PER_SESSION = ("nav", "sp3", "clk", "dsm", "initial", "initial_crs", "truth_crs")
_SOLUTION_KEYS = ("mean_x_m", "mean_y_m", "mean_h_m", "mean_lat_deg", "mean_lon_deg", "n_epochs",
                  "n_sats_median", "dx_m", "dy_m", "dd_m", "dh_m", "err_2d_median_m",
                  "err_2d_rms_m", "err_2d_p95_m")


def work_dir_for(out_dir) -> Path:
    """The checkpoint folder of a position batch writing to ``out_dir``."""
    return Path(out_dir) / f"{SUMMARY_NAME}.work"


def outputs_of(out_dir: Path, sid: str) -> list[Path]:
    """A session's outputs in ``out_dir`` (its JSON summary last)."""
    g = Path(out_dir) / f"{sid}.gpkg"
    return [g, g.with_suffix(".geojson"), g.with_suffix(".json")]


# -- the task --------------------------------------------------------------------------------
def _run_session(spec: dict, gpkg: Path, params: dict):
    """run_position of one session into ``gpkg`` (+ .geojson, .json)."""
    from gisvis.pipelines.position import run_position

    return run_position(spec["log"], nav=spec.get("nav"), sp3=spec.get("sp3"),
                        clk=spec.get("clk"), dsm=spec.get("dsm"),
                        initial=spec.get("initial") or "fix",
                        initial_crs=spec.get("initial_crs"), truth=spec.get("truth"),
                        truth_crs=spec.get("truth_crs"), station_id=spec["session_id"],
                        output=gpkg, overwrite=True, quiet=True, **params)


def _position_runner(spec: dict, out_dir: Path, params: dict) -> Path:
    """One session's outputs; returns its OUT.json (the checkpoint part)."""
    gpkg = outputs_of(out_dir, spec["session_id"])[0]
    _run_session(spec, gpkg, params)
    return gpkg.with_suffix(".json")


# -- the batch -------------------------------------------------------------------------------
def _check_params(kwargs) -> dict:
    import inspect

    from gisvis.pipelines.position import run_position

    sig = inspect.signature(run_position)
    bad = sorted(set(kwargs) & set(_RESERVED))
    if bad:
        raise ParameterError(f"{', '.join(bad)} cannot be given to a batch (per-session truth "
                             "comes from the sessions table; outputs go to out_dir)")
    unknown = sorted(set(kwargs) - set(sig.parameters))
    if unknown:
        raise ParameterError(f"unknown keyword(s) for run_position: {unknown}")
    params = {}
    for name, p in sig.parameters.items():
        if name in _RESERVED or name in _PER_SESSION:
            continue
        params[name] = kwargs.get(name, p.default)
    return params


def position_batch(sessions, out_dir, *, nav=None, sp3=None, clk=None, dsm=None,
                   initial=None, initial_crs=None, truth_crs=None, executor=None,
                   resume: bool = True, overwrite: bool = False, progress: bool = True,
                   on_error: str = "fail", summary_format: str = "gpkg",
                   **run_position_kwargs) -> BatchResult:
    """Position every session of ``sessions`` into ``out_dir``, in process or on dask.

    Parameters
    ----------
    sessions : path-like or iterable of dict
        Session folder or CSV (see :func:`read_sessions`).
    out_dir : path-like
        Receives ``<session_id>.gpkg/.geojson/.json`` and
        ``sessions_summary.csv/.gpkg`` (module docstring); created if missing.
    nav, sp3, clk : path-like or list, optional
        Navigation / orbit / clock files of sessions that name none.
    dsm : path-like, optional
        Surface model of sessions that name none (without one a session gets
        only the all-satellite WLS).
    initial, initial_crs, truth_crs : optional
        Defaults for sessions that give none (see
        :func:`gisvis.pipelines.position.run_position`).
    executor : optional
        Where the sessions run: ``None`` (in process), ``"processes:N"``, a
        :class:`distributed.Client` or a scheduler address ``"tcp://HOST:PORT"``
        (:func:`gisvis.batch.executors.check_executor`); dask workers must see
        the inputs and ``out_dir`` under the same paths.
    resume : bool
        Continue an interrupted batch with the same parameters; False starts
        afresh.
    overwrite : bool
        Replace existing outputs; also discards a checkpoint made with other
        parameters.
    progress : bool
        tqdm bar over sessions (partitions done / total).
    on_error : {"fail", "skip"}
        ``"fail"`` (default): a failing session stops the batch with its error,
        which names the session (the sessions finished before it are kept for a
        rerun); ``"skip"``: record it (status ``"failed"``, ``error``,
        ``error_type``; the ``failures`` table of the summary GeoPackage) and go on.
    summary_format : {"gpkg", "parquet"}
        The merged point summary: a GeoPackage (one layer per solution) or
        one GeoParquet table (layers stacked, column ``layer``).
    **run_position_kwargs
        Every other keyword of :func:`~gisvis.pipelines.position.run_position`
        (``mask_deg``, ``corr_min``, ``observer_height_m``, ``mode``...),
        the same for all sessions.

    Returns
    -------
    BatchResult
        ``summary`` (:class:`~gisvis.batch.executors.RunSummary`, ``.output``
        the summary CSV, ``.line("sessions")`` one line) and ``table``
        (pandas.DataFrame, one row per session in input order:
        ``session_id, status`` (``"done"``, ``"resumed"`` or ``"failed"``),
        ``output`` (the session's .gpkg), ``error``, ``seconds``, ``warnings``).

    Raises
    ------
    CheckpointError
        A checkpoint made with other parameters or inputs exists (and neither
        ``overwrite`` nor ``resume=False``), or a recorded session's files changed.
    OutputExistsError
        Outputs in ``out_dir`` that this batch did not write, without ``overwrite``.
    ParameterError
        Bad or reserved keywords, a bad ``executor`` or ``on_error``.
    CoverageError
        A session's truth or initial point outside the area of use of its CRS
        (:func:`gisvis.geo.check_in_area_of_use`), before any session runs.
    InputFormatError, InputNotFoundError
        Unreadable sessions list.
    """
    params = _check_params(run_position_kwargs)
    if params.get("track_step_s") is not None:  # fail before any session runs
        finite("track_step_s", params["track_step_s"], positive=True)
    specs, ident = session_specs(sessions, nav=nav, sp3=sp3, clk=clk, dsm=dsm, initial=initial,
                                 initial_crs=initial_crs, truth_crs=truth_crs)
    _check_coordinates(specs)  # a truth or initial point in the wrong order fails before any work
    key_obj = {"params": params, "inputs": ident, "task": "position"}
    return run_session_batch(specs, Path(out_dir).absolute(), runner=_position_runner,
                             runner_args=(params,), key_obj=key_obj, summary_name=SUMMARY_NAME,
                             outputs_of=outputs_of, write_summary=_write_summary,
                             sessions_name=_name(sessions, len(specs)), label="position batch",
                             executor=executor, resume=resume, overwrite=overwrite, progress=progress, on_error=on_error,
                             summary_format=summary_format)


def _check_coordinates(specs):
    """Each session's truth / (x, y) initial point against its CRS's area of use."""
    from gisvis.geo import check_in_area_of_use

    for spec in specs:
        sid = spec.get("session_id")
        t, tc = spec.get("truth"), spec.get("truth_crs")
        if t is not None and tc is not None:
            check_in_area_of_use(t[0], t[1], tc, what=f"session {sid}: truth (truth_x, truth_y)")
        ini, ic = spec.get("initial"), spec.get("initial_crs")
        if isinstance(ini, str) and "," in ini:
            try:
                ini = tuple(float(v) for v in ini.split(","))
            except ValueError:
                ini = None
        if ini is not None and not isinstance(ini, str) and ic is not None:
            check_in_area_of_use(ini[0], ini[1], ic, what=f"session {sid}: initial point")


def _name(sessions, n):
    return str(sessions) if isinstance(sessions, (str, os.PathLike)) else f"{n} sessions"


def summary_rows(table, records: dict):
    """One flat row per session: status, station, truth, both solutions' means and accuracy."""
    out = []
    for r in table.to_dict("records"):
        rec = records.get(r["session_id"]) or {}
        row = {"session_id": r["session_id"], "status": r["status"], "error": r["error"],
               "seconds": r["seconds"], "output": r["output"], "crs": rec.get("crs")}
        st = rec.get("station") or {}
        row.update(station_x_m=st.get("x_m"), station_y_m=st.get("y_m"), station_z_m=st.get("z_m"))
        tr = rec.get("truth") or {}
        row.update(truth_x_m=tr.get("x_m"), truth_y_m=tr.get("y_m"), truth_h_m=tr.get("h_m"))
        cnt = rec.get("counts") or {}
        cls = rec.get("classification") or {}
        row.update(n_epochs=cnt.get("n_epochs"), n_observed=cls.get("n_observed"),
                   n_signal_visible=cls.get("n_signal_visible"),
                   n_selected=cls.get("n_selected"),
                   rate_of_improvement_pct=rec.get("rate_of_improvement_pct"))
        for sol in ("wls_all", "selected"):
            v = (rec.get("solutions") or {}).get(sol) or {}
            for k in _SOLUTION_KEYS:
                row[f"{sol}_{k}"] = v.get(k)
        out.append(row)
    return summary_frame(out)


def _write_summary(paths: dict, table, records: dict, *, overwrite: bool):
    """``sessions_summary.csv`` and ``.gpkg`` (one point layer per solution), atomically."""
    df = summary_rows(table, records)
    write_summary_csv(paths["csv"], df, overwrite=overwrite)
    crss = set(df["crs"].dropna())
    layers = {}
    for sol in ("wls_all", "selected"):
        cols = [f"{sol}_{k}" for k in _SOLUTION_KEYS]
        sub = df[["session_id", "status", "crs", "truth_x_m", "truth_y_m",
                  "rate_of_improvement_pct"] + cols].copy()
        sub = sub[sub[f"{sol}_mean_x_m"].notna()]
        sub.columns = [c[len(sol) + 1:] if c.startswith(sol + "_") else c for c in sub.columns]
        if len(crss) == 1:
            layers[sol] = (sub, "mean_x_m", "mean_y_m", next(iter(crss)))
        else:  # sessions in several CRSs: WGS 84 layers
            layers[sol] = (sub, "mean_lon_deg", "mean_lat_deg", "EPSG:4326")
    write_points_gpkg(paths["vector"], layers, overwrite=overwrite,
                      fallback=df[["session_id", "status", "error"]],
                      failures=failures_frame(table))
