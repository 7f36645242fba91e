"""Broadcast satellite states: gisvis (numpy + numba) vs a per-row Python loop.

One hour-plus at 1 Hz for every GPS satellite of brdc1190.21n (32 x 4500 =
144,000 states), and the mixed 2023 file (GPS/GLONASS/Galileo/BeiDou/QZSS).
The Python reference selects the nearest record and runs IS-GPS-200 with
``math`` per row; it is timed on a subset and its rate extrapolated.
Prints states/s and the speed-up, plus the max difference between the two.

Usage: python benchmarks/bench_gnss_states.py [--ref-rows 3000]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from gisvis.gnss.readers.nav import read_nav
from gisvis.gnss.orbits import sv_states

NAV_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "gnss" / "rinex" / "nav"
MU, WE, F = 3.986005e14, 7.2921151467e-5, -4.442807633e-10


def python_states(records, sv, t):
    """Plain per-row reference (GPS-type Keplerian orbits only)."""
    by_sv = {}
    for r in records.itertuples():
        by_sv.setdefault(r.sv, []).append(r)
    out = np.full((len(t), 4), np.nan)
    for j in range(len(t)):
        cands = by_sv.get(sv[j], [])
        if not cands:
            continue
        e_ = min(cands, key=lambda r: abs(t[j] - r.toe_gps_s))
        tk = t[j] - e_.toe_gps_s
        a = e_.sqrt_a_sqrtm ** 2
        n = math.sqrt(MU / a**3) + e_.delta_n_radps
        m = e_.m0_rad + n * tk
        ek = m
        for _ in range(30):
            d = (ek - e_.e * math.sin(ek) - m) / (1 - e_.e * math.cos(ek))
            ek -= d
            if abs(d) < 1e-15:
                break
        vk = math.atan2(math.sqrt(1 - e_.e**2) * math.sin(ek), math.cos(ek) - e_.e)
        phi = vk + e_.omega_rad
        u = phi + e_.cus_rad * math.sin(2 * phi) + e_.cuc_rad * math.cos(2 * phi)
        r = a * (1 - e_.e * math.cos(ek)) + e_.crs_m * math.sin(2 * phi) + e_.crc_m * math.cos(2 * phi)
        i = e_.i0_rad + e_.idot_radps * tk + e_.cis_rad * math.sin(2 * phi) + e_.cic_rad * math.cos(2 * phi)
        om = e_.omega0_rad + (e_.omega_dot_radps - WE) * tk - WE * e_.toe_sow_s
        xp, yp = r * math.cos(u), r * math.sin(u)
        dtc = t[j] - e_.toc_gps_s
        clk = e_.af0_s + e_.af1_sps * dtc + e_.af2_sps2 * dtc**2 + F * e_.e * e_.sqrt_a_sqrtm * math.sin(ek)
        out[j] = (xp * math.cos(om) - yp * math.cos(i) * math.sin(om),
                  xp * math.sin(om) + yp * math.cos(i) * math.cos(om), yp * math.sin(i),
                  (clk - e_.group_delay_s) * 299792458.0)
    return out


def best_of(fn, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = fn()
        best = min(best, time.perf_counter() - t0)
    return best, res


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref-rows", type=int, default=3000, help="rows timed for the Python loop")
    args = ap.parse_args()
    if not NAV_DIR.is_dir():
        raise SystemExit(f"shared data not found at {NAV_DIR}")
    gps = read_nav(NAV_DIR / "brdc1190.21n")
    t0 = float(np.floor(gps.records.toe_gps_s.median()))
    secs = np.arange(4500.0)
    sv = np.repeat(np.array(gps.svs), len(secs))
    t = np.tile(t0 + secs, len(gps.svs))
    sv_states(gps, sv[:10], t[:10])  # compile / load the numba cache
    el, st = best_of(lambda: sv_states(gps, sv, t))
    sub = np.random.default_rng(0).choice(len(t), args.ref_rows, replace=False)
    t_py0 = time.perf_counter()
    ref = python_states(gps.records, sv[sub], t[sub])
    el_py = (time.perf_counter() - t_py0) * len(t) / args.ref_rows
    ours = st[["sv_x_m", "sv_y_m", "sv_z_m", "sv_clock_m"]].to_numpy()[sub]
    dpos = np.nanmax(np.linalg.norm(ours[:, :3] - ref[:, :3], axis=1))
    dclk = np.nanmax(np.abs(ours[:, 3] - ref[:, 3]))

    mixed = read_nav(NAV_DIR / "BRDM00DLR_S_20230730000_01D_MN.rnx")
    tm0 = float(mixed.records.toe_gps_s.min())
    msecs = np.arange(0.0, 3600.0, 1.0)
    msv = np.repeat(np.array(mixed.svs), len(msecs))
    mt = np.tile(tm0 + msecs, len(mixed.svs))
    sv_states(mixed, msv[:10], mt[:10])
    el_m, st_m = best_of(lambda: sv_states(mixed, msv, mt))

    print(f"{'case':<44}{'states':>10}{'time s':>10}{'states/s':>14}{'speed-up':>10}")
    print(f"{'GPS 32 sv x 4500 s, python per-row loop':<44}{len(t):>10}{el_py:>10.3f}{len(t) / el_py:>14,.0f}{1.0:>10.1f}")
    print(f"{'GPS 32 sv x 4500 s, gisvis sv_states':<44}{len(t):>10}{el:>10.3f}{len(t) / el:>14,.0f}"
          f"{el_py / el:>10.1f}")
    n_ok = int(st_m.eph_ok.sum())
    label = f"mixed GRECJ {len(mixed.svs)} sv x 3600 s, gisvis"
    print(f"{label:<44}{len(mt):>10}{el_m:>10.3f}{len(mt) / el_m:>14,.0f}{'':>10}"
          f"  ({n_ok} with a valid ephemeris, incl. GLONASS RK4)")
    print(f"python loop timed on {args.ref_rows} rows and extrapolated; max |diff| vs it: "
          f"position {dpos:.2e} m, clock {dclk:.2e} m")


if __name__ == "__main__":
    main()
