"""The whole ``gisvis position`` chain on a 5-minute 1 Hz session, stage by stage.

Session: the shipped simulated open-field session (``sample_dem/sessions/open_field``:
300 epochs, ~24 satellites / ~47 signals per epoch, pixel-like phone), with
the sample DSM, from the raw (gzip) log to the GeoPackage + GeoJSON + JSON.
The chain runs once to compile / warm caches, then ``--repeat`` times; the
best run's stage times are printed.  Then the WLS stage side by side:

* ``solve_wls`` (numba batch kernel + pandas packing) on this session's
  table, against the plain per-epoch numpy reference
  (:func:`gisvis.gnss.wls.wls_epoch` in a Python loop) on the same rows;
* the synthetic 30-satellite throughput of ``benchmarks/bench_wls.py``
  (its ``session`` generator, imported) at 300 and 3000 epochs (best of 7),
  target >= 20,000 epochs/s.

Stage times are wall seconds plus process CPU seconds (all threads): on a
shared, loaded machine the wall time is mostly waiting for a core.

    python benchmarks/bench_position.py [--repeat 3] [--env open_field]
"""

import argparse
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_wls import session as wls_session  # noqa: E402

from gisvis.gnss import wls as W  # noqa: E402
from gisvis.pipelines.position import STAGES, run_position  # noqa: E402


def chain(env, out_dir, i):
    d = ROOT / "sample_dem" / "sessions" / env
    t = pd.read_csv(d / "truth.csv")
    t0 = time.perf_counter()
    c0 = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = run_position(d / "gnss_log.txt.gz", nav=d / "nav.rnx.gz", dsm=ROOT / "sample_dem" / "campus_dsm.tif",
                         truth=(t["x_m"].mean(), t["y_m"].mean(), t["h_m"].mean()),
                         output=Path(out_dir) / f"run{i}.gpkg", quiet=True)
    r.cpu_s = time.process_time() - c0  # CPU time: tells contention on a shared machine apart
    return r, time.perf_counter() - t0


def numpy_wls(obs, weights="sigma"):
    """Per-epoch plain numpy WLS of the same rows solve_wls uses."""
    use = W.primary_signals(obs)
    o = obs[use].reset_index(drop=True)
    pr = W.corrected_pseudorange(o)
    S = o[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()
    w = 1 / o["pseudorange_sigma_m"].to_numpy() ** 2
    g = pd.factorize(o["constellation"])[0]
    ok = np.isfinite(pr) & np.isfinite(S).all(1) & np.isfinite(w)
    out = []
    for _, idx in o[ok].groupby("gps_time_ns").indices.items():
        rows = np.flatnonzero(ok)[idx]
        out.append(W.wls_epoch(S[rows], pr[rows], w[rows], g[rows], sagnac=False)["x_ecef_m"])
    return np.array(out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--env", default="open_field")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        r, t_first = chain(a.env, tmp, 0)
        runs = [chain(a.env, tmp, i + 1) for i in range(a.repeat)]
    r, t_best = min(runs, key=lambda x: x[1])
    n_ep, n_sv = r.counts["n_epochs"], r.obs.groupby("gps_time_ns")["sv"].nunique().median()
    print(f"session {a.env}: {n_ep} epochs, median {n_sv:.0f} satellites / {len(r.obs) / n_ep:.0f} signals per "
          f"epoch; first run (compile + caches) {t_first:.2f} s")
    print(f"{'stage':>12} | {'wall s':>7} | {'share':>5} | {'CPU s':>7}")
    for k in STAGES:
        v = r.timings.get(k, 0.0)
        print(f"{k:>12} | {v:7.3f} | {v / t_best:5.1%} | {r.cpu_timings.get(k, 0.0):7.3f}")
    print(f"{'total':>12} | {t_best:7.3f} |       | {r.cpu_s:7.3f}   (target <= 1 s after compilation; "
          f"CPU = all threads, load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")

    obs = r.obs
    W.solve_wls(obs, sagnac=False)
    t_ours = np.inf
    for _ in range(5):  # best of 5: one call lasts milliseconds
        t = time.perf_counter()
        f = W.solve_wls(obs, sagnac=False)
        t_ours = min(t_ours, time.perf_counter() - t)
    t = time.perf_counter()
    ref = numpy_wls(obs)
    t_np = time.perf_counter() - t
    ok = np.isfinite(f["x_ecef_m"]).to_numpy()
    dx = np.abs(f.loc[ok, ["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy() - ref).max()
    print()
    print(f"{'WLS on this session':>28} | {'ep/s':>9} | ratio")
    print(f"{'numpy wls_epoch loop':>28} | {n_ep / t_np:9.0f} | 1.0x")
    print(f"{'solve_wls (numba)':>28} | {n_ep / t_ours:9.0f} | {t_np / t_ours:.1f}x   max |dx| {dx:.1e} m")

    syn = wls_session(3000)
    W.solve_wls(syn.iloc[:300], sagnac=False)
    S = syn[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()
    pr = syn["pseudorange_m"].to_numpy()
    g = pd.factorize(syn["constellation"], sort=True)[0]
    t = time.perf_counter()
    for i in range(300):
        W.wls_epoch(S[i * 30:(i + 1) * 30], pr[i * 30:(i + 1) * 30], None, g[i * 30:(i + 1) * 30], sagnac=False)
    t_ref = (time.perf_counter() - t) / 300                              # numpy s per epoch
    for n in (300, 3000):
        part = syn.iloc[:n * 30]
        ts = []
        for _ in range(7):
            t = time.perf_counter()
            W.solve_wls(part, sagnac=False)
            ts.append(time.perf_counter() - t)
        t_syn = min(ts)
        print(f"{f'synthetic {n} x 30 sats':>28} | {n / t_syn:9.0f} | {t_ref * n / t_syn:.1f}x vs numpy "
              f"({1 / t_ref:.0f} ep/s)   target >= 20000 ep/s")


if __name__ == "__main__":
    main()
