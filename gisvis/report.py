"""Self-contained HTML report of a gisvis run folder, and the run's figures (layer 10, review).

It reads what the pipelines, batches and the demo wrote and draws it with :mod:`gisvis.viz`;
it computes nothing new.

:func:`build_report` reads what a run folder holds and writes one HTML file
with everything inline (CSS, figures as base64 PNG; no external links):

* inputs, outputs and parameters -- ``demo_summary.json`` and the provenance
  records of each GeoPackage (:func:`gisvis.skymask.read_gpkg_provenance`);
* a map of the DSM (``*dsm*.tif``, else the first GeoTIFF) with the stations
  and their visible ranges;
* a sky plot per station (sky masks of the ``*.gpkg`` files that are not
  positioning sessions);
* per positioning session (below): the sky plot of the session's sky mask
  with the satellite tracks coloured by their final class, the map of the
  fixes, session means, truth, error vectors and the shadow-matching score
  surface, the signal figures (paper Figs. 7-10), the final visible
  satellites (layout of the paper's Tables 17, 19, 21), the per-satellite
  classification and the accuracy table (Tables 18, 20, 22: X, Y, ΔX, ΔY,
  ΔD and the rate of improvement);
* any ``figures/scene3d_*.png`` (3D screenshots).

Positioning sessions are the outputs of :func:`gisvis.pipelines.position.run_position`
(``gisvis position``) in the folder or its direct subfolders: an ``OUT.json``
with ``"format": "gisvis-position"`` and the ``OUT.gpkg`` it names
(:mod:`gisvis.pipelines.position_layers`).  What is read from them:

=========================  =======================================================
``OUT.json``               ``station_id``, ``solutions``, ``classification``
``OUT.gpkg`` layers        ``sv_classes`` (per-satellite classes),
                           ``classification`` (Tables 17/19/21), ``accuracy``
                           (Tables 18/20/22), ``fixes`` (per epoch, by
                           ``solution``), ``means``, ``truth``, ``satellites``
                           (tracks; ``map_az_deg`` is drawn, the grid azimuth
                           of the sky mask), the sky-mask layers
``*score*.tif`` beside it  shadow-matching score surface
                           (:meth:`gisvis.shadow.ShadowMatchResult.write_geotiff`)
``*observables*.csv`` /    per-epoch observables
``.parquet`` beside it     (:func:`gisvis.gnss.observables.write_observables`) for
                           the signal figures
=========================  =======================================================

A session is named after its file stem, or its folder when the stem is
``position`` (``<run>/high_rise/position.json`` -> ``high_rise``).  A
``demo_summary.json`` session entry with the same name adds the shadow-matching
and hybrid rows of the accuracy table.

:func:`write_run_figures` writes the same figures as PNG + SVG into
``<run>/figures/`` (plus a 3D scene of one station), for QGIS/print use;
``build_report(..., figures=written)`` embeds those PNGs instead of drawing
the figures again.
"""

from __future__ import annotations

import base64
import html
import json
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from gisvis.errors import InputFormatError, ParameterError
from gisvis.provenance import atomic_output, check_output

__all__ = ["build_report", "write_run_figures", "scan_run",
           "read_session_outputs", "accuracy_table", "SOLUTION_LABELS", "SESSION_LAYERS"]

#: Solution name -> row label of the accuracy table.
SOLUTION_LABELS = {"truth": "Truth", "wls_all": "WLS", "selected": "SM technique",
                   "sm": "SM technique", "shadow": "Shadow matching", "hybrid": "Hybrid"}

#: Layers of a position GeoPackage the report reads.
SESSION_LAYERS = ("sv_classes", "classification", "accuracy", "fixes", "means", "truth",
                  "satellites")


# -- discovering a run -------------------------------------------------------------------------
def _files(run: Path, pattern: str):
    out = [p for p in run.glob(pattern) if not p.name.startswith(".")]
    for sub in sorted(q for q in run.iterdir() if q.is_dir() and not q.name.startswith(".")):
        out += [p for p in sub.glob(pattern) if not p.name.startswith(".")]
    return sorted(out)


def _position_json(p: Path):
    try:
        rec = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or rec.get("format") != "gisvis-position":
        return None
    return rec


def read_session_outputs(json_path) -> dict:
    """Read one positioning session (``OUT.json`` + the files beside it).

    Parameters
    ----------
    json_path : path-like
        The ``OUT.json`` summary written by
        :func:`gisvis.pipelines.position_layers.write_position_outputs`.

    Returns
    -------
    dict
        ``name`` (file stem, or the folder name for ``position.json``),
        ``dir``, ``json`` (path), ``meta`` (the summary), ``station_id``,
        ``gpkg`` (path), ``layers`` ({layer: DataFrame} for
        :data:`SESSION_LAYERS` present), ``mask`` (the session's SkyMask or
        None), ``score`` and ``observables`` (paths or None).

    Raises
    ------
    InputFormatError
        Not a position summary, or its GeoPackage is missing or unreadable.
    """
    import pyogrio

    from gisvis.skymask import read_skymasks

    jp = Path(json_path)
    meta = _position_json(jp)
    if meta is None:
        raise InputFormatError(f"{jp}: not a gisvis-position summary")
    d = jp.parent
    gpkg = d / meta.get("outputs", {}).get("gpkg", jp.with_suffix(".gpkg").name)
    if not gpkg.is_file():
        raise InputFormatError(f"{jp}: its GeoPackage {gpkg.name} is missing")
    try:
        present = {str(n) for n, _ in pyogrio.list_layers(gpkg)}
    except Exception as exc:
        raise InputFormatError(f"{gpkg}: not a readable GeoPackage ({exc})") from None
    layers = {}
    for name in SESSION_LAYERS:
        if name in present:
            layers[name] = pyogrio.read_dataframe(gpkg, layer=name)
    try:
        masks = read_skymasks(gpkg)
    except InputFormatError:
        masks = []
    name = d.name if jp.stem == "position" else jp.stem
    tifs = sorted(p for p in d.glob("*score*.tif") if ".partial" not in p.name)
    obs = sorted(p for ext in ("csv", "csv.gz", "parquet") for p in d.glob(f"*observables*.{ext}"))
    return {"name": name, "dir": d, "json": jp, "meta": meta,
            "station_id": str(meta.get("station_id", name)), "gpkg": gpkg, "layers": layers,
            "mask": masks[0] if masks else None, "score": tifs[0] if tifs else None,
            "observables": obs[0] if obs else None}


def scan_run(run_dir, *, summary: dict | None = None) -> dict:
    """What a run folder holds (see the module docstring for the names).

    Parameters
    ----------
    run_dir : path-like
    summary : dict, optional
        The run summary to use instead of the folder's ``demo_summary.json``
        (the demo reports before it writes its summary, which comes last).

    Returns
    -------
    dict
        ``summary`` (dict or None), ``dsm``, ``score`` (top-level score surface)
        (paths or None), ``gpkgs`` (paths), ``masks`` (station SkyMasks of the
        GeoPackages that are not sessions), ``provenance`` ({gpkg: [records]}),
        ``sessions`` (list of :func:`read_session_outputs` dicts).
    """
    from gisvis.skymask import read_gpkg_provenance, read_skymasks

    run = Path(run_dir)
    if not run.is_dir():
        raise InputFormatError(f"{run}: no such run folder")
    info = {"run_dir": run, "summary": None, "sessions": []}
    s = run / "demo_summary.json"
    if summary is not None:
        info["summary"] = summary
    elif s.is_file():
        info["summary"] = json.loads(s.read_text())
    session_gpkgs = set()
    for p in _files(run, "*.json"):
        if _position_json(p) is None:
            continue
        sess = read_session_outputs(p)
        info["sessions"].append(sess)
        session_gpkgs.add(sess["gpkg"].resolve())
    order = list((info["summary"] or {}).get("sessions") or [])
    if isinstance((info["summary"] or {}).get("sessions"), dict):
        # the summary's order (the demo's: open field to tall buildings), then by name
        rank = {n: i for i, n in enumerate(order)}
        info["sessions"].sort(key=lambda q: (rank.get(q["name"], len(rank)), q["name"]))
    tifs = [p for p in run.glob("*.tif") if ".partial" not in p.name and not p.name.startswith(".")]
    if not tifs:
        tifs = [p for p in _files(run, "*.tif") if ".partial" not in p.name]
    score = sorted(p for p in tifs if "score" in p.stem.lower())
    dsm = sorted(p for p in tifs if "dsm" in p.stem.lower()) or sorted(p for p in tifs
                                                                      if p not in score)
    info["dsm"] = dsm[0] if dsm else None
    info["score"] = score[0] if score and score[0].parent == run else None
    info["gpkgs"] = _files(run, "*.gpkg")
    info["masks"], info["provenance"] = [], {}
    for g in info["gpkgs"]:
        rel = str(g.relative_to(run))
        info["provenance"][rel] = read_gpkg_provenance(g)
        if g.resolve() in session_gpkgs:
            continue
        try:
            info["masks"] += read_skymasks(g)
        except InputFormatError:
            pass  # a GeoPackage of other layers
    return info


# -- tables ---------------------------------------------------------------------------------
def accuracy_table(acc, *, truth_label: str = "Truth", extra=None):
    """Accuracy in the layout of the paper's Tables 18, 20, 22.

    Parameters
    ----------
    acc : pandas.DataFrame
        The ``accuracy`` layer of a position GeoPackage (column ``solution``,
        rows ``truth, wls_all, selected``; ``rate_pct``) or a
        :func:`gisvis.gnss.accuracy.accuracy_report` table (index: solution;
        ``rate_of_improvement_pct``).  Without a ``truth`` row the truth is
        recovered from the first solution's ``x_m - dx_m``.
    truth_label : str
    extra : dict name -> dict, optional
        More rows (e.g. ``"shadow"``) with ``x_m, y_m, dx_m, dy_m, dd_m``.

    Returns
    -------
    pandas.DataFrame
        Rows truth, then each solution; columns ``X, Y, ΔX, ΔY, ΔD, Rate of
        improvement`` (the rate as text, e.g. ``"356%"``).
    """
    import pandas as pd

    if "solution" in acc.columns:
        acc = acc.set_index(acc["solution"].astype(str)).drop(columns="solution")
    need = {"x_m", "y_m", "dx_m", "dy_m", "dd_m"}
    if not need <= set(acc.columns):
        raise ParameterError(f"accuracy table lacks columns {sorted(need - set(acc.columns))}")
    rate_col = "rate_of_improvement_pct" if "rate_of_improvement_pct" in acc.columns else "rate_pct"
    rows = []
    if "truth" in acc.index:
        t = acc.loc["truth"]
        tx, ty = float(t["x_m"]), float(t["y_m"])
        acc = acc.drop(index="truth")
    else:
        ok = acc.dropna(subset=["x_m", "dx_m"])
        tx = ty = None
        if len(ok):
            tx = float(ok["x_m"].iloc[0] - ok["dx_m"].iloc[0])
            ty = float(ok["y_m"].iloc[0] - ok["dy_m"].iloc[0])
    if tx is not None:
        rows.append({"": truth_label, "X": tx, "Y": ty, "ΔX": np.nan, "ΔY": np.nan,
                     "ΔD": np.nan, "Rate of improvement": ""})
    for name, r in acc.iterrows():
        rate = r.get(rate_col, np.nan)
        rate = float(rate) if rate is not None and not pd.isna(rate) else np.nan
        rows.append({"": SOLUTION_LABELS.get(str(name), str(name)), "X": r["x_m"], "Y": r["y_m"],
                     "ΔX": r["dx_m"], "ΔY": r["dy_m"], "ΔD": r["dd_m"],
                     "Rate of improvement": f"{rate:.0f}%" if np.isfinite(rate) else ""})
    for name, r in (extra or {}).items():
        if not r or "x_m" not in r:
            continue
        dx = r.get("dx_m", r["x_m"] - tx if tx is not None else np.nan)
        dy = r.get("dy_m", r["y_m"] - ty if ty is not None else np.nan)
        rows.append({"": SOLUTION_LABELS.get(str(name), str(name)), "X": r["x_m"], "Y": r["y_m"],
                     "ΔX": dx, "ΔY": dy, "ΔD": r.get("dd_m", float(np.hypot(dx, dy))),
                     "Rate of improvement": ""})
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
    from gisvis.viz.figure import figure_png_bytes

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
def _session_tracks(sess):
    """Tracks of the satellites layer in the sky mask's azimuth frame (grid north)."""
    sat = sess["layers"].get("satellites")
    if sat is None or not len(sat):
        return None
    import pandas as pd

    az = sat["map_az_deg"] if "map_az_deg" in sat.columns else sat["az_deg"]
    return pd.DataFrame({"sv": sat["sv"].astype(str), "gps_time_ns": sat["gps_time_ns"],
                         "az_deg": az.astype(float), "el_deg": sat["el_deg"].astype(float)})


def _session_truth(sess):
    t = sess["layers"].get("truth")
    if t is not None and len(t):
        return float(t["x_m"].iloc[0]), float(t["y_m"].iloc[0])
    tr = sess["meta"].get("truth")
    if tr:
        return float(tr["x_m"]), float(tr["y_m"])
    return None


def _summary_session(info, sess):
    """This session's entry of ``demo_summary.json`` (matched by name), or {}."""
    s = (info.get("summary") or {}).get("sessions") or {}
    e = s.get(sess["name"]) if isinstance(s, dict) else None
    return e or {}


def _score_position(path):
    """The shadow-matching position stored in a score GeoTIFF's tags, or None."""
    import rasterio

    try:
        with rasterio.open(path) as src:
            tags = src.tags()
        return float(tags["x_m"]), float(tags["y_m"])
    except (KeyError, ValueError, rasterio.errors.RasterioIOError):
        return None


def _session_extra(info, sess):
    """Shadow-matching and hybrid positions (for the map and the accuracy table).

    The shadow position comes from the score GeoTIFF's tags (else the run
    summary), the hybrid one from the run summary.
    """
    e = _summary_session(info, sess).get("shadow") or {}
    out = {}
    if "x_m" in e:
        out["shadow"] = e
    elif sess["score"] is not None:
        xy = _score_position(sess["score"])
        if xy is not None:
            out["shadow"] = {"x_m": xy[0], "y_m": xy[1]}
    h = e.get("hybrid") or {}
    if "x_m" in h:
        out["hybrid"] = h
    return out


def _session_obs(sess):
    """Per-epoch observables (rows with satellite states) for the signal figures, or None."""
    if sess["observables"] is None:
        return None
    from gisvis.gnss.observables import read_observables

    obs = read_observables(sess["observables"])
    if "eph_ok" in obs.columns:
        obs = obs[obs["eph_ok"].fillna(False).astype(bool)]
    need = {"gps_time_ns", "sv", "cn0_dbhz", "el_deg"}
    if not need <= set(obs.columns) or not len(obs):
        return None
    return obs.reset_index(drop=True)


def _session_chars(sess):
    """sv_classes -> what the signal figures take (``final``, ``prc_std_mps``)."""
    c = sess["layers"].get("sv_classes")
    if c is None or "final_class" not in c.columns:
        return None
    if (c["final_class"].astype(str) == "").all():  # no DSM: the signal classes
        return c.assign(final=np.where(c["sig_class"] == "visible", "selected", "excluded"))
    return c.assign(final=c["final_class"].astype(str))


def _station_map_extent(xy, margin_m=60.0):
    x, y = xy
    return (x - margin_m, y - margin_m, x + margin_m, y + margin_m)


def _run_figures(info):
    """Yield (section, key, name, caption, draw) for everything the run allows.

    ``section`` is ``"overview"``, ``"station"`` (key: station id) or
    ``"session"`` (key: session name); ``draw()`` makes the Figure (or a dict
    of them for the signal figures, expanded here).
    """
    from gisvis.viz.mapfig import map_figure
    from gisvis.viz.signals import signal_figures
    from gisvis.viz.skyplot import skyplot

    masks = info["masks"]
    sessions = info["sessions"]
    with_session = {s["station_id"] for s in sessions}
    if info["dsm"] is not None and (masks or sessions):
        stations = masks or [(s["station_id"], s["meta"]["station"]["x_m"],
                              s["meta"]["station"]["y_m"]) for s in sessions]
        yield ("overview", "", "map", "DSM hillshade, stations and visible ranges",
               lambda: map_figure(info["dsm"], stations=stations, masks=masks or None,
                                  score=info["score"], title="DSM, stations and visible ranges"))
    for m in masks:
        if m.station_id in with_session:
            continue  # drawn with the session's tracks below
        yield ("station", m.station_id, f"skyplot_{m.station_id}", f"Sky plot of {m.station_id}",
               lambda m=m: skyplot(m, title=f"Sky plot {m.station_id}"))
    by_id = {m.station_id: m for m in masks}
    for sess in sessions:
        name, sid = sess["name"], sess["station_id"]
        mask = sess["mask"] if sess["mask"] is not None else by_id.get(sid)
        tracks = _session_tracks(sess)
        classes = sess["layers"].get("sv_classes")
        if mask is not None or tracks is not None:
            yield ("session", name, f"skyplot_{name}",
                   f"Sky plot of {sid} ({name}): tracks by final class",
                   lambda mask=mask, tracks=tracks, classes=classes, sid=sid, name=name:
                   skyplot(mask, tracks, classes=classes if tracks is not None else None,
                           title=f"Sky plot {sid} — {name}"))
        if info["dsm"] is not None:
            yield ("session", name, f"map_{name}",
                   f"Fixes, session means, truth, error vectors and score surface ({name})",
                   lambda sess=sess, mask=mask: _session_map(info, sess, mask, map_figure))
        obs = sess["observables"]
        if obs is not None:
            # the signal figures come as a group: drawn once, one entry each
            yield ("session", name, f"signals_{name}", f"Signal characteristics ({name})",
                   lambda sess=sess: _signals_or_none(sess, signal_figures))


def _signals_or_none(sess, signal_figures):
    obs = _session_obs(sess)
    return None if obs is None else signal_figures(obs, _session_chars(sess))


def _session_map(info, sess, mask, map_figure):
    fx = sess["layers"].get("fixes")
    fixes = None
    if fx is not None and len(fx):
        col = "solution" if "solution" in fx.columns else "sol"
        fixes = {str(k): g[["x_m", "y_m"]] for k, g in fx.groupby(fx[col].astype(str), sort=False)}
    means = {}
    mn = sess["layers"].get("means")
    if mn is not None:
        col = "solution" if "solution" in mn.columns else "sol"
        means = {str(r[col]): (float(r["x_m"]), float(r["y_m"])) for _, r in mn.iterrows()}
    for k, e in _session_extra(info, sess).items():
        means[k] = (float(e["x_m"]), float(e["y_m"]))
    truth = _session_truth(sess)
    st = sess["meta"].get("station") or {}
    centre = truth or (st.get("x_m"), st.get("y_m"))
    stations = [mask] if mask is not None else [(sess["station_id"], st["x_m"], st["y_m"])]
    return map_figure(info["dsm"], stations=stations, fixes=fixes, means=means or None,
                      truth=truth, score=sess["score"], masks=[mask] if mask is not None else None,
                      extent=_station_map_extent(centre), score_label="shadow-matching score",
                      title=f"Fixes at {sess['station_id']} — {sess['name']}")


def _expand(figs):
    """Expand the signal-figure groups: yield (section, key, name, caption, Figure)."""
    for section, key, name, cap, draw in figs:
        fig = draw()
        if fig is None:
            continue
        if isinstance(fig, dict):
            sess = name[len("signals_"):]
            for sub, f in fig.items():
                yield (section, key, f"signals_{sub}_{sess}",
                       f"{sub.replace('_', ' ')} ({sess})", f)
        else:
            yield section, key, name, cap, fig


def write_run_figures(run_dir, *, overwrite: bool = False, scene: bool = True,
                      screenshot: bool | None = None, dpi: float = 120.0,
                      summary: dict | None = None) -> dict:
    """Write the run's figures as PNG + SVG into ``<run_dir>/figures/``.

    Parameters
    ----------
    run_dir : path-like
    overwrite : bool
        Replace figures of an earlier call.
    scene : bool
        Also write a 3D scene (``scene3d_<sid>.vtm``) of the first session's
        sky mask with its satellites (else the first station), rays coloured
        LOS (final class selected) / NLOS.
    screenshot : bool, optional
        Render the scene to ``scene3d_<sid>.png``; default: when off-screen
        rendering works here (:func:`gisvis.viz.scene3d.rendering_available`).
    dpi : float
        Resolution of the PNGs.
    summary : dict, optional
        See :func:`scan_run`.  CLI: none (``gisvis report`` scans RUN_DIR).

    Returns
    -------
    dict of str -> list of pathlib.Path
        Figure name -> files written.
    """
    info = scan_run(run_dir, summary=summary)
    out_dir = Path(run_dir) / "figures"
    out_dir.mkdir(exist_ok=True)
    from gisvis.viz.figure import save_figure

    written = {}
    for _, _, name, _, fig in _expand(_run_figures(info)):
        written[name] = save_figure(fig, out_dir / name, overwrite=overwrite, dpi=dpi)
        fig.clear()
    if scene and info["dsm"] is not None and (info["masks"] or info["sessions"]):
        from gisvis.viz.scene3d import rendering_available, scene3d

        sess = next((s for s in info["sessions"] if s["mask"] is not None), None)
        tracks = los = None
        if sess is not None:
            m = sess["mask"]
            t = _session_tracks(sess)
            if t is not None:
                tracks = t.sort_values("gps_time_ns").groupby("sv", sort=True).tail(1)
                c = sess["layers"].get("sv_classes")
                if c is not None and "final_class" in c.columns:
                    los = {str(a): b == "selected" for a, b in zip(c["sv"], c["final_class"])}
                    tracks = tracks[tracks["sv"].isin(list(los))]
            sid = m.station_id
        else:
            m = info["masks"][0]
            sid = m.station_id
        vtm = out_dir / f"scene3d_{sid}.vtm"
        png = out_dir / f"scene3d_{sid}.png"
        if screenshot is None:
            screenshot = rendering_available()
        scene3d(info["dsm"], m, sv_dirs=tracks, los=los, scene_file=vtm,
                screenshot=png if screenshot else None, overwrite=overwrite)
        written[f"scene3d_{sid}"] = [vtm] + ([png] if screenshot else [])
    return written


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


def _rel(v, run):
    if not isinstance(v, str):
        return v
    try:
        return str(Path(v).resolve().relative_to(Path(run).resolve()))
    except ValueError:
        return Path(v).name


def _sessions_overview(sessions) -> str:
    """One row per demo session: ΔD, errors and the rate of improvement."""
    import pandas as pd

    rows = []
    for env, e in sessions.items():
        sol = e.get("solutions") or {}
        w, s = sol.get("wls_all") or {}, sol.get("selected") or {}
        sh = e.get("shadow") or {}
        rows.append({"session": env, "station": e.get("station_id", ""),
                     "ΔD WLS (m)": w.get("dd_m", np.nan), "ΔD SM (m)": s.get("dd_m", np.nan),
                     "Rate of improvement": (f"{e['rate_of_improvement_pct']:.0f}%"
                                             if e.get("rate_of_improvement_pct") is not None
                                             else ""),
                     "median 2D WLS (m)": w.get("err_2d_median_m", np.nan),
                     "p95 2D WLS (m)": w.get("err_2d_p95_m", np.nan),
                     "median 2D SM (m)": s.get("err_2d_median_m", np.nan),
                     "p95 2D SM (m)": s.get("err_2d_p95_m", np.nan),
                     "ΔD shadow (m)": sh.get("dd_m", np.nan),
                     "ΔD hybrid (m)": (sh.get("hybrid") or {}).get("dd_m", np.nan)})
    return _table_html(pd.DataFrame(rows), cls="data sessions")


def _summary_html(info) -> str:
    import pandas as pd

    s = info["summary"]
    run = info["run_dir"]
    parts = []
    if s:
        if s.get("inputs"):
            parts.append("<h3>Inputs</h3>" + _kv_html({k: Path(v).name if isinstance(v, str)
                                                      else v for k, v in s["inputs"].items()}))
        if s.get("outputs"):
            parts.append("<h3>Outputs</h3>" + _kv_html({k: _rel(v, run)
                                                       for k, v in s["outputs"].items()}))
        if s.get("params"):
            parts.append("<h3>Parameters</h3>" + _kv_html(s["params"]))
        if s.get("stations"):
            parts.append("<h3>Stations</h3>" + _table_html(pd.DataFrame(s["stations"])))
        if isinstance(s.get("sessions"), dict) and s["sessions"]:
            parts.append("<h3>Sessions</h3>" + _sessions_overview(s["sessions"]))
        rest = {k: v for k, v in s.items() if k not in ("inputs", "outputs", "stations", "params",
                                                        "sessions", "figures")}
        if rest:
            parts.append("<h3>Other</h3>" + _kv_html(rest))
    if not (s and s.get("stations")) and info["masks"]:
        rows = [{"station_id": m.station_id, "x_m": m.observer[0], "y_m": m.observer[1],
                 "z_m": m.observer[2], "svf": m.sky_view_factor()} for m in info["masks"]]
        parts.append("<h3>Stations</h3>" + _table_html(pd.DataFrame(rows)))
    return "".join(parts)


_CLASS_COLS = ("sv", "constellation", "el_deg", "prc_std_mps", "cn0_std_dbhz", "sky_class",
               "sig_class", "sig_reason", "category", "corr", "final_class", "final_reason")


def _classes_html(name, sess) -> str:
    parts = []
    ft = sess["layers"].get("classification")
    if ft is not None:
        ft = ft.fillna("")
        parts.append(f"<h3>Final visible satellites — {html.escape(name)} "
                     f"(layout of Tables 17, 19, 21)</h3>")
        parts.append(_table_html(ft, cls="data final"))
    c = sess["layers"].get("sv_classes")
    if c is not None:
        cols = [k for k in _CLASS_COLS if k in c.columns]
        parts.append(f"<h3>Per-satellite classification — {html.escape(name)}</h3>")
        parts.append(_table_html(c[cols], cls="data classes"))
    return "".join(parts)


def _embed(fig, name, cap, dpi, figures):
    """An embedded figure: the PNG written by write_run_figures, else drawn now."""
    paths = (figures or {}).get(name)
    png = next((Path(p) for p in paths or [] if str(p).endswith(".png")), None)
    if png is not None and png.is_file():
        return _png_file_html(png, cap)
    if fig is None:
        return ""
    f = fig()
    text = _img_html(f, cap, dpi)
    f.clear()
    return text


def build_report(run_dir, output=None, *, overwrite: bool = False, title: str | None = None,
                 dpi: float = 90.0, figures: dict | None = None,
                 summary: dict | None = None) -> Path:
    """Write the self-contained HTML report of a run folder.

    Parameters
    ----------
    run_dir : path-like
        A run folder (``gisvis demo`` output, ``gisvis position`` outputs...).
    output : path-like, optional
        The HTML file; default ``<run_dir>/report.html``.
    overwrite : bool
        Replace an existing report.
    title : str, optional
    dpi : float
        Resolution of the embedded PNGs.
    figures : dict name -> list of paths, optional
        :func:`write_run_figures` output of the same run: those PNGs are
        embedded instead of drawing the figures again.
    summary : dict, optional
        See :func:`scan_run`.  CLI: none (``gisvis report`` scans RUN_DIR).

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
    from gisvis import __version__

    run = Path(run_dir)
    output = Path(output) if output is not None else run / "report.html"
    check_output(output, overwrite)
    info = scan_run(run, summary=summary)
    if (info["dsm"] is None and not info["masks"] and info["summary"] is None
            and not info["sessions"]):
        raise InputFormatError(f"{run}: nothing to report (no DSM, sky masks, summary or "
                               f"positioning sessions)")
    title = title or f"gisvis report — {run.resolve().name}"
    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    body = [f"<h1>{html.escape(title)}</h1>",
            f'<p class="meta">gisvis {html.escape(__version__)} · {now} · run folder '
            f"<code>{html.escape(run.resolve().name)}</code></p>"]
    summ = _summary_html(info)
    if summ:
        body.append("<h2>Inputs and parameters</h2>" + summ)

    def entries():
        # (section, key, name, caption, draw) with the signal groups expanded lazily
        for section, key, name, cap, draw in _run_figures(info):
            if name.startswith("signals_") and figures:
                sess = name[len("signals_"):]
                have = sorted(k for k in figures if k.startswith("signals_")
                              and k.endswith("_" + sess))
                if have:
                    for k in have:
                        sub = k[len("signals_"):-len(sess) - 1]
                        yield section, key, k, f"{sub.replace('_', ' ')} ({sess})", None
                    continue
            if name.startswith("signals_"):
                for e in _expand([(section, key, name, cap, draw)]):
                    f = e[4]
                    yield e[0], e[1], e[2], e[3], (lambda f=f: f)
                continue
            yield section, key, name, cap, draw

    figs = list(entries())
    over = [f for f in figs if f[0] == "overview"]
    if over:
        body.append("<h2>Overview</h2>")
        body += [_embed(d, n, c, dpi, figures) for _, _, n, c, d in over]
    st = [f for f in figs if f[0] == "station"]
    if st:
        body.append("<h2>Stations</h2>")
        body += [_embed(d, n, c, dpi, figures) for _, _, n, c, d in st]
    if info["sessions"]:
        body.append("<h2>Positioning sessions</h2>")
    for sess in info["sessions"]:
        name = sess["name"]
        body.append(f'<div class="station" id="session-{html.escape(name)}">'
                    f"<h2>Session {html.escape(name)} — station "
                    f"{html.escape(sess['station_id'])}</h2>")
        body += [_embed(d, n, c, dpi, figures) for sec, k, n, c, d in figs
                 if sec == "session" and k == name]
        body.append(_classes_html(name, sess))
        acc = sess["layers"].get("accuracy")
        if acc is not None and len(acc) and acc["dd_m"].notna().any():
            body.append(f"<h3>Accuracy — {html.escape(name)} (m; layout of Tables 18, 20, 22)"
                        "</h3>")
            body.append(_table_html(accuracy_table(acc, extra=_session_extra(info, sess)),
                                    cls="data accuracy"))
        body.append("</div>")
    prov = _provenance_html(info)
    if prov:
        body.append("<h2>Provenance</h2>" + prov)
    fig_dir = run / "figures"
    extra = [p for p in sorted(fig_dir.glob("scene3d_*.png"))] if fig_dir.is_dir() else []
    if extra:
        body.append("<h2>3D scenes</h2>")
        body += [_png_file_html(p, p.stem.replace("_", " ")) for p in extra]
    doc = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
           f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>"
           + "\n".join(body) + "</body></html>\n")
    with atomic_output(output, overwrite) as tmp:
        tmp.write_text(doc, encoding="utf-8")
    return output
