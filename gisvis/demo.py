"""``gisvis demo``: run every pipeline stage on the bundled sample scene.

Stages, in order, each writing into ``out_dir``:

1. **DEM** -- ``sample_dem/campus.laz`` -> TIN -> 0.5 m DSM GeoTIFF
   (``campus_dsm.tif``, :func:`gisvis.dem.build.build_dem`).
2. **Horizons** -- sky masks of the sample stations (``skymasks.gpkg`` in
   EPSG:5186, ``skymasks.geojson`` in WGS 84,
   :func:`gisvis.batch.horizons.horizon_batch`).
3. **GNSS** -- for each shipped session (``sample_dem/sessions/<env>``, the
   four environments of :data:`gisvis.simulate.scenario.SCENARIOS`):
   :func:`gisvis.pipelines.position.run_position` with the DSM of stage 1, the
   phone's fix as the initial position and the session's truth (mean of
   ``truth.csv``) -> ``<env>/position.gpkg`` + ``.geojson`` + ``.json``; the
   observables table (:func:`gisvis.gnss.observables.write_observables`,
   ``<env>/observables.csv`` + ``.json``, for the signal figures); and grid
   shadow matching around the initial position -> ``<env>/shadow_score.tif``
   and the hybrid solution
   (:func:`gisvis.shadow.hybrid_match`).
4. **Review** -- QGIS styles (:func:`gisvis.viz.styles.style_outputs`), the
   figures as PNG + SVG in ``figures/`` (:func:`gisvis.report.write_run_figures`)
   and the self-contained ``report.html`` (:func:`gisvis.report.build_report`).
5. ``demo_summary.json`` (written last, atomically): inputs, outputs, the
   stations with their sky view factor, and per session the accuracy of
   each solution (ΔD, median / p95 2D error, rate of improvement) plus the
   shadow-matching position.

Every output is checked before any work starts: without ``overwrite`` an
existing output raises :class:`~gisvis.errors.OutputExistsError` and nothing
is touched.
"""

from __future__ import annotations

import json
import math
import sys
import time
import warnings
from pathlib import Path

from gisvis.errors import OutputExistsError
from gisvis.provenance import atomic_output

__all__ = ["run_demo", "demo_outputs", "SESSION_ENVIRONMENTS", "SHADOW_PARAMS"]

#: Environments of the shipped sessions, in report order (keys of ``SCENARIOS``).
SESSION_ENVIRONMENTS = ("open_field", "low_rise", "high_rise", "tall_buildings")

#: Shadow-matching options of the demo (a +-20 m grid at 1 m around the fix).
SHADOW_PARAMS = {"half_width_m": 20.0, "spacing_m": 1.0, "max_distance_m": 150.0,
                 "mask_deg": 15.0}

_DEM = {"res_m": 0.5, "method": "tin", "max_edge_m": 5.0}
# the demo's maps and QGIS project show glyphs, skylines and barrier points: every layer
_HORIZON = {"max_distance_m": 300.0, "step_deg": 1.0, "mode": "sector", "layers": "all"}


def demo_outputs(out_dir) -> dict:
    """Output name -> path of :func:`run_demo` (files and the ``figures`` folder).

    Session outputs are named ``<env>_position`` (the ``.gpkg``; its
    ``.geojson`` / ``.json`` siblings are ``<env>_position_geojson`` /
    ``<env>_position_json``), ``<env>_observables`` and ``<env>_shadow_score``.
    """
    out = Path(out_dir)
    paths = {"dsm": out / "campus_dsm.tif", "skymasks_gpkg": out / "skymasks.gpkg",
             "skymasks_geojson": out / "skymasks.geojson"}
    for env in SESSION_ENVIRONMENTS:
        d = out / env
        paths[f"{env}_position"] = d / "position.gpkg"
        paths[f"{env}_position_geojson"] = d / "position.geojson"
        paths[f"{env}_position_json"] = d / "position.json"
        paths[f"{env}_observables"] = d / "observables.csv"
        paths[f"{env}_observables_json"] = d / "observables.csv.json"
        paths[f"{env}_shadow_score"] = d / "shadow_score.tif"
    paths["figures"] = out / "figures"
    paths["report"] = out / "report.html"
    paths["summary"] = out / "demo_summary.json"
    return paths


class _Progress:
    """One line per stage on stderr (with its time), unless quiet."""

    def __init__(self, quiet):
        self.quiet = quiet
        self.t0 = time.perf_counter()
        self.timings = {}

    def stage(self, name, fn, *a, **kw):
        if not self.quiet:
            print(f"[demo] {name} ...", file=sys.stderr, flush=True)
        t = time.perf_counter()
        try:
            return fn(*a, **kw)
        finally:
            dt = time.perf_counter() - t
            self.timings[name] = round(dt, 3)
            if not self.quiet:
                print(f"[demo] {name}: {dt:.1f} s", file=sys.stderr, flush=True)


def _truth_xyz(session_dir: Path):
    """Mean truth point (x, y, h) of a session in its CRS (``session.json`` ``params.crs``)."""
    import pandas as pd

    tr = pd.read_csv(session_dir / "truth.csv")
    meta = json.loads((session_dir / "session.json").read_text())
    crs = meta.get("params", {}).get("crs", "EPSG:5186")
    h = tr["h_m"] if "h_m" in tr.columns else tr["z_m"]
    return (float(tr["x_m"].mean()), float(tr["y_m"].mean()), float(h.mean())), crs


def _session_files(session_dir: Path):
    def pick(stem):
        for name in (stem, stem + ".gz"):
            if (session_dir / name).is_file():
                return session_dir / name
        from gisvis.errors import InputNotFoundError
        raise InputNotFoundError(f"{session_dir}: no {stem}[.gz]")

    return pick("gnss_log.txt"), pick("nav.rnx")


def _run_session(env, session_dir, dsm, paths, overwrite):
    """Stage 3 for one session; returns its summary entry."""
    import numpy as np

    from gisvis.gnss.observables import compute_observables, write_observables
    from gisvis.pipelines.position import run_position
    from gisvis.simulate.scenario import SCENARIOS

    log, nav = _session_files(session_dir)
    truth, truth_crs = _truth_xyz(session_dir)
    sid = SCENARIOS[env]
    res = run_position(log, nav=nav, dsm=dsm, initial="fix", truth=truth, truth_crs=truth_crs,
                       output=paths[f"{env}_position"], overwrite=overwrite, quiet=True,
                       station_id=sid)
    # The observables product of the GNSS stage (per-epoch C/N0, el, rates) for the
    # signal figures; the position files keep only per-satellite statistics.
    obs = compute_observables(log, nav=nav, receiver="auto")
    write_observables(obs, paths[f"{env}_observables"], overwrite=overwrite)

    entry = {"environment": env, "station_id": sid, "session_dir": str(session_dir),
             "truth": {"x_m": truth[0], "y_m": truth[1], "h_m": truth[2], "crs": truth_crs},
             "initial": {"source": res.initial["source"], "x_m": res.initial["x_m"],
                         "y_m": res.initial["y_m"]},
             "n_epochs": res.counts["n_epochs"],
             "n_selected": int((res.sv_table["final_class"] == "selected").sum()),
             "selected": res.sv_table.loc[res.sv_table["final_class"] == "selected", "sv"].tolist(),
             "solutions": {}}
    acc = res.accuracy
    for name in ("wls_all", "selected"):
        if acc is None or name not in acc.index or not np.isfinite(acc.loc[name, "dd_m"]):
            entry["solutions"][name] = None
            continue
        r = acc.loc[name]
        entry["solutions"][name] = {
            "x_m": float(r["x_m"]), "y_m": float(r["y_m"]), "dx_m": float(r["dx_m"]),
            "dy_m": float(r["dy_m"]), "dd_m": float(r["dd_m"]),
            "err_2d_median_m": float(r["median_m"]), "err_2d_p95_m": float(r["p95_m"]),
            "n_epochs": int(r["n_epochs"])}
    rate = None
    if acc is not None and "selected" in acc.index:
        v = float(acc.loc["selected", "rate_of_improvement_pct"])
        rate = v if math.isfinite(v) else None
    entry["rate_of_improvement_pct"] = rate

    entry["shadow"] = _shadow_stage(res, dsm, truth, paths[f"{env}_shadow_score"], overwrite)
    return entry


def _shadow_stage(res, dsm, truth, score_path, overwrite):
    """Grid shadow matching around the initial position, the score GeoTIFF, the hybrid."""
    import numpy as np

    from gisvis.errors import GisvisError
    from gisvis.shadow import hybrid_match, shadow_match

    xy0 = (res.initial["x_m"], res.initial["y_m"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=Warning)  # a clipped grid is reported below
        sm = shadow_match(res.obs, dsm, xy0, **SHADOW_PARAMS)
    sm.write_geotiff(score_path, overwrite=overwrite)
    out = {"x_m": float(sm.x), "y_m": float(sm.y), "dx_m": float(sm.x - truth[0]),
           "dy_m": float(sm.y - truth[1]), "dd_m": float(math.hypot(sm.x - truth[0], sm.y - truth[1])),
           "n_best": int(sm.n_best), "spread_m": float(sm.spread_m),
           "n_candidates": int(sm.valid.sum()), "params": dict(SHADOW_PARAMS),
           "fallback": bool(sm.fallback), "fallback_reason": str(sm.fallback_reason)}
    try:
        h = hybrid_match(res.obs, dsm, xy0, shadow=sm, classes=res.characteristics,
                         prc_series=res.prc, max_distance_m=_HORIZON["max_distance_m"])
    except GisvisError as exc:
        out["hybrid"] = {"error": str(exc)}
        return out
    hy = {"n_selected": len(h.selected), "selected": list(h.selected)}
    f = h.fixes
    if f is not None and len(f):
        from gisvis.geo import transform_xy

        ok = np.isfinite(f["lat_deg"].to_numpy(float))
        x, y = transform_xy(f["lon_deg"].to_numpy(float)[ok], f["lat_deg"].to_numpy(float)[ok],
                            "EPSG:4326", res.crs)
        x, y = np.asarray(x), np.asarray(y)
        if x.size:
            mx, my = float(x.mean()), float(y.mean())
            e = np.hypot(x - truth[0], y - truth[1])
            hy.update(x_m=mx, y_m=my, dd_m=float(math.hypot(mx - truth[0], my - truth[1])),
                      err_2d_median_m=float(np.median(e)),
                      err_2d_p95_m=float(np.percentile(e, 95)), n_epochs=int(x.size))
    out["hybrid"] = hy
    return out


def run_demo(out_dir="demo_out", *, overwrite: bool = False, quiet: bool = False) -> dict:
    """Run the whole pipeline on the bundled sample scene (module docstring).

    Parameters
    ----------
    out_dir : path-like
        Folder for the outputs (created if missing).
    overwrite : bool
        Replace outputs of an earlier run.
    quiet : bool
        No progress output.

    Returns
    -------
    dict
        Output name -> path (:func:`demo_outputs`); ``"summary"`` is
        ``demo_summary.json``.

    Raises
    ------
    OutputExistsError
        If an output exists and ``overwrite`` is False (checked before any work).
    """
    from gisvis.dem.build import build_dem
    from gisvis.batch import horizon_batch, read_stations
    from gisvis.report import build_report, write_run_figures
    from gisvis.sample import sample_paths
    from gisvis.viz.styles import style_outputs

    src = sample_paths()
    out = Path(out_dir)
    paths = demo_outputs(out)
    if not overwrite:
        existing = [str(p) for p in paths.values() if p.exists()]
        if existing:
            raise OutputExistsError(
                f"demo outputs exist ({', '.join(existing[:3])}"
                f"{', ...' if len(existing) > 3 else ''}); pass --overwrite to replace them")
    sessions_root = Path(src["laz"]).parent / "sessions"
    for env in SESSION_ENVIRONMENTS:
        _session_files(sessions_root / env)  # fail early on a broken install
    out.mkdir(parents=True, exist_ok=True)
    if overwrite and paths["summary"].exists():
        paths["summary"].unlink()  # an interrupted rerun must not look complete
    prog = _Progress(quiet)
    t0 = time.perf_counter()

    prog.stage("dem", build_dem, src["laz"], paths["dsm"], overwrite=overwrite, quiet=True,
               **_DEM)
    stations = read_stations(src["stations"], crs="EPSG:5186")
    prog.stage("horizons", horizon_batch, paths["dsm"], stations, paths["skymasks_gpkg"],
               overwrite=overwrite, progress=False, **_HORIZON)
    _gpkg_to_geojson(paths["skymasks_gpkg"], paths["skymasks_geojson"], overwrite)

    sessions = {}
    for env in SESSION_ENVIRONMENTS:
        (out / env).mkdir(exist_ok=True)
        sessions[env] = prog.stage(f"session {env}", _run_session, env, sessions_root / env,
                                   paths["dsm"], paths, overwrite)

    summary = {
        "format": "gisvis-demo", "version": 1,
        "inputs": {k: str(v) for k, v in src.items()},
        "sessions_dir": str(sessions_root),
        "outputs": {k: str(v) for k, v in paths.items() if k != "summary"},
        "params": {"dem": _DEM, "horizon": _HORIZON,
                   "position": {"initial": "fix", "truth": "mean of truth.csv"},
                   "shadow": dict(SHADOW_PARAMS)},
        "stations": _station_summary(paths["skymasks_gpkg"]),
        "sessions": sessions,
    }
    prog.stage("styles", style_outputs, out)
    figs = prog.stage("figures", write_run_figures, out, overwrite=overwrite, scene=False,
                      summary=summary)
    prog.stage("report", build_report, out, paths["report"], overwrite=overwrite,
               figures=figs, summary=summary)
    summary["figures"] = {k: [str(p) for p in v] for k, v in figs.items()}
    summary["timings_s"] = {**prog.timings, "total": round(time.perf_counter() - t0, 3)}
    with atomic_output(paths["summary"], overwrite=overwrite) as tmp:
        tmp.write_text(json.dumps(summary, indent=2, allow_nan=False))
    if not quiet:
        print(f"[demo] done in {time.perf_counter() - t0:.1f} s -> {out}", file=sys.stderr,
              flush=True)
    return paths


def _gpkg_to_geojson(gpkg, geojson, overwrite):
    """The sky-mask layers of the batch GeoPackage that the GeoJSON carries
    (:data:`gisvis.skymask.GEOJSON_LAYERS`: footprints, glyphs, stations) as one
    RFC 7946 FeatureCollection, with the GeoPackage's provenance."""
    import geopandas as gpd

    from gisvis.io.vector import read_gpkg_provenance, write_geojson
    from gisvis.skymask import GEOJSON_LAYERS

    layers = {layer: gpd.read_file(gpkg, layer=layer) for layer in GEOJSON_LAYERS}
    records = read_gpkg_provenance(gpkg)
    write_geojson(geojson, layers, overwrite=overwrite,
                  provenance_record=records[-1] if records else None,
                  drop_columns=("crs_wkt",))


def _station_summary(gpkg):
    import geopandas as gpd

    g = gpd.read_file(gpkg, layer="skymask_footprint")
    cols = [c for c in ("station_id", "obs_x_m", "obs_y_m", "obs_z_m", "svf") if c in g.columns]
    return g[cols].to_dict(orient="records")
