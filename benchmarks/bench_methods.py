"""Proof benchmark: WLS-all vs the paper's selection vs uncertainty masks vs shadow matching.

Part 1 (speed): grid shadow matching of a 3,721-node grid (+-30 m at 1 m) for a
300-epoch session on the sample campus, the numba scorer side by side with a
plain-numpy scorer (a loop over nodes, vectorised over measurements).

Part 2 (accuracy): for each scenario and each seed, a simulated 5-minute
session (:func:`gisvis.simulate.simulate_session`) is solved with

* ``phone_fix`` -- the phone's own ``Fix`` records (session mean), for reference;
* ``wls_all``   -- WLS with every received satellite;
* ``paper``     -- the paper's selection (sky mask at the initial position +
  signal classification + Prc correlation test), then WLS;
* ``uncert``    -- the same with the uncertainty-aware mask (inner/outer
  masks over the initial position's error circle, radius 10 m; band
  satellites go to the correlation test, surely blocked ones are excluded);
* ``grid_sm``   -- grid shadow matching (mean of the max-score nodes);
  ``grid_sm_el`` the same with the elevation-aware C/N0 calibration;
* ``hybrid``    -- the paper's selection at the shadow-matching position.

``wls_all``, ``paper`` and ``uncert`` are what a user runs: each session is
written as ``gisvis simulate`` writes it (GnssLogger log + RINEX nav) and
positioned by :func:`gisvis.pipelines.position.run_position` (``gisvis position
--dsm``, with ``uncertainty_radius_m`` for ``uncert``), which runs the method
through :func:`gisvis.method.run.run_method`; ``hybrid`` runs that same function
at the shadow-matching position (:func:`gisvis.shadow.hybrid_match`).  No step of
the method is assembled here.

Scenarios: the sample campus (OF1 open field, LR1 low-rise, HR1 high-rise
canyon, TB1 enclosed courtyard; ``sample_dem/campus_dsm.tif``) and, when
``../shared/data/lidar`` is present, Delft: a 0.5 m DSM of the two AHN3 tiles
(highest point per cell, the DEM stage's ``max`` method, holes filled from
the nearest cell, as the horizon real-data tests build it) with DC1, a quay
beside the canal, and DN1, the 4 m row-house street of the horizon tests.
Without the shared data the Delft scenarios are skipped with a message.

Initial position (``--initial``): by default, as in the paper, the session
mean of the phone's own ``Fix`` records.  The simulator computes them like a
phone does (:mod:`gisvis.simulate.fix`: a Kalman-filtered all-satellite WLS of
its own measurements), so in a canyon the initial position carries the NLOS
bias of the WLS-all solution.  ``--initial wls`` uses the WLS-all session
mean instead (the earlier behaviour).  The initial position is also the
receiver of the atmosphere / elevation-azimuth computation, the centre of the
shadow-matching grid and of the uncertainty circle.

Errors are of the session position (mean of the per-epoch fixes for the WLS
methods).  "Cross-street" is the error across the street: north-south at the
campus stations (the canyon street of HR1 runs east-west; OF1/LR1/TB1 use N-S
as well), and at the Delft stations perpendicular to the street axis, the
azimuth of the lowest mean horizon over opposite directions at the truth.
LOS/NLOS accuracy compares each method's per-satellite LOS decision with the
simulator's labels (majority over the session): WLS-all calls every received
satellite LOS, the selection methods call the selected ones LOS, shadow
matching uses the sky mask at its position.

Usage::

    python benchmarks/bench_methods.py                 # speed + all scenarios, 20 seeds
    python benchmarks/bench_methods.py --speed-only
    python benchmarks/bench_methods.py --seeds 5 --scenarios HR1,LR1,DC1
    python benchmarks/bench_methods.py --initial wls   # WLS-all mean as the initial position
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from gisvis import shadow as S
from gisvis.horizon import candidate_horizons
from gisvis.sample import campus_stations, sample_paths


# ----------------------------------------------------------------------------- speed
def bench_speed(n_epochs=300, n_sats=30, ref_nodes=400, station="HR1"):
    dsm = str(sample_paths()["dsm"])
    st = {s["station_id"]: s for s in campus_stations()}[station]
    x, y = st["x_m"], st["y_m"]
    rng = np.random.default_rng(0)
    az = rng.uniform(0, 360, n_epochs * n_sats)
    el = rng.uniform(5, 85, n_epochs * n_sats)
    cn0 = rng.uniform(20, 50, n_epochs * n_sats)
    ep = np.repeat(np.arange(n_epochs), n_sats)
    # warm-up: compile kernels on a small grid
    hg0, c0 = candidate_horizons(dsm, x, y, half_width_m=3.0)
    S.score_grid(hg0, az[:50], el[:50], cn0[:50], ep[:50] * 0, nodes=c0)
    t0 = time.perf_counter()
    hg, cand = candidate_horizons(dsm, x, y, half_width_m=30.0, spacing_m=1.0)
    t_h = time.perf_counter() - t0
    n_nodes = hg.valid.size
    t0 = time.perf_counter()
    sc = S.score_grid(hg, az, el, cn0, ep, nodes=hg.valid, mask_deg=-90.0)
    t_s = time.perf_counter() - t0
    p = S.p_los_from_cn0(cn0)
    sub = np.zeros_like(hg.valid)
    sub.ravel()[:ref_nodes] = True
    sub &= hg.valid
    t0 = time.perf_counter()
    ref = S.score_reference(hg, az, el, p, ep, n_epochs, nodes=sub)
    t_r = (time.perf_counter() - t0) * hg.valid.sum() / sub.sum()
    diff = float(np.nanmax(np.abs(sc[:, sub] - ref[:, sub])))
    print(f"\n## Speed: {n_nodes} nodes x {n_epochs} epochs x {n_sats} satellites "
          f"({len(az)} measurements), station {station}\n")
    print("| step | gisvis (numba) | plain numpy | ratio |")
    print("|---|---:|---:|---:|")
    print(f"| scoring | {t_s:.3f} s | {t_r:.2f} s (extrapolated from {int(sub.sum())} nodes) "
          f"| {t_r / t_s:.0f}x |")
    print(f"| candidate horizons + building test | {t_h:.3f} s | - | - |")
    print(f"| total shadow matching | {t_h + t_s:.3f} s | - | - |")
    print(f"\nmax |numba - numpy| = {diff:.2e}; {int(cand.sum())} open-ground candidates")
    return {"t_score_s": t_s, "t_ref_s": t_r, "t_horizon_s": t_h}


# ----------------------------------------------------------------------------- accuracy
SCENARIOS = ("OF1", "LR1", "HR1", "TB1", "DC1", "DN1")
CAMPUS = ("OF1", "LR1", "HR1", "TB1")
#: Delft stations (EPSG:28992): a quay beside the canal, a 4 m row-house street.
DELFT = {"DC1": (84954.5, 447600.5), "DN1": (84892.25, 447479.25)}
SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
METHODS = ("phone_fix", "wls_all", "paper", "uncert", "grid_sm", "grid_sm_el", "hybrid")
#: C/N0 calibration of the simulated pixel-like phone (LOS 28 + 20 sin el, NLOS ~10 dB less).
CN0_EL = dict(cn0_mid_dbhz=33.0, cn0_mid_slope_db=20.0)


def _xy_of_fixes(fixes, crs):
    from pyproj import Transformer
    ok = np.isfinite(fixes["lat_deg"].to_numpy(float))
    tr = Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    x, y = tr.transform(fixes["lon_deg"].to_numpy(float)[ok], fixes["lat_deg"].to_numpy(float)[ok])
    return np.asarray(x), np.asarray(y)


def _mean_xy(fixes, crs):
    """Session mean in ``crs``, epochs flagged ``outlier`` left out (as :func:`session_mean`)."""
    if fixes is None:
        return (np.nan, np.nan)
    if "outlier" in fixes.columns:
        fixes = fixes[~fixes["outlier"].to_numpy(bool)]
    x, y = _xy_of_fixes(fixes, crs)
    return (float(np.mean(x)), float(np.mean(y))) if len(x) else (np.nan, np.nan)


def _label_los(labels):
    """Majority LOS per satellite from the simulator's per-measurement labels."""
    lab = labels.copy()
    col = "los" if "los" in lab.columns else None
    if col is None:
        for c in ("label", "path", "kind"):
            if c in lab.columns:
                lab["los"] = lab[c].astype(str).str.upper().eq("LOS")
                break
    return lab.groupby(lab["sv"].astype(str))["los"].mean().ge(0.5)


def _accuracy(decided_los: dict, truth_los):
    common = [s for s in truth_los.index if s in decided_los]
    if not common:
        return np.nan
    return float(np.mean([bool(decided_los[s]) == bool(truth_los[s]) for s in common]))


def delft_dsm(out_dir):
    """0.5 m Delft DSM GeoTIFF of both AHN3 tiles (per-cell max, holes filled); None without the data."""
    from scipy import ndimage

    from gisvis.dem.build import points_to_dem
    from gisvis.pointcloud import read_points
    from gisvis.io.raster import write_raster

    tiles = [SHARED / "lidar" / f"ahn3_cropped_{k}.laz" for k in (1, 2)]
    if not all(t.exists() for t in tiles):
        return None
    clouds = [read_points(t, crs="EPSG:28992") for t in tiles]
    xyz = tuple(np.concatenate([getattr(c, a) for c in clouds]) for a in "xyz")
    dsm, g = points_to_dem(xyz, res_m=0.5, method="max", crs="EPSG:28992")
    idx = ndimage.distance_transform_edt(np.isnan(dsm), return_distances=False, return_indices=True)
    out = Path(out_dir) / "delft_dsm.tif"
    write_raster(out, dsm[tuple(idx)], g, overwrite=True)
    return str(out)


def street_cross_az(dsm, x, y):
    """Cross-street grid azimuth (deg): 90 deg from the azimuth whose horizon, averaged
    with the opposite one (+-10 deg), is lowest (the street axis)."""
    from gisvis.horizon import compute_horizon

    m = compute_horizon(dsm, x, y, step_deg=1.0)
    el = np.asarray(m.el_deg, float)
    n = len(el)
    k = np.arange(-10, 11)
    both = np.array([np.mean(el[(i + k) % n]) + np.mean(el[(i + n // 2 + k) % n]) for i in range(n // 2)])
    return (float(m.az_deg[int(np.argmin(both))]) + 90.0) % 180.0


def scenes(names, tmp):
    """(id, DSM path, truth (x, y), cross-street azimuth) of each requested scenario."""
    want = [n for n in names if n]
    unknown = [n for n in want if n not in CAMPUS and n not in DELFT]
    if unknown:
        raise SystemExit(f"unknown scenario(s) {unknown}; choose from {', '.join(SCENARIOS)}")
    st = {s["station_id"]: s for s in campus_stations()}
    out = []
    campus = str(sample_paths()["dsm"])
    for n in want:
        if n in CAMPUS:
            out.append((n, campus, (st[n]["x_m"], st[n]["y_m"]), 0.0))
    if any(n in DELFT for n in want):
        t0 = time.perf_counter()
        d = delft_dsm(tmp)
        if d is None:
            print(f"Delft scenarios skipped: {SHARED / 'lidar'} (ahn3_cropped_1/2.laz) not found", flush=True)
        else:
            print(f"(Delft DSM built in {time.perf_counter() - t0:.1f} s)", flush=True)
            for n in want:
                if n in DELFT:
                    x, y = DELFT[n]
                    out.append((n, d, (x, y), street_cross_az(d, x, y)))
    order = {n: i for i, n in enumerate(want)}
    return sorted(out, key=lambda r: order[r[0]])


def _xy(mean):
    return (np.nan, np.nan) if mean is None else (mean["x_m"], mean["y_m"])


def run_scenario(sid, seeds, dsm, *, truth_xy=None, cross_az_deg=0.0, radius_m=None, verbose=False,
                 selected_clocks="held-isb", initial="fix"):
    """One row per seed: each method's session position error and LOS/NLOS decisions.

    The selection methods are the product: ``gisvis simulate`` (the session is written to
    a GnssLogger log and a RINEX nav file) then ``gisvis position --dsm``
    (:func:`gisvis.pipelines.position.run_position`, which runs
    :func:`gisvis.method.run.run_method`), with and without ``uncertainty_radius_m``.
    """
    from gisvis.horizon import compute_horizon
    from gisvis.method.predict import predict_from_skymask
    from gisvis.method.select import selected_satellites
    from gisvis.pipelines.position import run_position, run_position_table
    from gisvis.simulate import simulate_session
    from gisvis.simulate.scenario import write_session

    if truth_xy is None:
        st = {s["station_id"]: s for s in campus_stations()}[sid]
        truth_xy = (st["x_m"], st["y_m"])
    tx, ty = truth_xy
    ca, sa = math.cos(math.radians(cross_az_deg)), math.sin(math.radians(cross_az_deg))
    r_m = radius_m if radius_m is not None else 10.0
    rows = []
    for seed in seeds:
        ses = simulate_session(dsm, (tx, ty), seed=seed)
        truth_los = _label_los(ses.labels[ses.labels["received"]])
        lab = ses.labels
        expected = lab.loc[~lab["received"], ["gps_time_ns", "sv", "az_deg", "el_deg"]].drop_duplicates(
            ["gps_time_ns", "sv"])
        with tempfile.TemporaryDirectory() as d, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            paths = write_session(ses, d)
            # paper: the product path, gisvis simulate + gisvis position --dsm
            res = run_position(paths["log"], nav=paths["nav"], dsm=dsm, initial=initial, quiet=True,
                               selected_clocks=selected_clocks)
        obs, ini = res.obs, res.initial
        fx, fy = ini["x_m"], ini["y_m"]
        rec = {"seed": seed, "initial_x": fx, "initial_y": fy}
        dec = {}
        rec["phone_fix"] = _mean_xy(ses.fixes, res.crs) if ses.fixes is not None and len(ses.fixes) \
            else (np.nan, np.nan)
        rec["wls_all"] = _xy(res.means["wls_all"])
        dec["wls_all"] = {s: True for s in obs["sv"].astype(str).unique()}
        rec["paper"] = _xy(res.means["selected"])
        sel = selected_satellites(res.combined)
        dec["paper"] = {s: s in sel for s in res.combined["sv"]}
        # uncertainty-aware masks over the initial position's error circle: the same
        # product path on the same observations, from the same initial position
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ru = run_position_table(obs, dsm=dsm, phone_fix=(ini["x_ecef_m"], ini["y_ecef_m"],
                                                                 ini["z_ecef_m"]),
                                        initial="fix" if initial == "fix" else "wls",
                                        selected_clocks=selected_clocks, uncertainty_radius_m=r_m)
            rec["uncert_fallback"] = ru.combined.attrs["fallback"]
            rec["uncert_readmitted"] = " ".join(ru.combined.attrs["readmitted"])
            rec["uncert"] = _xy(ru.means["selected"])
            selu = selected_satellites(ru.combined)
        except Exception as exc:  # noqa: BLE001 - reported, the benchmark goes on
            if verbose:
                print(f"  {sid} seed {seed}: uncertainty mask failed: {exc}")
            rec["uncert"], selu = rec["paper"], sel
        dec["uncert"] = {s: s in selu for s in res.combined["sv"]}
        # grid shadow matching around the initial position (defaults, then the
        # elevation-aware C/N0 calibration); the hybrid starts from the latter and runs
        # the method (run_method) at the matched position
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                hgc = candidate_horizons(dsm, fx, fy)
                for name, kw in (("grid_sm", {}), ("grid_sm_el", CN0_EL)):
                    sm = S.shadow_match(obs, dsm, (fx, fy), expected=expected, hgrid=hgc, **kw)
                    rec[name] = (sm.x, sm.y)
                    rec[f"{name}_fallback"] = bool(sm.fallback)
                    msm = compute_horizon(dsm, sm.x, sm.y, mode="sector")
                    pv = predict_from_skymask(obs, msm, correct_north=True)
                    dec[name] = dict(zip(pv["sv"], pv["sky_visible"].fillna(False).astype(bool)))
                hy = S.hybrid_match(obs, dsm, (fx, fy), shadow=sm, classes=res.characteristics,
                                    prc_series=res.prc, fixes_all=res.fixes["wls_all"],
                                    selected_clocks=selected_clocks)
            rec["hybrid"] = _mean_xy(hy.fixes, res.crs)
            dec["hybrid"] = {s: s in hy.selected for s in hy.combined["sv"]}
        except Exception as exc:  # noqa: BLE001
            if verbose:
                print(f"  {sid} seed {seed}: shadow matching failed: {exc}")
            for name in ("grid_sm", "grid_sm_el", "hybrid"):
                rec.setdefault(name, (np.nan, np.nan))
        for m in METHODS:
            x, y = rec.pop(m)
            rec[f"{m}_dx"] = x - tx
            rec[f"{m}_dy"] = y - ty
            rec[f"{m}_xs"] = (x - tx) * sa + (y - ty) * ca  # along the cross-street azimuth
            rec[f"{m}_acc"] = _accuracy(dec[m], truth_los) if m in dec else np.nan
        rows.append(rec)
        if verbose:
            print(f"  {sid} seed {seed}: " + ", ".join(
                f"{m} {math.hypot(rec[m + '_dx'], rec[m + '_dy']):.1f}/"
                f"{abs(rec[m + '_xs']):.1f}" for m in METHODS), flush=True)
    df = pd.DataFrame(rows)
    df.attrs["cross_az_deg"] = cross_az_deg
    return df


def summarise(df, sid):
    out = []
    d_wls = np.hypot(df["wls_all_dx"].to_numpy(float), df["wls_all_dy"].to_numpy(float))
    for m in METHODS:
        dx, dy = df[f"{m}_dx"].to_numpy(float), df[f"{m}_dy"].to_numpy(float)
        xs = df[f"{m}_xs"].to_numpy(float)
        d = np.hypot(dx, dy)
        ok = np.isfinite(d)
        # An unsolved session counts as a failure, not as a missing sample.
        d_all = np.where(ok, d, np.inf)
        med_all = np.median(d_all) if len(d_all) else np.nan
        out.append({"scenario": sid, "method": m, "n": int(ok.sum()), "n_sessions": len(d),
                    "median_2d_m": np.median(d[ok]) if ok.any() else np.nan,
                    "median_2d_all_m": med_all,
                    "p95_2d_m": np.percentile(d[ok], 95) if ok.any() else np.nan,
                    # sessions where it is closer to the truth than WLS-all (unsolved: not)
                    "n_beats_wls": int(np.sum(d_all < d_wls)) if m != "wls_all" else -1,
                    "median_xs_m": np.median(np.abs(xs[ok])) if ok.any() else np.nan,
                    "within5_xs_pct": 100 * np.mean(np.abs(np.where(ok, xs, np.inf)) <= 5)
                    if len(d) else np.nan,
                    "los_acc_pct": 100 * np.nanmean(df[f"{m}_acc"]) if df[f"{m}_acc"].notna().any()
                    else np.nan})
    return pd.DataFrame(out)


def _pct(v):
    return "-" if not np.isfinite(v) else f"{v:.0f} %"


def print_table(tab, initial="fix"):
    what = "phone Fix session mean" if initial == "fix" else "WLS-all session mean"
    print(f"\n## Accuracy (session positions; initial position: {what}; cross-street: N-S on the "
          "campus, across the street axis in Delft)\n")
    print("(solved = sessions with a position; the second median and the <= 5 m share count an "
          "unsolved session as a failure; beats wls_all = sessions closer to the truth than WLS-all)\n")
    print("| scenario | method | solved | median 2D (m) | median 2D, unsolved = fail (m) | p95 2D (m) "
          "| beats wls_all | median cross-street (m) | cross-street <= 5 m | LOS/NLOS accuracy |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in tab.itertuples():
        med_all = "fail" if r.median_2d_all_m == np.inf else f"{r.median_2d_all_m:.2f}"
        beats = "-" if r.n_beats_wls < 0 else f"{r.n_beats_wls}/{r.n_sessions}"
        print(f"| {r.scenario} | {r.method} | {r.n}/{r.n_sessions} | {r.median_2d_m:.2f} | {med_all} | "
              f"{r.p95_2d_m:.2f} | {beats} | {r.median_xs_m:.2f} | {_pct(r.within5_xs_pct)} | "
              f"{_pct(r.los_acc_pct)} |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS),
                    help=f"Comma-separated ids (default {','.join(SCENARIOS)}; DC1/DN1 need ../shared/data).")
    ap.add_argument("--speed-only", action="store_true")
    ap.add_argument("--no-speed", action="store_true")
    ap.add_argument("--radius", type=float, default=None,
                    help="Uncertainty radius (m) of the uncertainty-aware masks; default 10.")
    ap.add_argument("--selected-clocks", choices=("held-isb", "constellation"), default="held-isb",
                    help="Clock model of the selection methods' WLS (default: ISBs of WLS-all held).")
    ap.add_argument("--initial", choices=("fix", "wls"), default="fix",
                    help="Initial position: the phone's Fix session mean (default, as in the paper) "
                         "or the WLS-all session mean.")
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args(argv)
    if not a.no_speed:
        bench_speed()
    if a.speed_only:
        return
    tabs = []
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for sid, dsm, xy, cross in scenes(a.scenarios.split(","), tmp):
            t0 = time.perf_counter()
            df = run_scenario(sid, range(a.seeds), dsm, truth_xy=xy, cross_az_deg=cross, radius_m=a.radius,
                              verbose=a.verbose, selected_clocks=a.selected_clocks, initial=a.initial)
            tabs.append(summarise(df, sid))
            df.to_csv(f"bench_methods_{sid}.csv", index=False)
            print(f"{sid}: {a.seeds} seeds in {time.perf_counter() - t0:.0f} s (cross-street azimuth "
                  f"{cross:.0f} deg)", flush=True)
            print_table(tabs[-1], a.initial)
    if tabs:
        print_table(pd.concat(tabs, ignore_index=True), a.initial)
    print(f"\ntotal {time.perf_counter() - t_all:.0f} s")


if __name__ == "__main__":
    main()
