"""Accuracy of ``gisvis position`` on every real log with truth, beside Google's WLS and RTKLIB.

The product path: each log goes through ``gisvis position`` as a subprocess (the command a
user types, start-up and writing included), and the per-epoch all-satellite WLS fixes are
read back from the GeoPackage it writes (layer ``fixes``, solution ``wls_all``, outliers
left out).  Errors are horizontal, per epoch, against the ground truth **at the same time**
(the GSDC cars drive off after the logged seconds, so a session mean would be wrong).

Logs (``../shared/data/gnss``, see its README):

* GSDC 2021 Pixel 4 ``Pixel4_derived.csv`` and ``Pixel4_derived_clkdiscnt.csv``: Google's
  2021 derived tables (no raw log covers their epochs, no navigation file their day);
* GSDC 2022 ``device_gnss.csv`` (Google's satellite states), and the same rows as a
  GnssLogger log (its ``Raw`` columns) with the day's GPS navigation file
  ``brdc1190.21n`` (gisvis's own states: GPS only);
* GSDC 2023 pixel7pro ``device_gnss.csv`` (no navigation file covers 2023-09-07).
* Not run: ``pixel6.txt`` (2023-11-07: neither truth nor a navigation file of its day;
  its ``pixel6.nmea`` is the phone's own fix, not a reference) and the one-epoch
  ``Pixel4_GnssLog.txt`` (a position run needs two epochs; no navigation file of its day),
  and the GSDC 2023 ``gnss_log.txt`` (no navigation file of 2023-09-07).

Peers, per log where the data allows:

* **Google**: ``WlsPosition*`` of ``device_gnss.csv`` (same epochs);
* **RTKLIB** ``rnx2rtkp`` single point on ``gisvis gnss to-rinex`` of the log plus the
  navigation file: GPS only (the navigation file's satellites), broadcast Klobuchar and
  Saastamoinen (its defaults have no atmosphere model), and a 5 deg elevation mask, the
  same one given to gisvis on those rows (``--wls-mask-deg 5``; at 0 deg RTKLIB's iteration
  diverges on horizon satellites).  The other rows run gisvis with its default (no mask).

Each GSDC table runs twice: with the command's defaults, which for a GSDC table are one
receiver clock (Google's ``IsrbMeters`` already removed the inter-signal biases) and
elevation + C/N0 weights where the table has C/N0 (2022 / 2023; the 2021 tables keep the
claimed sigma), see :func:`gisvis.gnss.gsdc.gsdc_wls_defaults`; and with ``--weights sigma
--clocks constellation``, the defaults of a GnssLogger log (and of a table before the
table defaults), side by side in the same run.  The "model" column is the weights / clocks
the run used (its JSON's ``params``).  The raw log runs with the defaults and with
``--weights equal`` (RTKLIB's weights use no C/N0 either).  Target (issue #17): gisvis
solves at least as many epochs as Google and its median and p95 are no worse.

    python benchmarks/bench_real_logs.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
GISVIS = [str(Path(sys.executable).with_name("gisvis"))] if Path(sys.executable).with_name("gisvis").exists() \
    else [sys.executable, "-m", "gisvis.cli.main"]
UNIX_GPS_MS = 315_964_800_000
LOG_DEFAULTS = ["--weights", "sigma", "--clocks", "constellation"]  # a GnssLogger log's defaults


def leap_ns(gps_ns):
    from gisvis.gnss.timesys import gps_to_utc_s

    s = np.asarray(gps_ns, dtype=np.float64) / 1e9
    return np.rint(s - gps_to_utc_s(s)).astype(np.int64) * 1_000_000_000


def truth_table(path):
    """Ground truth -> DataFrame(t_ns GPS, lat, lon), sorted."""
    gt = pd.read_csv(path)
    if "millisSinceGpsEpoch" in gt:
        t = gt["millisSinceGpsEpoch"].to_numpy(np.int64) * 1_000_000
        lat, lon = gt["latDeg"], gt["lngDeg"]
    else:
        t = (gt["UnixTimeMillis"].to_numpy(np.int64) - UNIX_GPS_MS) * 1_000_000
        t = t + leap_ns(t)
        lat, lon = gt["LatitudeDegrees"], gt["LongitudeDegrees"]
    return pd.DataFrame({"t_ns": t, "lat": lat.to_numpy(), "lon": lon.to_numpy()}).sort_values("t_ns")


def errors_m(t_ns, lat, lon, truth, tol_s=0.5):
    """Horizontal errors (m) against the truth row nearest in time (within tol_s)."""
    from pyproj import Geod

    f = pd.DataFrame({"t_ns": np.asarray(t_ns, np.int64), "lat": lat, "lon": lon}).sort_values("t_ns")
    m = pd.merge_asof(f, truth.rename(columns={"lat": "tlat", "lon": "tlon"}), on="t_ns",
                      direction="nearest", tolerance=int(tol_s * 1e9))
    m = m.dropna(subset=["tlat"])
    return Geod(ellps="WGS84").inv(m["lon"].to_numpy(), m["lat"].to_numpy(), m["tlon"].to_numpy(),
                                   m["tlat"].to_numpy())[2]


def gsdc_raw_log(device_csv, dst):
    """A GnssLogger log from the Raw columns of a GSDC 2022 device_gnss.csv (exact integers)."""
    lines = device_csv.read_text().splitlines()
    hdr = lines[0].split(",")
    cols = hdr[1:hdr.index("ArrivalTimeNanosSinceGpsEpoch")]
    out = ["# Version: v3.0.0.0 Platform: 11 Manufacturer: Google Model: Pixel", "# Raw," + ",".join(cols)]
    out += ["Raw," + ",".join(ln.split(",")[1:1 + len(cols)]) for ln in lines[1:]]
    dst.write_text("\n".join(out) + "\n")
    return dst


def has_flag(flag):
    r = subprocess.run([*GISVIS, "position", "session", "--help"], capture_output=True, text=True, check=False)
    return flag in r.stdout


def run_gisvis(log, out, nav=None, extra=()):
    """``gisvis position`` as a subprocess -> (fixes, command s, engine s, error line, model)."""
    import pyogrio

    cmd = [*GISVIS, "position", str(log), "--initial", "wls", "-o", str(out), "--overwrite", "--quiet",
           *extra]
    if nav is not None:
        cmd += ["--nav", str(nav)]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, check=False)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        return None, dt, None, (r.stderr or r.stdout).strip().splitlines()[-1:], ""
    fx = pyogrio.read_dataframe(out, layer="fixes", read_geometry=False)
    fx = fx[(fx["solution"] == "wls_all") & (fx["status"] == "ok") & ~fx["outlier"].astype(bool)]
    summary = json.loads(Path(out).with_suffix(".json").read_text())
    par = summary.get("provenance", {}).get("params", {})
    model = f"{par.get('weights', '?')}/{par.get('clocks', '?')}"
    return fx, dt, float(sum(summary["timings_s"].values())), [], model


def run_rtklib(log, nav, work, mask_deg):
    """``gisvis gnss to-rinex`` + ``rnx2rtkp`` single point (GPS) -> (t_ns, lat, lon, seconds)."""
    obs = work / (Path(log).stem + ".obs")
    subprocess.run([*GISVIS, "gnss", "to-rinex", str(log), "-o", str(obs), "--overwrite", "--quiet"],
                   check=True, capture_output=True)
    pos = work / (Path(log).stem + ".pos")
    conf = work / "spp.conf"
    conf.write_text(f"pos1-posmode=single\npos1-elmask={mask_deg:g}\npos1-ionoopt=brdc\n"
                    "pos1-tropopt=saas\npos1-navsys=1\nout-timeform=tow\n")
    t0 = time.perf_counter()
    subprocess.run(["rnx2rtkp", "-k", str(conf), "-o", str(pos), str(obs), str(nav)], check=True,
                   capture_output=True)
    dt = time.perf_counter() - t0
    rows = [ln.split() for ln in pos.read_text().splitlines() if ln.strip() and not ln.startswith("%")]
    t = np.array([round((int(r[0]) * 604800 + float(r[1])) * 1e9) for r in rows], dtype=np.int64)
    return t, np.array([float(r[2]) for r in rows]), np.array([float(r[3]) for r in rows]), dt


def stats(e):
    e = np.asarray(e, float)
    return (np.median(e), np.percentile(e, 95)) if len(e) else (np.nan, np.nan)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    args = ap.parse_args(argv)
    g = Path(args.data) / "gnss"
    if not g.is_dir():
        print(f"no data at {g}: nothing to benchmark")
        return 0
    from gisvis.gnss.readers import read_android, read_gsdc

    mask_flag = has_flag("--wls-mask-deg")
    mask_deg = 5.0 if mask_flag else 0.0  # RTKLIB's and gisvis's on the RTKLIB rows
    extra_mask = ["--wls-mask-deg", f"{mask_deg:g}"] if mask_flag else []
    rtklib = shutil.which("rnx2rtkp") is not None
    work = Path(tempfile.mkdtemp(prefix="bench_real_logs_"))
    d22 = g / "google_decimeter_2022"
    d23 = g / "google_decimeter_2023" / "2023-09-07-18-59-us-ca" / "pixel7pro"
    d21 = g / "google_decimeter_2021"
    nav22 = g / "rinex" / "nav" / "brdc1190.21n"
    cases = []  # (name, log, truth, nav, extra, google table, rtklib log)
    for name, dev, gt in (("GSDC 2021 Pixel4 derived", d21 / "Pixel4_derived.csv", d21 / "Pixel4_ground_truth.csv"),
                          ("GSDC 2021 Pixel4 clkdiscnt", d21 / "Pixel4_derived_clkdiscnt.csv",
                           d21 / "Pixel4_ground_truth_clkdiscnt.csv")):
        if dev.is_file() and gt.is_file():
            for tag, extra in (("defaults", []), ("sigma/constellation", LOG_DEFAULTS)):
                cases.append((f"{name} ({tag})", dev, gt, None, extra, None, None))
    raw22 = None
    if (d22 / "device_gnss.csv").is_file():
        raw22 = gsdc_raw_log(d22 / "device_gnss.csv", work / "gsdc2022_gnss_log.txt")
        for tag, extra in (("defaults", []), ("sigma/constellation", LOG_DEFAULTS)):
            cases.append((f"GSDC 2022 table ({tag})", d22 / "device_gnss.csv", d22 / "ground_truth.csv",
                          None, extra, d22 / "device_gnss.csv", None))
        if nav22.is_file():  # GPS only: one clock either way; equal weights as RTKLIB's ignore C/N0
            for tag, extra in (("defaults", []), ("equal", ["--weights", "equal"])):
                cases.append((f"GSDC 2022 raw log + GPS nav ({tag})", raw22, d22 / "ground_truth.csv", nav22,
                              extra, d22 / "device_gnss.csv", raw22))
    if (d23 / "device_gnss.csv").is_file():
        for tag, extra in (("defaults", []), ("sigma/constellation", LOG_DEFAULTS)):
            cases.append((f"GSDC 2023 pixel7pro table ({tag})", d23 / "device_gnss.csv",
                          d23 / "ground_truth.csv", None, extra, d23 / "device_gnss.csv", None))

    print(f"gisvis position (subprocess, --initial wls) vs Google WlsPosition vs RTKLIB rnx2rtkp single point "
          f"(GPS, broadcast iono, Saastamoinen, mask {mask_deg:g} deg, as gisvis on those rows)"
          f"{'' if rtklib else ' [RTKLIB not installed]'}")
    print("horizontal error per epoch against ground truth at the same time; median / p95 in m; "
          "epochs solved / epochs in the log\n")
    head = (f"{'log':48s} {'model':>19s} {'gisvis ep':>9s} {'med':>6s} {'p95':>6s} | {'Google ep':>9s} {'med':>6s} {'p95':>6s} "
            f"| {'RTKLIB ep':>9s} {'med':>6s} {'p95':>6s} | {'cmd s':>6s} {'engine s':>8s} | {'target':>14s}")
    print(head)
    print("-" * len(head))
    verdicts = []
    for i, (name, log, gt, nav, extra, gtab, rlog) in enumerate(cases):
        truth = truth_table(gt)
        out = work / f"case{i}.gpkg"
        fx, dt, eng, err, model = run_gisvis(log, out, nav=nav, extra=[*extra, *(extra_mask if rlog else [])])
        if str(log).endswith(".txt"):
            n_log = int(read_android(log, keep_invalid=True).raw["epoch"].nunique())
        else:
            n_log = int(read_gsdc(log).table["gps_time_ns"].nunique())
        if fx is None:
            print(f"{name:48s} failed: {' '.join(err)}")
            continue
        e = errors_m(fx["gps_time_ns"].to_numpy(np.int64), fx["lat_deg"].to_numpy(), fx["lon_deg"].to_numpy(),
                     truth)
        med, p95 = stats(e)
        gcol, rcol = f"{'-':>9s} {'-':>6s} {'-':>6s}", f"{'-':>9s} {'-':>6s} {'-':>6s}"
        verdict = "n/a"
        if gtab is not None:
            w = read_gsdc(gtab).google_wls
            w = w[np.isfinite(w["x_ecef_m"])]
            from pyproj import Transformer

            lon, lat, _ = Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True).transform(
                *w[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy().T)
            ge = errors_m(w["gps_time_ns"].to_numpy(np.int64), lat, lon, truth)
            gmed, gp95 = stats(ge)
            gcol = f"{len(w):>4d}/{n_log:<4d} {gmed:6.2f} {gp95:6.2f}"
            if nav is None:  # the same satellites as Google's (its table); a GPS-only run is not
                ok = len(e) >= len(w) and med <= gmed and p95 <= gp95
                verdict = "met vs Google" if ok else "MISSED Google"
        if rlog is not None and rtklib and nav22.is_file():
            t, lat, lon, _ = run_rtklib(rlog, nav22, work, mask_deg)
            re_ = errors_m(t, lat, lon, truth)
            rmed, rp95 = stats(re_)
            rcol = f"{len(t):>4d}/{n_log:<4d} {rmed:6.2f} {rp95:6.2f}"
            ok = len(e) >= len(t) and med <= rmed and p95 <= rp95
            verdict = "met vs RTKLIB" if ok else "MISSED RTKLIB"
        print(f"{name:48s} {model:>19s} {len(e):>4d}/{n_log:<4d} {med:6.2f} {p95:6.2f} | {gcol} | {rcol} | {dt:6.2f} "
              f"{eng:8.2f} | {verdict:>14s}")
        verdicts.append((name, verdict))
    print("\nnot run: pixel6.txt (2023-11-07: no truth and no navigation file of its day; pixel6.nmea is the "
          "phone's own fix), Pixel4_GnssLog.txt (one epoch; no navigation file of 2020-05-14), the GSDC 2023 "
          "gnss_log.txt (no navigation file of 2023-09-07: its table row is the same rows with Google's states)")
    print("target: against Google on its own table (same satellites); the raw log + brdc nav rows are GPS "
          "only (the navigation file's satellites), so against RTKLIB on the same file (to-rinex), satellites "
          "and mask; Google's multi-constellation WLS is shown beside them for reference.")
    print("cmd s: the whole 'gisvis position' command (start-up, read, solve, write); engine s: the stages it "
          "reports (timings_s); the machine is shared and loaded.")
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
