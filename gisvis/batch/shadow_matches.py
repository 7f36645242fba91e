"""Shadow matching of many sessions (layer 9): in process or on dask; resumable.

:func:`shadow_batch` runs the ``gisvis shadow-match`` pipeline
(:func:`gisvis.pipelines.shadow.shadow_match_log`: ``read_android`` -> ``add_sv_states`` ->
``add_el_az`` -> :func:`gisvis.shadow.shadow_match`) on every session of a
folder or CSV list (:func:`gisvis.batch.sessions.read_sessions`), one
partition per session, with the checkpointed engine
:func:`gisvis.batch.sessions.run_session_batch` (same resume, corruption and
failure rules and the same ``executor=`` as
:func:`gisvis.batch.positions.position_batch`).

Outputs in ``OUT_DIR``:

* ``<session_id>.tif`` -- the score surface (:meth:`ShadowMatchResult.write_geotiff`);
* ``<session_id>.json`` -- the position (``format: "gisvis-shadow-match"``,
  ``position.x_m/y_m``, ``spread_m``, ``cov_m2``, ``n_best``,
  ``n_candidates``, ``initial``, ``truth`` and the error against it when the
  session has one, parameters and provenance), written last (it marks the
  session complete and is its checkpoint part);
* ``shadow_summary.csv`` (one row per session) and ``shadow_summary.gpkg``
  (layer ``shadow_match``: one point per session at its position), written
  atomically at the end; the work folder is ``shadow_summary.work/``.
"""

from __future__ import annotations

import json
import logging
import math
import os
from pathlib import Path

from gisvis.errors import ParameterError
from gisvis.batch.sessions import (BatchResult, failures_frame, run_session_batch, session_specs,
                                   summary_frame, write_points_gpkg, write_summary_csv)

__all__ = ["shadow_batch", "SUMMARY_NAME", "work_dir_for"]

logger = logging.getLogger(__name__)

#: Stem of the merged outputs in ``OUT_DIR``.
SUMMARY_NAME = "shadow_summary"
FORMAT = "gisvis-shadow-match"
# shadow_match arguments the pipeline supplies itself, or that are per session
_RESERVED = ("obs", "dsm", "initial_xy", "hgrid", "covariance", "expected")


def work_dir_for(out_dir) -> Path:
    """The checkpoint folder of a shadow-match batch writing to ``out_dir``."""
    return Path(out_dir) / f"{SUMMARY_NAME}.work"


def outputs_of(out_dir: Path, sid: str) -> list[Path]:
    """A session's outputs (its JSON summary last)."""
    t = Path(out_dir) / f"{sid}.tif"
    return [t, t.with_suffix(".json")]


def _truth_in(spec, crs):
    t = spec.get("truth")
    if t is None:
        return None
    x, y = float(t[0]), float(t[1])
    tc = spec.get("truth_crs")
    if tc is not None:
        from gisvis.geo import transform_xy
        from gisvis.grid import to_crs
        if not to_crs(tc) == crs:
            x, y = transform_xy(x, y, tc, crs)
    return x, y


def _run_session(spec: dict, tif: Path, params: dict):
    """The pipeline of one session; writes its score GeoTIFF, returns the summary dict."""
    from gisvis.provenance import provenance
    from gisvis.pipelines.shadow import shadow_match_log

    p = dict(params)
    per_epoch = bool(p.get("per_epoch", False))
    res, xy = shadow_match_log(spec["log"], spec.get("nav"), spec.get("dsm"),
                             initial=spec.get("initial") or "fix",
                             initial_crs=spec.get("initial_crs"), **p)
    res.write_geotiff(tif, per_epoch=per_epoch, overwrite=True)
    truth = _truth_in(spec, res.crs)
    err = None
    if truth is not None:
        dx, dy = res.x - truth[0], res.y - truth[1]
        err = {"dx_m": dx, "dy_m": dy, "dd_m": math.hypot(dx, dy),
               "initial_dd_m": math.hypot(xy[0] - truth[0], xy[1] - truth[1])}
    inputs = [q for q in [spec["log"], *(spec.get("nav") or []), spec.get("dsm")]
              if q is not None and os.path.isfile(q)]
    return {"format": FORMAT, "version": 1, "session_id": spec["session_id"],
            "crs": res.crs.to_string() if res.crs is not None else None,
            "initial": {"x_m": xy[0], "y_m": xy[1]},
            "position": {"x_m": res.x, "y_m": res.y}, "spread_m": res.spread_m,
            "cov_m2": [[float(v) for v in row] for row in res.cov], "n_best": res.n_best,
            "n_candidates": res.params["n_candidates"], "n_epochs": res.params["n_epochs"],
            "truth": None if truth is None else {"x_m": truth[0], "y_m": truth[1]},
            "error": err, "outputs": {"tif": tif.name}, "drop_report": res.drop_report,
            "params": res.params_for_tags(),
            "provenance": provenance({**params, "initial": spec.get("initial")}, inputs)}


def _shadow_runner(spec: dict, out_dir: Path, params: dict) -> Path:
    """Score GeoTIFF, then the JSON summary (atomic, last); returns the JSON path."""
    from gisvis.provenance import atomic_output

    tif, js = outputs_of(out_dir, spec["session_id"])
    rec = _run_session(spec, tif, params)
    text = json.dumps(rec, indent=1, sort_keys=True, default=_nan_none, allow_nan=False)
    if js.exists():  # an interrupted rewrite must never look complete
        js.unlink()
    with atomic_output(js, True) as tmp:
        tmp.write_text(text)
    return js


def _nan_none(v):
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    return None if not math.isfinite(f) else f


def _check_params(kwargs) -> dict:
    import inspect

    from gisvis.pipelines.shadow import shadow_match_log
    from gisvis.shadow import shadow_match

    sig = dict(inspect.signature(shadow_match).parameters)
    # shadow_match_log's own keywords (the measurement filters, on_bad_lines)
    sig.update({n: p for n, p in inspect.signature(shadow_match_log).parameters.items()
                if p.kind == p.KEYWORD_ONLY and n not in ("initial", "initial_crs")})
    bad = sorted(set(kwargs) & set(_RESERVED))
    if bad:
        raise ParameterError(f"{', '.join(bad)} cannot be given to a shadow-match batch")
    unknown = sorted(set(kwargs) - set(sig))
    if unknown:
        raise ParameterError(f"unknown keyword(s) for shadow_match: {unknown}")
    return {n: kwargs.get(n, p.default) for n, p in sig.items()
            if n not in _RESERVED}


def shadow_batch(sessions, out_dir, *, nav=None, dsm=None, initial=None, initial_crs=None,
                 truth_crs=None, executor=None, resume: bool = True, overwrite: bool = False,
                 progress: bool = True, on_error: str = "fail",
                 summary_format: str = "gpkg", **shadow_kwargs) -> BatchResult:
    """Shadow-match every session of ``sessions`` into ``out_dir``.

    Parameters
    ----------
    sessions : path-like or iterable of dict
        Session folder or CSV (:func:`gisvis.batch.sessions.read_sessions`).
    out_dir : path-like
        Receives ``<session_id>.tif/.json`` and ``shadow_summary.csv/.gpkg``.
    nav, dsm : optional
        Navigation file(s) / DSM of sessions that name none (both are needed).
    initial, initial_crs, truth_crs : optional
        Defaults for sessions that give none (initial default ``"fix"``).
    executor : optional
        ``None`` (in process), ``"processes:N"``, a :class:`distributed.Client`
        or ``"tcp://HOST:PORT"`` (:func:`gisvis.batch.executors.check_executor`).
    resume, overwrite, progress, on_error, summary_format
        As in :func:`gisvis.batch.positions.position_batch` (``summary_format``
        ``"parquet"`` writes ``shadow_summary.parquet``).
    **shadow_kwargs
        Keywords of :func:`gisvis.shadow.shadow_match` (``half_width_m``,
        ``spacing_m``, ``mask_deg``, ``cn0_mid_dbhz``, ``estimator``,
        ``per_epoch``...), the same for every session.

    Returns
    -------
    BatchResult
        ``summary`` (RunSummary; ``.output`` the summary CSV) and ``table``
        (``session_id, status, output, error, seconds, warnings``).

    Raises
    ------
    CheckpointError, OutputExistsError, ParameterError, InputFormatError
        As :func:`~gisvis.batch.positions.position_batch`.
    """
    params = _check_params(shadow_kwargs)
    if params.get("dtm") is not None:
        params["dtm"] = str(Path(params["dtm"]).absolute())
    specs, ident = session_specs(sessions, nav=nav, dsm=dsm, initial=initial,
                                 initial_crs=initial_crs, truth_crs=truth_crs)
    for s in specs:
        if s.get("dsm") is None:
            raise ParameterError(f"session {s['session_id']}: no DSM (give dsm=, --dsm, or a "
                                 "'dsm' column)")
    key_obj = {"params": params, "inputs": ident, "task": "shadow-match"}
    name = str(sessions) if isinstance(sessions, (str, os.PathLike)) else f"{len(specs)} sessions"
    return run_session_batch(specs, Path(out_dir).absolute(), runner=_shadow_runner,
                             runner_args=(params,), key_obj=key_obj, summary_name=SUMMARY_NAME,
                             outputs_of=outputs_of, write_summary=_write_summary,
                             sessions_name=name, label="shadow-match batch",
                             executor=executor, resume=resume, overwrite=overwrite, progress=progress, on_error=on_error,
                             summary_format=summary_format)


def summary_rows(table, records: dict):
    """One flat row per session: status, position, spread, truth and error."""
    out = []
    for r in table.to_dict("records"):
        rec = records.get(r["session_id"]) or {}
        pos, ini = rec.get("position") or {}, rec.get("initial") or {}
        tr, err = rec.get("truth") or {}, rec.get("error") or {}
        out.append({"session_id": r["session_id"], "status": r["status"], "error": r["error"],
                    "seconds": r["seconds"], "output": r["output"], "crs": rec.get("crs"),
                    "x_m": pos.get("x_m"), "y_m": pos.get("y_m"),
                    "spread_m": rec.get("spread_m"), "n_best": rec.get("n_best"),
                    "n_candidates": rec.get("n_candidates"), "n_epochs": rec.get("n_epochs"),
                    "initial_x_m": ini.get("x_m"), "initial_y_m": ini.get("y_m"),
                    "truth_x_m": tr.get("x_m"), "truth_y_m": tr.get("y_m"),
                    "dx_m": err.get("dx_m"), "dy_m": err.get("dy_m"), "dd_m": err.get("dd_m"),
                    "initial_dd_m": err.get("initial_dd_m")})
    return summary_frame(out)


def _write_summary(paths: dict, table, records: dict, *, overwrite: bool):
    df = summary_rows(table, records)
    write_summary_csv(paths["csv"], df, overwrite=overwrite)
    ok = df[df["x_m"].notna()].copy()
    crss = set(ok["crs"].dropna())
    if len(crss) <= 1:
        layers = {"shadow_match": (ok, "x_m", "y_m", next(iter(crss)) if crss else None)}
    else:  # sessions on DSMs in several CRSs: one WGS 84 layer
        from gisvis.geo import transform_xy
        for c in crss:
            m = ok["crs"] == c
            lon, lat = transform_xy(ok.loc[m, "x_m"].to_numpy(), ok.loc[m, "y_m"].to_numpy(), c,
                                    "EPSG:4326")
            ok.loc[m, "lon_deg"], ok.loc[m, "lat_deg"] = lon, lat
        layers = {"shadow_match": (ok, "lon_deg", "lat_deg", "EPSG:4326")}
    write_points_gpkg(paths["vector"], layers, overwrite=overwrite,
                      fallback=df[["session_id", "status", "error"]],
                      failures=failures_frame(table))
