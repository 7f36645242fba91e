"""Session batches: the sessions list and the checkpointed engine behind them.

:func:`read_sessions` reads a folder of session folders or a CSV list of
sessions (the input of ``gisvis position batch`` and ``gisvis shadow-match
batch``).  :func:`run_session_batch` runs one task per session through
:func:`gisvis.batch.executors.map_partitions` with a
:class:`~gisvis.batch.checkpoint.Checkpoint` in ``OUT_DIR/<summary>.work/``:

* the part of a finished session is the bytes of its own JSON summary (which
  the task wrote into ``OUT_DIR`` atomically, last of its outputs); the
  manifest records its SHA-256 and the session's key (a hash of its files and
  truth);
* a rerun skips the recorded sessions whose part and outputs are intact and
  computes the others; a part that is corrupt, or a session JSON that no
  longer matches the recorded hash (or another output that is gone), is
  recomputed; a session whose files changed, or other parameters, raise
  :class:`~gisvis.errors.CheckpointError`;
* a failing session stops the batch (``on_error="fail"``, the default: the
  error names the session and the option; the finished sessions stay in the
  checkpoint for a rerun), or (``on_error="skip"``) is reported in the
  summary table (status ``"failed"``, its one-line error) and in the
  ``failures`` table, not recorded, so a rerun tries it again; the work folder
  is kept until every session succeeded, then removed;
* outputs in ``OUT_DIR`` that no accepted checkpoint owns are never replaced
  without ``overwrite`` (:class:`~gisvis.errors.OutputExistsError`, before any
  work).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import re
import time
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gisvis._validate import one_of
from gisvis.errors import (CheckpointError, GisvisWarning, InputFormatError, InputNotFoundError,
                      OutputExistsError, ParameterError)

__all__ = ["ON_ERROR", "FAILURE_COLUMNS", "failures_frame", "read_sessions", "run_session_batch",
           "session_task", "BatchResult", "SESSION_COLUMNS", "RESULT_COLUMNS", "session_part_name", "summary_frame",
           "write_summary_csv"]

logger = logging.getLogger(__name__)

#: Columns of a sessions CSV (only ``log`` is required).
SESSION_COLUMNS = ("session_id", "log", "nav", "sp3", "clk", "dsm", "initial", "initial_crs",
                   "truth_x", "truth_y", "truth_z", "truth_crs")
#: Columns of the per-session results table of a batch.
RESULT_COLUMNS = ["session_id", "status", "output", "error", "error_type", "seconds", "warnings"]


class BatchResult(NamedTuple):
    """What a session batch returns: ``summary, table = position_batch(...)``."""

    summary: object  # gisvis.batch.executors.RunSummary
    table: object    # pandas.DataFrame, RESULT_COLUMNS


def session_part_name(session_id: str) -> str:
    """Stable, file-name-safe partition name of a session."""
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", str(session_id))[:60]
    return f"{safe}-{hashlib.sha256(str(session_id).encode()).hexdigest()[:8]}"


# -- sessions --------------------------------------------------------------------------------
def _find(d: Path, stem: str):
    for name in (stem, stem + ".gz"):
        if (d / name).is_file():
            return d / name
    return None


def _folder_session(d: Path) -> dict:
    """A session folder: gnss_log.txt[.gz], nav.rnx[.gz], truth.csv + session.json."""
    import pandas as pd

    rec = {"session_id": d.name, "log": _find(d, "gnss_log.txt"), "nav": _find(d, "nav.rnx")}
    crs = None
    sj = d / "session.json"
    if sj.is_file():
        try:
            crs = (json.loads(sj.read_text()).get("params") or {}).get("crs")
        except ValueError:
            raise InputFormatError(f"{sj}: not valid JSON") from None
    t = d / "truth.csv"
    if t.is_file():
        try:
            tr = pd.read_csv(t)
        except Exception as exc:
            raise InputFormatError(f"{t}: not a readable CSV ({exc})") from None
        if {"x_m", "y_m"} <= set(tr.columns):
            if crs is None:
                raise InputFormatError(f"{t}: truth without a CRS (session.json params.crs)")
            zc = "h_m" if "h_m" in tr.columns else ("z_m" if "z_m" in tr.columns else None)
            rec.update(truth_x=float(tr["x_m"].mean()), truth_y=float(tr["y_m"].mean()),
                       truth_z=float(tr[zc].mean()) if zc else None, truth_crs=crs)
    return rec


def _paths(value, base: Path):
    """A path, ';'-separated paths or a list -> list of absolute path strings (or None)."""
    if value is None:
        return None
    items = value if isinstance(value, (list, tuple)) else str(value).split(";")
    out = []
    for v in items:
        v = str(v).strip()
        if v:
            p = Path(v).expanduser()
            out.append(str(p if p.is_absolute() else (base / p)))
    return out or None


def _blank(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v)) or (isinstance(v, str)
                                                                     and not v.strip())


def read_sessions(sessions) -> list[dict]:
    """Read a list of positioning sessions.

    Parameters
    ----------
    sessions : path-like or iterable of dict
        * A folder whose subfolders are sessions (as ``sample_dem/sessions/``):
          each holds ``gnss_log.txt[.gz]`` (GnssLogger log), optionally
          ``nav.rnx[.gz]`` (broadcast navigation), and ``truth.csv`` (columns
          ``x_m, y_m`` and ``h_m`` or ``z_m``; the truth is their mean) with
          ``session.json`` giving its CRS (``params.crs``).  The session id is
          the subfolder name.  A folder that is itself a session works too.
        * A CSV with one row per session and the columns of
          :data:`SESSION_COLUMNS`: ``log`` (required), ``session_id``
          (default: the log's stem and the row number), ``nav``, ``sp3``,
          ``clk`` (several files separated by ``;``), ``dsm``, ``initial``
          (``fix``, ``wls`` or ``X,Y``), ``initial_crs``, ``truth_x``,
          ``truth_y``, ``truth_z`` (optional), ``truth_crs``.  Relative paths
          are taken from the CSV's folder; empty cells use the batch defaults.
        * A list of dicts with the same keys.

    Returns
    -------
    list of dict
        One per session: the keys above, paths absolute (lists for
        ``nav/sp3/clk``), missing ones None.

    Raises
    ------
    InputNotFoundError
        No such folder or CSV; a session folder without a log.
    InputFormatError, EmptyInputError
        A CSV without a ``log`` column or with no rows, duplicate session
        ids, an unreadable truth.
    """
    import pandas as pd

    from gisvis.errors import EmptyInputError

    base = Path.cwd()
    if isinstance(sessions, (str, os.PathLike)):
        p = Path(sessions)
        if p.is_dir():
            subs = sorted(q for q in p.iterdir()
                          if q.is_dir() and _find(q, "gnss_log.txt") is not None)
            if not subs and _find(p, "gnss_log.txt") is not None:
                subs = [p]
            if not subs:
                raise InputNotFoundError(f"{p}: no session folder (with gnss_log.txt[.gz]) found")
            raw = [_folder_session(q.absolute()) for q in subs]
        elif p.is_file():
            try:
                df = pd.read_csv(p, dtype=str, keep_default_na=False)
            except Exception as exc:
                raise InputFormatError(f"{p}: not a readable sessions CSV ({exc})") from None
            df.columns = [c.strip().lower() for c in df.columns]
            if "log" not in df.columns:
                raise InputFormatError(
                    f"{p}: a sessions CSV needs a 'log' column (optional: "
                    f"{', '.join(c for c in SESSION_COLUMNS if c != 'log')}); got "
                    f"{list(df.columns)}")
            if len(df) == 0:
                raise EmptyInputError(f"{p}: no sessions")
            base = p.absolute().parent
            raw = df.to_dict("records")
            for i, r in enumerate(raw):
                if _blank(r.get("session_id")):
                    r["session_id"] = f"{Path(str(r['log'])).name.split('.')[0]}_{i}"
        else:
            raise InputNotFoundError(f"{p}: no such sessions folder or CSV")
    else:
        raw = [dict(s) for s in sessions]
        if not raw:
            raise EmptyInputError("no sessions")

    out = []
    for i, r in enumerate(raw):
        r = {str(k).strip().lower(): (None if _blank(v) else v) for k, v in r.items()}
        if r.get("log") is None:
            raise InputFormatError(f"session {r.get('session_id') or i + 1}: no log")
        log = _paths(r["log"], base)[0]
        sid = str(r.get("session_id") or Path(log).name.split(".")[0]).strip()
        rec = {"session_id": sid, "log": log}
        for k in ("nav", "sp3", "clk"):
            rec[k] = _paths(r.get(k), base)
        rec["dsm"] = _paths(r.get("dsm"), base)[0] if r.get("dsm") is not None else None
        rec["initial"] = None if r.get("initial") is None else str(r["initial"]).strip()
        rec["initial_crs"] = r.get("initial_crs")
        rec["truth"] = None
        rec["truth_crs"] = r.get("truth_crs")
        if r.get("truth_x") is not None or r.get("truth_y") is not None:
            try:
                t = [float(r["truth_x"]), float(r["truth_y"])]
                if r.get("truth_z") is not None and math.isfinite(float(r["truth_z"])):
                    t.append(float(r["truth_z"]))
            except (KeyError, TypeError, ValueError):
                raise InputFormatError(f"session {sid}: truth_x and truth_y must both be "
                                       "numbers") from None
            rec["truth"] = t
        out.append(rec)
    ids = [r["session_id"] for r in out]
    dup = sorted({s for s in ids if ids.count(s) > 1})
    if dup:
        raise InputFormatError(f"duplicate session ids: {', '.join(dup[:20])}")
    return out


def _initial_value(text):
    t = str(text).strip()
    if t.lower() in ("fix", "wls"):
        return t.lower()
    try:
        x, y = (float(v) for v in t.split(","))
    except ValueError:
        raise ParameterError(f"initial must be 'fix', 'wls' or 'X,Y', got {text!r}") from None
    return (x, y)


def _effective(rec: dict, defaults: dict) -> dict:
    """A session's run_position inputs: its own values, else the batch defaults."""
    spec = dict(rec)
    for k in ("nav", "sp3", "clk", "dsm", "initial", "initial_crs", "truth_crs"):
        if spec.get(k) is None and defaults.get(k) is not None:
            spec[k] = defaults[k]
    if isinstance(spec.get("initial"), str):
        spec["initial"] = _initial_value(spec["initial"])
    return spec


class _Hasher:
    """SHA-256 of files, each read once per batch."""

    def __init__(self):
        self.cache = {}

    def __call__(self, path):
        from gisvis.provenance import file_sha256

        if path is None:
            return None
        if isinstance(path, (list, tuple)):
            return [self(p) for p in path]
        p = str(path)
        if p not in self.cache:
            self.cache[p] = file_sha256(p) if os.path.isfile(p) else None
        return self.cache[p]


_FILE_KEYS = ("log", "nav", "sp3", "clk", "dsm")


def _file_ident(paths, hasher):
    """Files by content (SHA-256); a missing file by its path."""
    if paths is None:
        return None
    if isinstance(paths, (list, tuple)):
        return [_file_ident(p, hasher) for p in paths]
    return hasher(paths) or f"missing:{paths}"


def _session_key(spec: dict, hasher) -> str:
    """Hash of a session's inputs: its files' contents (not paths), initial and truth."""
    ident = {k: spec.get(k) for k in ("initial", "initial_crs", "truth", "truth_crs")}
    ident["files"] = {k: _file_ident(spec.get(k), hasher) for k in _FILE_KEYS}
    return hashlib.sha256(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()


def _error_line(exc) -> str:
    from gisvis.errors import GisvisError

    msg = " ".join(str(exc).split()) or type(exc).__name__
    return msg if isinstance(exc, GisvisError) else f"{type(exc).__name__}: {msg}"


ON_ERROR = ("fail", "skip")
FAILURE_COLUMNS = ("item_id", "error_type", "message")


def failures_frame(table, id_column: str = "session_id"):
    """The ``failures`` table of a batch: one row per failed item (``FAILURE_COLUMNS``)."""
    import pandas as pd

    failed = table[table["status"] == "failed"]
    return pd.DataFrame({"item_id": failed[id_column].astype(str).to_numpy(),
                         "error_type": failed["error_type"].astype(str).to_numpy(),
                         "message": failed["error"].astype(str).to_numpy()},
                        columns=list(FAILURE_COLUMNS))


def _with_item(exc, sid: str):
    """``exc`` again with the failing session named, for ``on_error="fail"``."""
    from gisvis.errors import GisvisError

    note = (f"session {sid} failed: {' '.join(str(exc).split())}; sessions finished before it "
            "are kept for a rerun; on_error='skip' (--on-error skip) goes on past failing sessions")
    if isinstance(exc, GisvisError):
        try:
            return type(exc)(note)
        except TypeError:  # a subclass with another constructor: keep it as raised
            return exc
    return exc


def session_task(part, out_dir, runner, runner_args, on_error):
    """Run ``runner(spec, out_dir, *runner_args)`` for one session (on a worker).

    ``runner`` writes the session's outputs into ``out_dir`` and returns the
    path of its JSON summary, whose bytes become the checkpoint part.

    Returns
    -------
    (bytes, dict)
        The JSON bytes (or, on failure with ``on_error="skip"``, an error
        record) and ``status, error, error_type, warnings, seconds``.
    """
    spec = part.data
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", GisvisWarning)
        try:
            data = Path(runner(spec, Path(out_dir), *runner_args)).read_bytes()
            status, err, etype = "done", "", ""
        except Exception as exc:  # one bad session must not stop the batch
            if on_error == "fail":
                raise _with_item(exc, spec["session_id"]) from exc
            err, etype = _error_line(exc), type(exc).__name__
            data = json.dumps({"session_id": spec["session_id"], "error": err}).encode()
            status = "failed"
    msgs = [" ".join(str(w.message).split()) for w in caught
            if issubclass(w.category, GisvisWarning)]
    return data, {"status": status, "error": err, "error_type": etype, "warnings": msgs,
                  "seconds": time.perf_counter() - t0}


def _outputs_match(paths, sha: str) -> bool:
    """Every output exists and the last one (the JSON summary) has the recorded hash."""
    from gisvis.batch.checkpoint import sha256_bytes

    try:
        return all(p.is_file() for p in paths) and sha256_bytes(paths[-1].read_bytes()) == sha
    except OSError:
        return False


def _diff(manifest: dict, key_j: dict) -> str:
    """What differs between a checkpoint's parameters/inputs and this run's, in one line."""
    out = []
    for part in ("params", "inputs"):
        a, b = manifest.get(part) or {}, key_j.get(part) or {}
        if part == "inputs":  # nested: defaults + file hashes
            a = {f"{k}.{j}": v for k, d in a.items() if isinstance(d, dict) for j, v in d.items()}
            b = {f"{k}.{j}": v for k, d in b.items() if isinstance(d, dict) for j, v in d.items()}
        for k in sorted(set(a) | set(b)):
            if a.get(k) != b.get(k):
                out.append(f"{k}: {a.get(k)!r} -> {b.get(k)!r}" if part == "params"
                           else f"{k} changed")
    return "; ".join(out[:8]) or "another gisvis version"


def run_session_batch(specs, out_dir, *, runner, runner_args, key_obj: dict, summary_name: str,
                      outputs_of, write_summary, sessions_name: str = "sessions",
                      label: str = "session batch", executor=None, resume: bool = True, overwrite: bool = False, progress: bool = True,
                      on_error: str = "fail", summary_format: str = "gpkg") -> "BatchResult":
    """The checkpointed engine of a session batch (module docstring).

    Parameters
    ----------
    specs : list of dict
        Sessions with defaults applied (``session_id`` plus what ``runner``
        needs; paths absolute).
    out_dir : Path
        Output folder (absolute).
    runner : callable
        Module-level ``runner(spec, out_dir, *runner_args) -> json_path``.
    runner_args : tuple
        Its extra arguments (picklable).
    key_obj : dict
        Parameters and shared inputs' identity; hashed into the run key.
    summary_name : str
        Stem of the merged outputs (``<summary_name>.csv/.gpkg``) and of the
        work folder ``<summary_name>.work``.
    outputs_of : callable
        ``outputs_of(out_dir, session_id) -> [Path, ...]``, the JSON summary last.
    write_summary : callable
        ``write_summary(paths, table, records, overwrite)`` with ``paths``
        ``{"csv": ..., "vector": ...}`` (the ``.gpkg`` or ``.parquet``) and
        ``records`` session id -> parsed JSON.
    sessions_name, label : str
        For messages and logs.
    executor, resume, overwrite, progress, on_error, summary_format
        As in :func:`gisvis.batch.positions.position_batch`.

    Returns
    -------
    BatchResult
    """
    import pandas as pd

    from gisvis import __version__
    from gisvis.batch.checkpoint import Checkpoint, run_key
    from gisvis.batch.executors import RunSummary, check_executor, get_executor, map_partitions
    from gisvis.batch.partition import Partition

    t_start = time.perf_counter()
    one_of("on_error", on_error, ON_ERROR)
    one_of("summary_format", summary_format, ("gpkg", "parquet"))
    check_executor(executor)
    hasher = _Hasher()
    key_j = json.loads(json.dumps(key_obj, default=str))
    key = run_key({**key_j, "software": __version__, "v": 1})
    work = out_dir / f"{summary_name}.work"
    man_path = work / "manifest.json"
    accepted = False
    if resume and man_path.is_file():
        try:
            old = json.loads(man_path.read_text())
            accepted = old.get("run_key") == key
        except (OSError, ValueError, AttributeError):
            old = None  # Checkpoint.open reports an unreadable manifest
        if old is not None and not accepted and not overwrite:
            raise CheckpointError(f"checkpoint {work} was made with other parameters or inputs "
                                  f"({_diff(old, key_j)}); rerun with the same ones, or with "
                                  "overwrite=True / resume=False (--overwrite / --no-resume) to "
                                  "start over")
    paths = {"csv": out_dir / f"{summary_name}.csv",
             "vector": out_dir / f"{summary_name}.{summary_format}"}
    if not (accepted or overwrite or (resume and man_path.is_file())):
        # fail before any work: never clobber outputs this batch did not write (a checkpoint
        # with another key is reported by Checkpoint.open instead)
        clash = [p for s in specs for p in outputs_of(out_dir, s["session_id"]) if p.exists()]
        clash += [p for p in paths.values() if p.exists()]
        if clash:
            names = ", ".join(p.name for p in clash[:6]) + (
                f" and {len(clash) - 6} more" if len(clash) > 6 else "")
            raise OutputExistsError(f"{out_dir} already holds outputs ({names}); use "
                                    "overwrite=True (--overwrite) to replace them")
    out_dir.mkdir(parents=True, exist_ok=True)
    ck = Checkpoint.open(work, key=key,
                         meta={"params": key_j.get("params"), "inputs": key_j.get("inputs"),
                               "input": {"name": sessions_name}},
                         resume=resume, overwrite=overwrite, version=1,
                         what="sessions list", prefix="session_", suffix=".json")

    skeys = {s["session_id"]: s.get("key") or _session_key(s, hasher) for s in specs}
    names = {s["session_id"]: session_part_name(s["session_id"]) for s in specs}
    changed = [sid for sid, k in skeys.items() if sid in ck.stations and ck.stations[sid] != k]
    if changed:
        raise CheckpointError(f"session(s) {', '.join(changed[:20])} changed since the "
                              f"checkpoint in {work}; rerun with resume=False (--no-resume)")
    summary = RunSummary(output=paths["csv"], n_items=len(specs), n_partitions=len(specs))
    bad = ck.verify()
    stale = [names[sid] for sid in names if names[sid] in ck.chunks
             and not _outputs_match(outputs_of(out_dir, sid), ck.hashes[names[sid]])]
    if stale:
        logger.warning("%d recorded session(s) whose outputs are missing or changed will be "
                       "recomputed", len(stale))
        ck.drop(stale)
    summary.recomputed_partitions = len(bad) + len(stale)
    wanted = set(names.values())
    summary.resumed_partitions = summary.resumed_items = sum(1 for n in ck.chunks if n in wanted)

    parts = [Partition(index=i, name=names[s["session_id"]], rows=np.array([i]), tile=(0, 0),
                       bounds=(math.nan,) * 4, data=s) for i, s in enumerate(specs)]

    def keys(p):
        sid = p.data["session_id"]
        return [sid], [skeys[sid]]

    rows = {}
    with get_executor(executor) as ex:
        summary.ran_on(ex)
        if ex.kind == "dask":
            logger.info("%s on %s (%d workers), dashboard %s", label, summary.executor,
                        summary.n_workers, summary.dashboard_link)
        t0 = time.perf_counter()
        for p, meta in map_partitions(session_task, parts,
                                      args=(str(out_dir), runner, tuple(runner_args), on_error),
                                      executor=ex, checkpoint=ck, keys=keys, progress=progress,
                                      desc="sessions"):
            sid = p.data["session_id"]
            summary.n_computed += 1
            pid = meta.get("pid")
            if pid is not None:
                summary.worker_peak_rss_mb[pid] = max(summary.worker_peak_rss_mb.get(pid, 0.0),
                                                      float(meta.get("peak_rss_mb", 0.0)))
            if meta["status"] == "failed":
                ck.drop([p.name])  # not finished: a rerun tries it again
                logger.info("session %s failed: %s", sid, meta["error"])
            for w in meta.get("warnings", []):
                logger.info("session %s: %s", sid, w)
            rows[sid] = {"session_id": sid, "status": meta["status"],
                         "output": str(outputs_of(out_dir, sid)[0]) if meta["status"] == "done"
                         else "", "error": meta["error"],
                         "error_type": meta.get("error_type", ""), "seconds": float(meta["seconds"]),
                         "warnings": "; ".join(meta.get("warnings", []))}
        summary.compute_seconds = time.perf_counter() - t0

    records = {}
    for s in specs:
        sid = s["session_id"]
        if sid not in rows:  # resumed
            rows[sid] = {"session_id": sid, "status": "resumed",
                         "output": str(outputs_of(out_dir, sid)[0]), "error": "",
                         "error_type": "", "seconds": 0.0,
                         "warnings": ""}
        if names[sid] in ck.chunks:
            records[sid] = json.loads(ck.read_part(names[sid]))
    table = pd.DataFrame([rows[s["session_id"]] for s in specs], columns=RESULT_COLUMNS)
    write_summary(paths, table, records, overwrite=True)
    n_failed = int((table["status"] == "failed").sum())
    if n_failed == 0:
        ck.remove()
    else:
        ck.compact()  # the journal folded into the manifest the rerun starts from
        logger.info("%d of %d session(s) failed; rerun to retry them (checkpoint kept in %s)",
                    n_failed, len(specs), work)
    summary.seconds = time.perf_counter() - t_start
    logger.info("%s done: %s, %d failed", label, summary.line("sessions"), n_failed)
    return BatchResult(summary, table)


_TEXT_COLUMNS = ("session_id", "status", "error", "output", "crs")


def summary_frame(rows: list):
    """Summary rows (dicts) -> DataFrame; None -> NaN in the numeric (non-text) columns."""
    import pandas as pd

    df = pd.DataFrame(rows)
    for c in df.columns:
        if c not in _TEXT_COLUMNS:
            df[c] = pd.to_numeric(df[c], errors="coerce")
    return df


def write_summary_csv(path, df, *, overwrite: bool) -> None:
    """Write a batch's summary table as CSV, atomically (:func:`gisvis.io.table.write_csv`)."""
    from gisvis.io.table import write_csv

    write_csv(df, path, overwrite=overwrite)


def write_points_gpkg(path, layers: dict, *, overwrite: bool, fallback=None, failures=None):
    """Write point layers ``name -> (DataFrame, x_col, y_col, crs)`` into one GeoPackage.

    Through :func:`gisvis.io.vector.write_gpkg` (atomic, QGIS styles).  Empty layers
    are skipped; when all are empty ``fallback`` (a DataFrame) is written as an
    attribute-only layer ``sessions``.  ``failures`` (:func:`failures_frame`)
    becomes the attribute table ``failures`` (GeoPackage) or, when it has rows,
    ``<stem>.failures.parquet`` beside a GeoParquet summary.  A
    ``.parquet`` path gets one GeoParquet table instead (the layers stacked,
    their name in a column ``layer``; see :func:`write_points_parquet`).
    """
    import geopandas as gpd

    from gisvis.io.vector import write_gpkg

    if Path(path).suffix.lower() == ".parquet":
        if failures is not None and len(failures):
            from gisvis.io.table import write_parquet
            write_parquet(Path(path).with_suffix(".failures.parquet"), failures,
                          overwrite=True)
        return write_points_parquet(path, layers, overwrite=overwrite, fallback=fallback)

    out = {}
    for name, (df, xc, yc, crs) in layers.items():
        if len(df) == 0:
            continue
        out[name] = gpd.GeoDataFrame(df.reset_index(drop=True),
                                     geometry=gpd.points_from_xy(df[xc], df[yc]), crs=crs)
    with warnings.catch_warnings():  # an attribute table has no CRS, by design
        warnings.simplefilter("ignore", UserWarning)
        if not out:
            fb = fallback if fallback is not None else gpd.pd.DataFrame({"session_id": []})
            out["sessions"] = gpd.GeoDataFrame(fb, geometry=[None] * len(fb))
        if failures is not None:
            out["failures"] = failures.reset_index(drop=True)
        write_gpkg(path, out, overwrite=overwrite)


def write_points_parquet(path, layers: dict, *, overwrite: bool, fallback=None):
    """The layers of :func:`write_points_gpkg` as one GeoParquet table, atomically.

    Rows of every non-empty layer, stacked, with the layer's name in the
    first column ``layer`` (all layers share one CRS); when all are empty,
    ``fallback`` with a null geometry column.
    """
    import geopandas as gpd
    import pandas as pd

    from gisvis.io.table import write_geoparquet

    frames, crss = [], set()
    for name, (df, xc, yc, crs) in layers.items():
        if len(df) == 0:
            continue
        gdf = gpd.GeoDataFrame(df.reset_index(drop=True),
                               geometry=gpd.points_from_xy(df[xc], df[yc]), crs=crs)
        gdf.insert(0, "layer", name)
        frames.append(gdf)
        crss.add(None if crs is None else gpd.GeoSeries([], crs=crs).crs.to_wkt())
    if len(crss) > 1:
        raise ParameterError("point layers in several CRSs cannot share one GeoParquet table")
    if frames:
        out = gpd.GeoDataFrame(pd.concat(frames, ignore_index=True), crs=frames[0].crs)
    else:
        fb = fallback if fallback is not None else pd.DataFrame({"session_id": []})
        out = gpd.GeoDataFrame(fb.reset_index(drop=True), geometry=[None] * len(fb))
    with warnings.catch_warnings():  # an attribute-only table has no CRS, by design
        warnings.simplefilter("ignore", UserWarning)
        write_geoparquet(out, path, overwrite=overwrite)


def session_specs(sessions, *, nav=None, sp3=None, clk=None, dsm=None, initial=None,
                  initial_crs=None, truth_crs=None):
    """Sessions with the batch defaults applied, and the defaults' identity.

    Returns
    -------
    specs : list of dict
        :func:`read_sessions` records; a session's own ``nav, sp3, clk, dsm,
        initial, initial_crs, truth_crs`` win over the defaults; ``initial``
        parsed (``"fix"``, ``"wls"`` or ``(x, y)``); ``key`` hashes the
        session's files (by content), initial and truth.
    ident : dict
        The defaults (JSON-ready, paths absolute) and their files' SHA-256,
        for the run key.
    """
    base = Path.cwd()
    if initial is not None and not isinstance(initial, str):
        try:
            initial = tuple(float(v) for v in initial)
        except (TypeError, ValueError):
            raise ParameterError(f"initial must be 'fix', 'wls' or (x, y), got {initial!r}") \
                from None
    else:  # a session without its own starts from the phone's Fix mean
        initial = "fix" if initial is None else str(initial).strip()
        _initial_value(initial)  # fail early on a bad default
    defaults = {"nav": _paths(nav, base), "sp3": _paths(sp3, base), "clk": _paths(clk, base),
                "dsm": _paths(dsm, base)[0] if dsm is not None else None, "initial": initial,
                "initial_crs": initial_crs, "truth_crs": truth_crs}
    for k in ("nav", "sp3", "clk", "dsm"):  # shared inputs: fail before any work
        for q in ([defaults[k]] if isinstance(defaults[k], str) else defaults[k] or []):
            if not os.path.isfile(q):
                raise InputNotFoundError(f"{q}: no such file ({k})")
    specs = [_effective(r, defaults) for r in read_sessions(sessions)]
    hasher = _Hasher()
    # files by content, so a moved or re-spelled path still resumes
    ident = {"defaults": json.loads(json.dumps(
                 {k: v for k, v in defaults.items() if k not in _FILE_KEYS}, default=str)),
             "files": {k: _file_ident(defaults[k], hasher) for k in ("nav", "sp3", "clk", "dsm")}}
    for spec in specs:  # same hasher: a DSM shared by all sessions is read once
        spec["key"] = _session_key(spec, hasher)
    return specs, ident
