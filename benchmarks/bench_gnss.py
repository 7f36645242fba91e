"""The GNSS stage-1 benchmark: parse, broadcast states and the whole observables pipeline.

One-hour, 1 Hz, 40-signals-per-epoch GnssLogger log (144,000 Raw rows) built
with :func:`bench_gnss_parse.build_log` from a real log that has a matching
broadcast file: the ``Raw`` columns of GSDC 2022 ``device_gnss.csv``
(2021-04-29, GPS/GLONASS/Galileo/BeiDou/QZSS) with ``brdc1190.21n`` (GPS).

1. Parse rate, ``read_android`` vs the per-row parser of ``bench_gnss_parse``
   (target >= 200,000 rows/s).
2. States rate, ``sv_states`` vs the per-row IS-GPS-200 loop of
   ``bench_gnss_states`` (32 GPS satellites x 3600 s; target >= 1,000,000
   states/s), and the mixed multi-GNSS file for ours.
3. End to end, ``compute_observables`` on the hour log (given receiver and
   ``receiver="auto"`` from a Fix record), vs the per-row chain (parser + state
   loop, extrapolated); ``auto`` with two WLS passes is timed on the 6-epoch
   source log (the repeated hour log has no consistent geometry to solve).

Run: ``python benchmarks/bench_gnss.py [--epochs 3600] [--repeat 2] [--ref-rows 3000]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_gnss_parse import build_log, per_row_reference, timeit  # noqa: E402
from bench_gnss_states import python_states  # noqa: E402

from gisvis.gnss.readers.android import read_android  # noqa: E402
from gisvis.gnss.readers.nav import read_nav  # noqa: E402
from gisvis.gnss.observables import compute_observables  # noqa: E402
from gisvis.gnss.orbits import sv_states  # noqa: E402

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "gnss"
RX_MTV = (-2696236.766, -4297680.734, 3852385.341)  # Google's WLS, GSDC 2022


def gsdc_source_log(dst: Path) -> Path:
    """GnssLogger log from the Raw columns of GSDC 2022 device_gnss.csv."""
    lines = (DATA / "google_decimeter_2022" / "device_gnss.csv").read_text().splitlines()
    hdr = lines[0].split(",")
    cols = hdr[1:hdr.index("ArrivalTimeNanosSinceGpsEpoch")]
    body = ["Raw," + ",".join(ln.split(",")[1:1 + len(cols)]) for ln in lines[1:]]
    fix_hdr = "# Fix,Provider,LatitudeDegrees,LongitudeDegrees,AltitudeMeters,UnixTimeMillis"
    dst.write_text("\n".join(["# Raw," + ",".join(cols), fix_hdr, *body]) + "\n")
    return dst


def row(label, n, sec, ref_sec=None, unit="rows/s", ref=False):
    ratio = f"{ref_sec / sec:9.1f}x" if ref_sec else (f"{'1.0x':>10}" if ref else "")
    print(f"{label:<48}{n:>10,}{sec:>10.3f}{n / sec:>14,.0f} {unit:<9}{ratio}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs", type=int, default=3600)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--ref-rows", type=int, default=3000, help="rows timed for the per-row state loop")
    args = ap.parse_args()
    nav_path = DATA / "rinex" / "nav" / "brdc1190.21n"
    if not nav_path.is_file():
        raise SystemExit(f"shared data not found under {DATA}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        n_rows, _ = build_log(gsdc_source_log(tmp / "src.txt"), tmp / "hour.txt", args.epochs)
        log = tmp / "hour.txt"
        # The repeated rows keep their original ranges while the satellites move, so a
        # WLS fix of the hour log is meaningless: give "auto" a Fix record instead.
        with open(log, "a") as f:
            f.write("Fix,GPS,37.3958171,-122.102916,-4.488,1619735725999\n")
        size_mb = log.stat().st_size / 1e6

        # 1. parse
        read_android(log)  # warm caches
        t_parse, parsed = timeit(lambda: read_android(log), args.repeat)
        t_parse_ref, _ = timeit(lambda: per_row_reference(log), 1)

        # 2. states (same 32 GPS satellites x epochs for both)
        nav = read_nav(nav_path)
        t0 = float(parsed.raw.gps_time_ns.iloc[0] // 1_000_000_000)
        secs = np.arange(float(args.epochs))
        sv = np.repeat(np.array(nav.svs), len(secs))
        tt = np.tile(t0 + secs, len(nav.svs))
        sv_states(nav, sv[:10], tt[:10])
        t_st, _ = timeit(lambda: sv_states(nav, sv, tt), args.repeat)
        sub = np.random.default_rng(0).choice(len(tt), min(args.ref_rows, len(tt)), replace=False)
        c = time.perf_counter()
        python_states(nav.records, sv[sub], tt[sub])
        t_st_ref = (time.perf_counter() - c) * len(tt) / len(sub)
        mixed = read_nav(DATA / "rinex" / "nav" / "BRDM00DLR_S_20230730000_01D_MN.rnx")
        tm = float(mixed.records.toe_gps_s.min())
        msv = np.repeat(np.array(mixed.svs), len(secs))
        mt = np.tile(tm + secs, len(mixed.svs))
        sv_states(mixed, msv[:10], mt[:10])
        t_mx, st_mx = timeit(lambda: sv_states(mixed, msv, mt), args.repeat)

        # 3. end to end
        compute_observables(log, nav=nav, receiver=RX_MTV)  # warm
        t_e2e, obs = timeit(lambda: compute_observables(log, nav=nav_path, receiver=RX_MTV), args.repeat)
        t_auto, obs_auto = timeit(lambda: compute_observables(log, nav=nav_path), 1)
        src = tmp / "src.txt"
        t_wls, obs_wls = timeit(lambda: compute_observables(src, nav=nav_path), args.repeat)
        n_src = len(obs_wls.table)
        n_states = int(obs.table.eph_ok.sum())
        # per-row chain: the parser plus one state-loop evaluation per row with an ephemeris
        t_e2e_ref = t_parse_ref + t_st_ref / len(tt) * n_states * 4  # 3 transmit-time iterations + final

    print(f"one-hour log: {args.epochs} epochs x 40 = {n_rows:,} Raw rows, {size_mb:.1f} MB "
          f"(GSDC 2022 rows, brdc1190.21n)")
    print(f"{'step':<48}{'n':>10}{'time s':>10}{'rate':>14} {'':<9}{'speed-up':>10}")
    row("parse: per-row split + Python numbers", n_rows, t_parse_ref, ref=True)
    row("parse: gisvis read_android  (target 200k/s)", n_rows, t_parse, t_parse_ref)
    row("states: per-row IS-GPS-200 loop (extrap.)", len(tt), t_st_ref, unit="states/s", ref=True)
    row("states: gisvis sv_states GPS  (target 1M/s)", len(tt), t_st, t_st_ref, unit="states/s")
    row(f"states: gisvis sv_states mixed GRECJ {len(mixed.svs)} sv", len(mt), t_mx, unit="states/s")
    row("end to end: per-row parser + state loop", n_rows, t_e2e_ref, ref=True)
    row("end to end: compute_observables (receiver)", n_rows, t_e2e, t_e2e_ref)
    row("end to end: compute_observables (auto, Fix)", n_rows, t_auto, t_e2e_ref)
    row("  source log, 6 epochs, auto = 2 WLS passes", n_src, t_wls)
    s = obs.ephemeris_summary()
    print(f"  {len(parsed.raw):,} rows kept by the filter, {s['n_rows'] - s['n_rows_missing']:,} with a "
          f"GPS ephemeris; mixed file: {int(st_mx.eph_ok.sum()):,} valid states (GLONASS RK4 incl.)")
    print(f"  auto receiver of the source log: {obs_wls.receiver_source}, "
          f"{np.linalg.norm(obs_wls.receiver_ecef - np.array(RX_MTV)):.1f} m from Google's WLS")
    print("  per-row state loop timed on", len(sub), "rows and extrapolated; the per-row end-to-end "
          "chain counts 4 state evaluations per row (light-time iterations), no el/az or atmosphere")


if __name__ == "__main__":
    main()
