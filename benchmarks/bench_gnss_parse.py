"""Parse speed of the GNSS measurement readers, ours vs straightforward/peer parsers.

1. Android raw log: a one-hour, 1 Hz, 40-signal GnssLogger log is built from the
   real rows of ``pixel6.txt`` (times shifted per epoch, written to a temp file),
   then parsed by :func:`gisvis.gnss.readers.android.read_android` and by a per-row
   reference (split each line, Python floats/ints, pseudorange per row).
2. RINEX 3 observations: ``pixel6.23o`` with :func:`gisvis.gnss.readers.rinex_obs.read_rinex_obs`
   and, when importable, ``georinex.load``.

Run: ``python benchmarks/bench_gnss_parse.py [--epochs 3600] [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from gisvis.gnss.readers.android import read_android
from gisvis.gnss.readers.rinex_obs import read_rinex_obs

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "gnss"
C = 299_792_458.0


def build_log(src: Path, dst: Path, n_epochs: int, per_epoch: int = 40) -> int:
    lines = src.read_text().replace("\r\n", "\n").split("\n")
    header = [ln for ln in lines if ln.startswith("#")]
    names = next(ln for ln in header if ln.startswith("# Raw,"))[2:].split(",")
    ix = {n: i for i, n in enumerate(names)}
    raw = [ln.split(",") for ln in lines if ln.startswith("Raw,")]
    # group the real rows by epoch
    blocks, cur, key = [], [], None
    for r in raw:
        if r[ix["TimeNanos"]] != key and cur:
            blocks.append(cur)
            cur = []
        key = r[ix["TimeNanos"]]
        cur.append(r)
    blocks.append(cur)
    tn0 = int(blocks[0][0][ix["TimeNanos"]])
    utc0 = int(blocks[0][0][ix["utcTimeMillis"]])
    out, n = list(header), 0
    for j in range(n_epochs):
        b = blocks[j % len(blocks)]
        rows = (b + blocks[(j + 1) % len(blocks)])[:per_epoch]
        fb = b[0][ix["FullBiasNanos"]]
        for r in rows:
            r = list(r)
            shift = tn0 + j * 10**9 - int(r[ix["TimeNanos"]])
            r[ix["TimeNanos"]] = str(tn0 + j * 10**9)
            r[ix["FullBiasNanos"]] = fb
            r[ix["utcTimeMillis"]] = str(utc0 + j * 1000)
            # keep the travel time: shift the received time with the receive time
            r[ix["ReceivedSvTimeNanos"]] = str(int(r[ix["ReceivedSvTimeNanos"]]) + shift)
            out.append(",".join(r))
            n += 1
    dst.write_text("\n".join(out) + "\n")
    return n, len(header)


def per_row_reference(path: Path) -> pd.DataFrame:
    """A straightforward parser: split each line, Python numbers, one row at a time."""
    names = None
    rows = []
    with open(path) as f:
        for ln in f:
            if ln.startswith("# Raw,"):
                names = ln[2:].strip().split(",")
                ix = {n: i for i, n in enumerate(names)}
                continue
            if not ln.startswith("Raw,"):
                continue
            v = ln.rstrip("\n").split(",")
            tn = int(v[ix["TimeNanos"]])
            fb = int(v[ix["FullBiasNanos"]])
            b = float(v[ix["BiasNanos"]] or 0.0)
            to = float(v[ix["TimeOffsetNanos"]] or 0.0)
            rsv = int(v[ix["ReceivedSvTimeNanos"]])
            ct = int(v[ix["ConstellationType"]])
            if ct == 3:
                period, off = 86400 * 10**9, 3 * 3600 * 10**9 - 18 * 10**9
            else:
                period, off = 604800 * 10**9, (-14 * 10**9 if ct == 5 else 0)
            d = (tn - fb + off) % period - rsv
            d = (d + period // 2) % period - period // 2
            rows.append({
                "utc_time_ms": int(v[ix["utcTimeMillis"]]),
                "svid": int(v[ix["Svid"]]),
                "constellation": ct,
                "state": int(v[ix["State"]]),
                "cn0_dbhz": float(v[ix["Cn0DbHz"]]),
                "carrier_hz": float(v[ix["CarrierFrequencyHz"]]),
                "prr_mps": float(v[ix["PseudorangeRateMetersPerSecond"]]),
                "pseudorange_m": (d + to - b) * 1e-9 * C,
            })
    return pd.DataFrame(rows)


def timeit(fn, repeat):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        res = fn()
        best = min(best, time.perf_counter() - t)
    return best, res


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--epochs", type=int, default=3600)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    src = DATA / "android" / "measurements" / "pixel6.txt"
    if not src.exists():
        raise SystemExit(f"test data not found: {src}")
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "hour.txt"
        n, n_header = build_log(src, log, args.epochs)
        size_mb = log.stat().st_size / 1e6
        t_ours, ours = timeit(lambda: read_android(log), args.repeat)
        t_ref, ref = timeit(lambda: per_row_reference(log), max(1, args.repeat - 1))
    kept = ours.raw.line.to_numpy() - n_header - 1  # Raw lines follow the header
    agree = np.max(np.abs(ours.raw.pseudorange_m.to_numpy() - ref.pseudorange_m.to_numpy()[kept]))
    print(f"Android raw log: {n} Raw rows ({args.epochs} epochs x 40), {size_mb:.1f} MB")
    print(f"{'parser':<34}{'time s':>9}{'rows/s':>12}{'ratio':>8}")
    print(f"{'gisvis read_android':<34}{t_ours:9.3f}{n / t_ours:12,.0f}{1.0:8.2f}")
    print(f"{'per-row split + Python numbers':<34}{t_ref:9.3f}{n / t_ref:12,.0f}"
          f"{t_ref / t_ours:8.2f}")
    print(f"  max |pseudorange diff| on kept rows: {agree:.2e} m "
          f"({len(ours.raw)} kept, {n - len(ours.raw)} filtered)")

    obs = DATA / "android" / "rinex_obs" / "pixel6.23o"
    t_rx, rx = timeit(lambda: read_rinex_obs(obs), args.repeat)
    print(f"\nRINEX 3 obs {obs.name}: {len(rx)} signal rows")
    print(f"{'parser':<34}{'time s':>9}{'rows/s':>12}{'ratio':>8}")
    print(f"{'gisvis read_rinex_obs':<34}{t_rx:9.4f}{len(rx) / t_rx:12,.0f}{1.0:8.2f}")
    try:
        import georinex
    except ImportError:
        print(f"{'georinex.load':<34}{'(not installed)':>29}")
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t_gr, _ = timeit(lambda: georinex.load(obs), max(1, args.repeat - 1))
        print(f"{'georinex.load':<34}{t_gr:9.4f}{len(rx) / t_gr:12,.0f}{t_gr / t_rx:8.2f}")


if __name__ == "__main__":
    main()
