"""Self-contained HTML report of a gisvis run folder, and the run's figures.

:func:`build_report` reads whatever a run folder holds and writes one HTML file
with everything inline (CSS, figures as base64 PNG; no external links):

* inputs, outputs and parameters -- ``demo_summary.json``, ``*session*.json``
  and the provenance records of each GeoPackage
  (:func:`gisvis.skymask.read_gpkg_provenance`);
* a map of the DSM (``*dsm*.tif``, else the first GeoTIFF) with the stations,
  their visible ranges and, when present, fixes, means, truth and the
  shadow-matching score surface (``*score*.tif``);
* a sky plot per station (sky masks from ``*.gpkg``), with satellite tracks
  and final classes when present;
* per station, when present: the final visible satellites (layout of the
  paper's Tables 17, 19, 21), the per-satellite classification, the accuracy
  table (Tables 18, 20, 22: X, Y, dX, dY, dD and the rate of improvement), and
  the signal figures (Figs. 7-10);
* any other PNG under ``figures/`` (e.g. the 3D screenshot).

GNSS result files (looked for in the folder and its direct subfolders; ``<sid>``
is the station id, or a ``station_id`` column holds it):

==========================  =====================================================
``tracks_<sid>.csv``        ``sv, az_deg, el_deg[, gps_time_ns]``
``classes_<sid>.csv``       :func:`gisvis.gnss.classify.combine_with_skymask` table
``accuracy_<sid>.csv``      :func:`gisvis.gnss.accuracy.accuracy_report` table
                            (first column: solution name)
``signals_<sid>.csv``       ``gps_time_ns, sv, cn0_dbhz, el_deg[, prc_mps]``
``fixes_<sid>.csv``         per-epoch fixes with ``sol`` and ``x_m, y_m`` or
                            ``lat_deg, lon_deg``
==========================  =====================================================

:func:`write_run_figures` writes the same figures as PNG + SVG into
``<run>/figures/`` (plus a 3D scene of one station), for QGIS/print use.
"""

from __future__ import annotations

import base64
import html
import json
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .errors import InputFormatError, ParameterError
from .provenance import atomic_output, check_output

__all__ = ["build_report", "write_run_figures", "write_demo_figures", "scan_run",
           "accuracy_table", "SOLUTION_LABELS"]

#: Solution name -> row label of the accuracy table.
SOLUTION_LABELS = {"wls_all": "WLS", "selected": "SM technique", "sm": "SM technique",
                   "shadow": "Shadow matching"}

_GNSS_KINDS = ("tracks", "classes", "accuracy", "signals", "fixes")


# -- discovering a run -------------------------------------------------------------------------
def _files(run: Path, pattern: str):
    out = [p for p in run.glob(pattern) if not p.name.startswith(".")]
    for sub in sorted(q for q in run.iterdir() if q.is_dir() and not q.name.startswith(".")):
        out += [p for p in sub.glob(pattern) if not p.name.startswith(".")]
    return sorted(out)


def _per_station(paths, kind):
    """{station_id or "": DataFrame} from kind_<sid>.csv / kind.csv (station_id column)."""
    import pandas as pd

    out = {}
    for p in paths:
        stem = p.stem
        sid = stem[len(kind) + 1:] if stem.startswith(kind + "_") else ""
        try:
            df = pd.read_csv(p)
        except (OSError, ValueError) as exc:
            raise InputFormatError(f"{p}: not a readable CSV ({exc})") from None
        if kind == "accuracy":
            first = df.columns[0]
            df = df.rename(columns={first: "solution"}).set_index("solution")
        if not sid and "station_id" in df.columns:
            for s, g in df.groupby(df["station_id"].astype(str)):
                out[s] = g.drop(columns="station_id")
        else:
            out[sid] = df
    return out


def scan_run(run_dir) -> dict:
    """What a run folder holds (see the module docstring for the names).

    Returns
    -------
    dict
        ``summary`` (dict or None), ``sessions`` (list of dicts), ``dsm``, ``score``
        (paths or None), ``gpkgs`` (paths), ``masks`` (list of SkyMask), ``provenance``
        ({gpkg name: [records]}) and one dict per GNSS kind ``{station_id: DataFrame}``.
    """
    from .skymask import read_gpkg_provenance, read_skymasks

    run = Path(run_dir)
    if not run.is_dir():
        raise InputFormatError(f"{run}: no such run folder")
    info = {"run_dir": run, "summary": None, "sessions": []}
    s = run / "demo_summary.json"
    if s.is_file():
        info["summary"] = json.loads(s.read_text())
    for p in _files(run, "*session*.json"):
        try:
            info["sessions"].append({"file": p.name, **json.loads(p.read_text())})
        except ValueError:
            continue
    tifs = [p for p in _files(run, "*.tif") if ".partial" not in p.name]
    score = [p for p in tifs if "score" in p.stem.lower()]
    dsm = [p for p in tifs if "dsm" in p.stem.lower()] or [p for p in tifs if p not in score]
    info["dsm"] = dsm[0] if dsm else None
    info["score"] = score[0] if score else None
    info["gpkgs"] = _files(run, "*.gpkg")
    info["masks"], info["provenance"] = [], {}
    for g in info["gpkgs"]:
        try:
            info["masks"] += read_skymasks(g)
        except InputFormatError:
            pass  # a GeoPackage of other layers (e.g. GNSS results)
        info["provenance"][g.name] = read_gpkg_provenance(g)
    for kind in _GNSS_KINDS:
        info[kind] = _per_station(_files(run, f"{kind}*.csv"), kind)
    return info


# -- tables ---------------------------------------------------------------------------------
def accuracy_table(acc, *, truth_label: str = "Truth"):
    """Accuracy in the layout of the paper's Tables 18, 20, 22.

    Parameters
    ----------
    acc : pandas.DataFrame
        :func:`gisvis.gnss.accuracy.accuracy_report` output (index: solution).

    Returns
    -------
    pandas.DataFrame
        Rows truth, then each solution; columns ``X, Y, ΔX, ΔY, ΔD, Rate of
        improvement`` (the rate as text, e.g. ``"356%"``).
    """
    import pandas as pd

    need = {"x_m", "y_m", "dx_m", "dy_m", "dd_m"}
    if not need <= set(acc.columns):
        raise ParameterError(f"accuracy table lacks columns {sorted(need - set(acc.columns))}")
    ok = acc.dropna(subset=["x_m", "dx_m"])
    rows = []
    if len(ok):
        tx = float(ok["x_m"].iloc[0] - ok["dx_m"].iloc[0])
        ty = float(ok["y_m"].iloc[0] - ok["dy_m"].iloc[0])
        rows.append({"": truth_label, "X": tx, "Y": ty, "ΔX": np.nan, "ΔY": np.nan,
                     "ΔD": np.nan, "Rate of improvement": ""})
    for name, r in acc.iterrows():
        rate = r.get("rate_of_improvement_pct", np.nan)
        rows.append({"": SOLUTION_LABELS.get(str(name), str(name)), "X": r["x_m"], "Y": r["y_m"],
                     "ΔX": r["dx_m"], "ΔY": r["dy_m"], "ΔD": r["dd_m"],
                     "Rate of improvement": f"{rate:.0f}%" if np.isfinite(rate) else ""})
    return pd.DataFrame(rows)


def _table_html(df, *, floatfmt="{:.3f}", cls="data") -> str:
    cols = list(df.columns)
    out = [f'<table class="{cls}"><thead><tr>']
    out += [f"<th>{html.escape(str(c))}</th>" for c in cols]
    out.append("</tr></thead><tbody>")
    for _, r in df.iterrows():
        out.append("<tr>")
        for c in cols:
            v = r[c]
            if isinstance(v, (float, np.floating)):
                s = "" if not np.isfinite(v) else floatfmt.format(v)
            elif v is None or (isinstance(v, str) and v == ""):
                s = ""
            else:
                s = str(v)
            out.append(f"<td>{html.escape(s)}</td>")
        out.append("</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _kv_html(d: dict) -> str:
    rows = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(_short(v))}</td></tr>"
                   for k, v in d.items())
    return f'<table class="kv">{rows}</table>'


def _short(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (dict, list)):
        return json.dumps(v, sort_keys=True, default=str)
    return str(v)


def _img_html(fig, caption: str, dpi: float = 100.0) -> str:
    from .viz._figure import figure_png_bytes

    data = base64.b64encode(figure_png_bytes(fig, dpi=dpi)).decode("ascii")
    return (f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def _png_file_html(path: Path, caption: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


_CSS = """
body{font-family:-apple-system,'Segoe UI',Helvetica,Arial,sans-serif;margin:24px auto;
max-width:1180px;color:#222;background:#fff;line-height:1.4}
h1{font-size:1.6em;border-bottom:2px solid #0072B2;padding-bottom:4px}
h2{font-size:1.25em;margin-top:1.6em;color:#0b4f80}h3{font-size:1.05em}
table{border-collapse:collapse;margin:8px 0 16px 0;font-size:0.85em}
th,td{border:1px solid #ccc;padding:3px 8px;text-align:left;vertical-align:top}
thead th{background:#eef4f9}table.kv th{background:#f6f6f6;font-weight:600}
td{font-variant-numeric:tabular-nums}
figure{display:inline-block;margin:8px;vertical-align:top}figure img{max-width:100%;
border:1px solid #ddd}figcaption{font-size:0.8em;color:#555;text-align:center}
.meta{color:#666;font-size:0.85em}.station{border-top:1px solid #ddd;margin-top:18px}
"""


# -- figures of a run ---------------------------------------------------------------------------
def _truth_and_means(acc):
    if acc is None or not {"x_m", "dx_m"} <= set(acc.columns):
        return None, {}
    ok = acc.dropna(subset=["x_m", "dx_m"])
    if not len(ok):
        return None, {}
    truth = (float(ok["x_m"].iloc[0] - ok["dx_m"].iloc[0]),
             float(ok["y_m"].iloc[0] - ok["dy_m"].iloc[0]))
    means = {str(k): (float(r["x_m"]), float(r["y_m"])) for k, r in ok.iterrows()}
    return truth, means


def _fixes_by_sol(df):
    if df is None:
        return None
    if "sol" not in df.columns:
        return {"fixes": df}
    return {str(k): g for k, g in df.groupby("sol")}


def _station_map_extent(mask, margin_m=60.0):
    x, y = mask.observer[:2]
    return (x - margin_m, y - margin_m, x + margin_m, y + margin_m)


def _run_figures(info):
    """Yield (section, station_id, name, caption, Figure) for everything the run allows."""
    from .viz.mapfig import map_figure
    from .viz.signals import signal_figures
    from .viz.skyplot import skyplot

    masks = info["masks"]
    if info["dsm"] is not None:
        fig = map_figure(info["dsm"], stations=masks or None, masks=masks or None,
                         score=info["score"], title="DSM, stations and visible ranges")
        yield "overview", "", "map", "DSM hillshade, stations and visible ranges", fig
    sids = [m.station_id for m in masks]
    extra = sorted({s for k in _GNSS_KINDS for s in info[k]} - set(sids))
    by_id = {m.station_id: m for m in masks}
    for sid in sids + extra:
        m = by_id.get(sid)
        tracks = info["tracks"].get(sid, info["tracks"].get("") if len(masks) == 1 else None)
        classes = info["classes"].get(sid)
        if m is not None or tracks is not None:
            fig = skyplot(m, tracks, classes=classes, title=f"Sky plot {sid}")
            yield "station", sid, f"skyplot_{sid}", f"Sky plot of {sid}", fig
        acc = info["accuracy"].get(sid)
        fixes = _fixes_by_sol(info["fixes"].get(sid))
        truth, means = _truth_and_means(acc)
        if info["dsm"] is not None and m is not None and (fixes or truth is not None):
            fig = map_figure(info["dsm"], stations=[m], fixes=fixes, means=means or None,
                             truth=truth, score=info["score"], masks=[m],
                             extent=_station_map_extent(m), title=f"Fixes at {sid}")
            yield "station", sid, f"map_{sid}", f"Fixes, session means and errors at {sid}", fig
        obs = info["signals"].get(sid)
        if obs is not None:
            for name, fig in signal_figures(obs, classes).items():
                yield "station", sid, f"signals_{name}_{sid}", f"{name.replace('_', ' ')} ({sid})", fig


def write_run_figures(run_dir, *, overwrite: bool = False, scene: bool = True,
                      screenshot: bool | None = None) -> dict:
    """Write the run's figures as PNG + SVG into ``<run_dir>/figures/``.

    Parameters
    ----------
    run_dir : path-like
    overwrite : bool
        Replace figures of an earlier call.
    scene : bool
        Also write a 3D scene (``scene3d_<sid>.vtm``) of the first station with
        satellite tracks (else the first station), rays coloured LOS / NLOS.
    screenshot : bool, optional
        Render the scene to ``scene3d_<sid>.png``; default: when off-screen
        rendering works here (:func:`gisvis.viz.scene3d.rendering_available`).

    Returns
    -------
    dict of str -> list of pathlib.Path
        Figure name -> files written.
    """
    info = scan_run(run_dir)
    out_dir = Path(run_dir) / "figures"
    out_dir.mkdir(exist_ok=True)
    from .viz._figure import save_figure

    written = {}
    for _, _, name, _, fig in _run_figures(info):
        written[name] = save_figure(fig, out_dir / name, overwrite=overwrite)
        fig.clear()
    if scene and info["dsm"] is not None and info["masks"]:
        from .viz.scene3d import rendering_available, scene3d

        m = next((q for q in info["masks"] if q.station_id in info["tracks"]), info["masks"][0])
        tracks = info["tracks"].get(m.station_id)
        classes = info["classes"].get(m.station_id)
        los = None
        if tracks is not None and classes is not None and "sky_visible" in classes.columns:
            los = dict(zip(classes["sv"].astype(str), classes["sky_visible"].astype(bool)))
        vtm = out_dir / f"scene3d_{m.station_id}.vtm"
        png = out_dir / f"scene3d_{m.station_id}.png"
        if screenshot is None:
            screenshot = rendering_available()
        scene3d(info["dsm"], m, sv_dirs=tracks, los=los, scene_file=vtm,
                screenshot=png if screenshot else None, overwrite=overwrite)
        written[f"scene3d_{m.station_id}"] = [vtm] + ([png] if screenshot else [])
    return written


#: The demo's name for :func:`write_run_figures`.
write_demo_figures = write_run_figures


# -- the report ----------------------------------------------------------------------------------
def _provenance_html(info) -> str:
    parts = []
    for name, recs in info["provenance"].items():
        for i, r in enumerate(recs):
            parts.append(f"<h3>{html.escape(name)} — record {i + 1}</h3>")
            parts.append(_kv_html({"software": r.get("software", "")}))
            if r.get("params"):
                parts.append(_kv_html(r["params"]))
            if r.get("inputs"):
                import pandas as pd
                parts.append(_table_html(pd.DataFrame(r["inputs"])))
    return "".join(parts)


def _summary_html(info) -> str:
    import pandas as pd

    s = info["summary"]
    parts = []
    if s:
        if s.get("inputs"):
            parts.append("<h3>Inputs</h3>" + _kv_html({k: Path(v).name if isinstance(v, str)
                                                      else v for k, v in s["inputs"].items()}))
        if s.get("outputs"):
            parts.append("<h3>Outputs</h3>" + _kv_html({k: Path(v).name if isinstance(v, str)
                                                       else v for k, v in s["outputs"].items()}))
        if s.get("stations"):
            parts.append("<h3>Stations</h3>" + _table_html(pd.DataFrame(s["stations"])))
        rest = {k: v for k, v in s.items() if k not in ("inputs", "outputs", "stations")}
        if rest:
            parts.append("<h3>Other</h3>" + _kv_html(rest))
    for sess in info["sessions"]:
        parts.append(f"<h3>Session {html.escape(sess['file'])}</h3>"
                     + _kv_html({k: v for k, v in sess.items() if k != "file"}))
    if not parts and info["masks"]:
        rows = [{"station_id": m.station_id, "x_m": m.observer[0], "y_m": m.observer[1],
                 "z_m": m.observer[2], "svf": m.sky_view_factor()} for m in info["masks"]]
        parts.append("<h3>Stations</h3>" + _table_html(pd.DataFrame(rows)))
    return "".join(parts)


def _classes_html(sid, classes) -> str:
    from .gnss.classify import final_table

    parts = []
    if {"sv", "final"} <= set(classes.columns):
        ft = final_table(classes)
        parts.append(f"<h3>Final visible satellites — {html.escape(sid)}</h3>")
        parts.append(_table_html(ft, cls="data final"))
    cols = [c for c in ("sv", "sky_visible", "signal_visible", "signal_reason", "el_deg",
                        "prc_std_mps", "cn0_std_dbhz", "category", "candidate_corr", "final",
                        "final_reason") if c in classes.columns]
    parts.append(f"<h3>Per-satellite classification — {html.escape(sid)}</h3>")
    parts.append(_table_html(classes[cols], cls="data classes"))
    return "".join(parts)


def build_report(run_dir, output=None, *, overwrite: bool = False, title: str | None = None,
                 dpi: float = 90.0) -> Path:
    """Write the self-contained HTML report of a run folder.

    Parameters
    ----------
    run_dir : path-like
        A run folder (``gisvis demo`` output or a later stage's).
    output : path-like, optional
        The HTML file; default ``<run_dir>/report.html``.
    overwrite : bool
        Replace an existing report.
    title : str, optional
    dpi : float
        Resolution of the embedded PNGs.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    InputFormatError
        ``run_dir`` is missing or holds nothing a report can show.
    OutputExistsError
        ``output`` exists and ``overwrite`` is False.
    """
    import pandas as pd

    from . import __version__

    run = Path(run_dir)
    output = Path(output) if output is not None else run / "report.html"
    check_output(output, overwrite)
    info = scan_run(run)
    if (info["dsm"] is None and not info["masks"] and info["summary"] is None
            and not any(info[k] for k in _GNSS_KINDS)):
        raise InputFormatError(f"{run}: nothing to report (no DSM, sky masks, summary or "
                               f"GNSS results)")
    title = title or f"gisvis report — {run.resolve().name}"
    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    body = [f"<h1>{html.escape(title)}</h1>",
            f'<p class="meta">gisvis {html.escape(__version__)} · {now} · run folder '
            f"<code>{html.escape(run.resolve().name)}</code></p>"]
    summ = _summary_html(info)
    if summ:
        body.append("<h2>Inputs and parameters</h2>" + summ)
    prov = _provenance_html(info)
    if prov:
        body.append("<h2>Provenance</h2>" + prov)
    figs = list(_run_figures(info))
    over = [f for f in figs if f[0] == "overview"]
    if over:
        body.append("<h2>Overview</h2>")
        for _, _, _, cap, fig in over:
            body.append(_img_html(fig, cap, dpi))
            fig.clear()
    sids = []
    for _, sid, *_ in figs:
        if sid and sid not in sids:
            sids.append(sid)
    for k in ("classes", "accuracy"):
        sids += [s for s in info[k] if s not in sids]
    if sids:
        body.append("<h2>Stations</h2>")
    for sid in sids:
        body.append(f'<div class="station" id="st-{html.escape(sid)}">'
                    f"<h2>Station {html.escape(sid)}</h2>")
        for _, s, _, cap, fig in figs:
            if s == sid:
                body.append(_img_html(fig, cap, dpi))
                fig.clear()
        if sid in info["classes"]:
            body.append(_classes_html(sid, info["classes"][sid]))
        if sid in info["accuracy"]:
            body.append(f"<h3>Accuracy — {html.escape(sid)} (m)</h3>")
            body.append(_table_html(accuracy_table(info["accuracy"][sid]), cls="data accuracy"))
        body.append("</div>")
    fig_dir = run / "figures"
    extra = [p for p in sorted(fig_dir.glob("scene3d_*.png"))] if fig_dir.is_dir() else []
    if extra:
        body.append("<h2>3D scenes</h2>")
        body += [_png_file_html(p, p.stem.replace("_", " ")) for p in extra]
    del pd
    doc = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
           f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>"
           + "\n".join(body) + "</body></html>\n")
    with atomic_output(output, overwrite) as tmp:
        tmp.write_text(doc, encoding="utf-8")
    return output
