"""Scale-out benchmark: horizon batch in-process vs dask workers; streamed DEM build.

Synthetic city: a ``--size`` x ``--size`` DSM at 0.5 m, tiled (512 x 512) +
deflate, generated strip by strip (1024 rows at a time, so memory stays
bounded whatever the size) and cached in ``--cache`` (default
``/tmp/gisvis_bench``) so reruns reuse it; streets every 50 m, buildings as
random boxes in the blocks; ``--stations`` stations on streets (cached too).

``--full`` is the issue's run: 20,000 x 20,000 cells (10 km x 10 km) and
100,000 stations (``--stations N`` overrides the count).

Reported (each run in its own process, so peak memory is clean):

* horizon batch stations/s (compute phase and end to end, the final merge
  into ``--format`` gpkg/parquet included) for in-process (numba threads on
  all cores), 1 worker and 2 workers (LocalCluster, 1 thread each); scaling
  efficiency rate(2w) / (2 rate(1w)); each rate against the in-process rate
  per core (target >= 0.8); peak RSS per worker (target <= 1 GiB);
* ``--linearity``: time against number of stations (in-process, 1/4, 1/2, 1
  x ``--stations``);
* ``--profile``: where an in-process run spends its time, per phase
  (window read + decode, kernel, part bytes, part write, journal, merge...),
  for the automatic tiling and the legacy one (2 x max distance tiles, 256
  stations per partition), side by side;
* streamed DEM build of ``--dem-points`` (default 1e6 and 1e7) synthetic
  points: time and peak RSS, next to the untiled ``gisvis.dem.build_dem``
  on the smallest cloud (reference; max |difference|).

Usage::

    python benchmarks/bench_scale.py --full --skip-dem                 # the issue's run (long)
    python benchmarks/bench_scale.py --full --stations 10000 --skip-dem  # estimate it
    python benchmarks/bench_scale.py --size 6000 --stations 6000 --profile --skip-dem
    python benchmarks/bench_scale.py --skip-horizon --dem-points 1e6,1e7
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RD = "EPSG:28992"
STREET_CELLS = 100  # 50 m at 0.5 m
CACHE = Path("/tmp/gisvis_bench")
DSM_VERSION = 2  # bump when make_dsm changes, so a stale cached DSM is not reused


def make_dsm(path, size, seed=0):
    from gisvis.grid import Grid, to_crs
    from gisvis.io.raster import raster_window_writer

    g = Grid(0.0, size * 0.5, 0.5, size, size, to_crs(RD))
    rng = np.random.default_rng(seed)
    strip = 1024
    with raster_window_writer(path, g, blocksize=512, overwrite=True) as dst:
        for r0 in range(0, size, strip):
            h = min(strip, size - r0)
            a = np.zeros((h, size), np.float32)
            nb = int(h * size / 2500)  # ~ one building per 25 x 25 m
            rr = rng.integers(0, h, nb)
            cc = rng.integers(0, size, nb)
            hh = rng.integers(8, 60, nb)
            ww = rng.integers(8, 60, nb)
            zz = np.round(rng.uniform(4, 40, nb) * 4) / 4
            for r, c, bh, bw, z in zip(rr, cc, hh, ww, zz):
                a[r:r + bh, c:c + bw] = z
            # surface texture (roof tiles, vegetation, ground) in whole cm: real DSMs do
            # not compress to nothing, so the window reads cost what they would
            a += np.round(rng.normal(0.0, 0.05, a.shape), 2).astype(np.float32)
            a[:, ::STREET_CELLS] = 0.0  # N-S streets
            rows = np.arange(r0, r0 + h)
            a[(rows % STREET_CELLS) == 0, :] = 0.0  # E-W streets
            dst.write_window(a, r0, 0)
    return g


def make_stations(path, size, n, seed=1):
    import pandas as pd

    rng = np.random.default_rng(seed)
    n_streets = size // STREET_CELLS
    ext = size * 0.5
    along = rng.uniform(1.0, ext - 1.0, n)
    line = (rng.integers(0, n_streets, n) * STREET_CELLS + 0.5) * 0.5  # street centre line
    ns = rng.random(n) < 0.5
    x = np.where(ns, line, along)
    y = np.where(ns, along, ext - line)
    pd.DataFrame({"id": [f"s{i}" for i in range(n)], "x": x, "y": y}).to_csv(path, index=False)


def _child_horizon(dsm, stations, out, workers, step_deg, max_distance_m, tiling="auto"):
    from gisvis.batch.executors import peak_rss_mb
    from gisvis.batch.horizons import horizon_batch

    kw = {"executor": None if workers == 0 else f"processes:{workers}"}
    if tiling == "legacy":
        kw.update(chunk_size=256, block_size_m=2 * max_distance_m)
    s = horizon_batch(dsm, stations, out, crs=RD, step_deg=step_deg,
                      max_distance_m=max_distance_m, progress=False, overwrite=True, **kw)
    rss = dict(s.worker_peak_rss_mb)
    Path(out).unlink(missing_ok=True)  # keep the cache folder small
    return {"seconds": s.seconds, "compute_s": s.compute_seconds, "rate": s.items_per_s,
            "n": s.n_items, "parts": s.n_partitions, "worker_rss_mb": rss,
            "client_rss_mb": peak_rss_mb(), "max_window_cells": s.max_window_cells}


PHASES = (  # (module, attribute, label) timed by --profile
    ("gisvis.batch.horizons", "read_stations", "read stations"),
    ("gisvis.batch.horizons:_DSM", "identity", "DSM SHA-256 (run key)"),
    ("gisvis.batch.horizons:_DSM", "values_at", "nodata check (per-station reads)"),
    ("gisvis.io.raster", "read_raster", "window read + decode + float64/NaN"),
    ("gisvis.horizon", "horizon_arrays", "kernel (horizon_arrays)"),
    ("gisvis.batch.horizons", "_chunk_bytes", "part bytes (npz)"),
    ("gisvis.batch.checkpoint", "write_part", "part write + fsync"),
    ("gisvis.batch.checkpoint:Checkpoint", "record", "journal line + fsync"),
    ("gisvis.batch.horizons:_Sink", "_run", "writer thread (chunks -> output)"),
)


def _child_profile(dsm, stations, out, step_deg, max_distance_m, tiling):
    """In-process run with every phase of :data:`PHASES` timed (cumulative seconds)."""
    import importlib

    times = {}
    calls = {}
    cells = []
    for mod, attr, label in PHASES:
        mname, _, cls = mod.partition(":")
        owner = importlib.import_module(mname)
        if cls:
            owner = getattr(owner, cls)
        f = getattr(owner, attr, None)
        if f is None:  # renamed since: say so rather than fail the whole run
            print(f"warning: --profile: {mod}.{attr} no longer exists; not timed", file=sys.stderr)
            continue

        def timed(*a, _f=f, _label=label, **k):
            t0 = time.perf_counter()
            try:
                return _f(*a, **k)
            finally:
                times[_label] = times.get(_label, 0.0) + time.perf_counter() - t0
                calls[_label] = calls.get(_label, 0) + 1
        setattr(owner, attr, timed)
    import gisvis.io.raster as rio
    rr = rio.read_raster

    def counting(path, window=None):
        a, g = rr(path, window=window)
        cells.append(a.size)
        return a, g
    rio.read_raster = counting
    r = _child_horizon(dsm, stations, out, 0, step_deg, max_distance_m, tiling)
    r.update(times=times, calls=calls, cells_read=int(sum(cells)))
    return r


def _child_dem(inp, out, streamed, tile_size_m):
    from gisvis.batch.executors import peak_rss_mb
    t0 = time.perf_counter()
    if streamed:
        from gisvis.batch.dem_streamed import build_dem_streamed
        build_dem_streamed(inp, out, tile_size_m=tile_size_m, progress=False, overwrite=True,
                           cog=True)
    else:
        from gisvis.dem.build import build_dem
        build_dem(inp, out, quiet=True, overwrite=True)
    return {"seconds": time.perf_counter() - t0, "rss_mb": peak_rss_mb()}


def child(fn, *args):
    """Run ``fn(*args)`` in a fresh interpreter; return its JSON result."""
    code = ("import json, sys; sys.path.insert(0, %r); import bench_scale as b; "
            "print('@@' + json.dumps(b.%s(*json.loads(sys.argv[1]))))"
            % (str(Path(__file__).parent), fn))
    r = subprocess.run([sys.executable, "-c", code, json.dumps([str(a) if isinstance(a, Path)
                                                                 else a for a in args])],
                       capture_output=True, text=True)
    if r.returncode:
        raise RuntimeError(r.stderr[-3000:])
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("@@")][-1]
    return json.loads(line[2:])


def cached_dsm(cache: Path, size: int) -> Path:
    """The synthetic DSM of ``size`` cells, generated once into ``cache``."""
    import rasterio

    path = cache / f"dsm_{size}_v{DSM_VERSION}.tif"
    if path.exists():
        try:
            with rasterio.open(path) as src:
                if src.width == size and src.height == size:
                    return path
        except rasterio.errors.RasterioIOError:
            pass  # a broken file: make it again
    make_dsm(path, size)  # atomic (raster_window_writer)
    return path


def cached_stations(cache: Path, size: int, n: int) -> Path:
    path = cache / f"stations_{size}_{n}.csv"
    if not path.exists():
        tmp = path.with_suffix(".csv.tmp")
        make_stations(tmp, size, n)
        os.replace(tmp, path)
    return path


def make_cloud(path, n, seed=2):
    from gisvis.grid import to_crs
    from gisvis.pointcloud import PointCloud, write_las

    rng = np.random.default_rng(seed)
    side = np.sqrt(n / 10.0)  # 10 points / m2
    x = rng.uniform(0, side, n)
    y = rng.uniform(0, side, n)
    z = 2 + 0.01 * x + 15 * (((x // 30) % 2) * ((y // 30) % 2))
    write_las(path, PointCloud(x, y, z, crs=to_crs(RD)), overwrite=True)


def _fmt_rss(r):
    return max(r["worker_rss_mb"].values()) if r["worker_rss_mb"] else float("nan")


def profile(dsm, st, work, a, n):
    rows = {}
    for tiling in ("auto", "legacy"):
        rows[tiling] = child("_child_profile", dsm, st, work / f"prof_{tiling}.{a.format}",
                             a.step, a.max_distance, tiling)
    print(f"\n### Where the in-process time goes ({n} stations, {a.size}^2 DSM, "
          f"max distance {a.max_distance:.0f} m, output .{a.format})\n")
    print("| phase | auto tiling ms/station | % | legacy tiling ms/station | % | legacy / auto |")
    print("|---|---|---|---|---|---|")
    labels = [lab for _, _, lab in PHASES]
    for lab in labels:
        va = rows["auto"]["times"].get(lab, 0.0) * 1e3 / n
        vl = rows["legacy"]["times"].get(lab, 0.0) * 1e3 / n
        pa = 100 * va / (rows["auto"]["seconds"] * 1e3 / n)
        pl = 100 * vl / (rows["legacy"]["seconds"] * 1e3 / n)
        print(f"| {lab} | {va:.3f} | {pa:.0f} | {vl:.3f} | {pl:.0f} | "
              f"{vl / va if va > 0 else float('nan'):.2f} |")
    for key, lab in (("seconds", "end to end"), ("compute_s", "compute phase")):
        va, vl = rows["auto"][key] * 1e3 / n, rows["legacy"][key] * 1e3 / n
        print(f"| **{lab}** | {va:.3f} | 100 | {vl:.3f} | 100 | {vl / va:.2f} |")
    for t in ("auto", "legacy"):
        r = rows[t]
        print(f"{t}: {r['parts']} partitions, {r['cells_read'] / n:.0f} DSM cells read per "
              f"station, max window {r['max_window_cells'] / 1e6:.1f} Mcells, compute "
              f"{r['rate']:.0f} st/s, end to end {n / r['seconds']:.0f} st/s, peak RSS "
              f"{_fmt_rss(r):.0f} MiB")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true",
                    help="the issue's size: 20000^2 cells, 100000 stations")
    ap.add_argument("--size", type=int, default=None, help="DSM side, cells (0.5 m); "
                    "default 20000 with --full, else 6000")
    ap.add_argument("--stations", type=int, default=None,
                    help="number of stations (default 100000 with --full, else 6000)")
    # the gisvis CLI's spellings; --step / --max-distance are the old ones, still accepted
    ap.add_argument("--step-deg", "--step", dest="step", type=float, default=1.0,
                    help="azimuth step, degrees")
    ap.add_argument("--max-distance-m", "--max-distance", dest="max_distance", type=float,
                    default=300.0, help="horizon search range, m")
    ap.add_argument("--executors", default="0,1,2",
                    help="comma list: 0 = in-process, N = executor processes:N")
    ap.add_argument("--format", choices=("gpkg", "parquet"), default="parquet",
                    help="final merge output")
    ap.add_argument("--tiling", choices=("auto", "legacy"), default="auto")
    ap.add_argument("--linearity", action="store_true",
                    help="also time in-process runs at 1/4 and 1/2 of the stations")
    ap.add_argument("--profile", action="store_true",
                    help="per-phase breakdown of an in-process run, auto vs legacy tiling")
    ap.add_argument("--dem-points", default="1e6,1e7")
    ap.add_argument("--dem-tile", type=float, default=250.0)
    ap.add_argument("--skip-horizon", action="store_true")
    ap.add_argument("--skip-dem", action="store_true")
    ap.add_argument("--cache", default=str(CACHE),
                    help="folder keeping the generated DSM, stations and clouds")
    ap.add_argument("--dir", default=None, help="work folder for outputs (default: a temp "
                    "folder inside --cache)")
    a = ap.parse_args(argv)
    a.size = a.size or (20000 if a.full else 6000)
    a.stations = a.stations or (100_000 if a.full else 6000)
    cache = Path(a.cache)
    cache.mkdir(parents=True, exist_ok=True)
    work = Path(a.dir or tempfile.mkdtemp(prefix="run_", dir=cache))
    work.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# cores {os.cpu_count()}, load {load:.2f} at start, cache {cache}, work {work}")

    if not a.skip_horizon:
        t0 = time.perf_counter()
        dsm = cached_dsm(cache, a.size)
        print(f"# DSM {a.size} x {a.size} cells ({a.size * 0.5 / 1000:.1f} km side, "
              f"{dsm.stat().st_size / 2**20:.0f} MiB on disk): {time.perf_counter() - t0:.1f} s "
              f"(cached in {dsm})", flush=True)
        if a.profile:
            n = a.stations
            profile(dsm, cached_stations(cache, a.size, n), work, a, n)
        execs = [int(v) for v in a.executors.split(",") if v.strip()]
        rows = []
        sizes = {a.stations} | ({max(a.stations // 4, 1), max(a.stations // 2, 1)}
                                if a.linearity else set())
        for n in sorted(sizes):
            st = cached_stations(cache, a.size, n)
            for workers in (execs if n == a.stations else (0,)):
                r = child("_child_horizon", dsm, st, work / f"out_{n}_{workers}.{a.format}",
                          workers, a.step, a.max_distance, a.tiling)
                r["workers"] = workers
                rows.append(r)
                label = "in-process" if workers == 0 else f"{workers} worker(s)"
                print(f"  {n:>7} stations {label:<12} compute {r['compute_s']:7.1f} s "
                      f"{r['rate']:8.1f} st/s | end-to-end {r['seconds']:7.1f} s "
                      f"{n / r['seconds']:8.1f} st/s | peak RSS per worker {_fmt_rss(r):6.0f} "
                      f"MiB (client {r['client_rss_mb']:.0f}) | {r['parts']} partitions, max "
                      f"window {r['max_window_cells'] / 1e6:.2f} Mcells", flush=True)
        full = {r["workers"]: r for r in rows if r["n"] == a.stations}
        cores = os.cpu_count() or 1
        base = full.get(0)
        print("\n| executor | stations/s (compute) | stations/s (end-to-end) | vs in-process "
              "per core x workers | peak RSS / worker MiB |")
        print("|---|---|---|---|---|")
        for w in sorted(full):
            r = full[w]
            lab = f"in-process (numba, {cores} cores)" if w == 0 else f"{w} worker(s)"
            ratio = (r["rate"] / (w * base["rate"] / cores)
                     if (base and w) else float("nan"))
            print(f"| {lab} | {r['rate']:.1f} | {r['n'] / r['seconds']:.1f} | "
                  f"{ratio:.2f} | {_fmt_rss(r):.0f} |")
        if 1 in full and 2 in full:
            eff = full[2]["rate"] / (2 * full[1]["rate"])
            print(f"\nscaling efficiency rate(2w)/(2 rate(1w)) = {eff:.2f}")
        if 0 in full and 2 in full:
            print(f"rate(2w)/rate(in-process, same {cores} cores) = "
                  f"{full[2]['rate'] / full[0]['rate']:.2f} (target >= 0.8)")
        inproc = sorted((r["n"], r["compute_s"], r["seconds"]) for r in rows if r["workers"] == 0)
        if len(inproc) > 1:
            b0 = inproc[0]
            print("time vs stations (in-process): " + ", ".join(
                f"{n}: {c:.1f} s compute ({c / b0[1] * b0[0] / n:.2f} x linear), "
                f"{t:.1f} s total" for n, c, t in inproc))
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        print(f"# load {load:.2f} at the end (other jobs make the rates noisy)")

    if not a.skip_dem:
        print("\n| DEM build | points | seconds | peak RSS MiB | max abs diff vs untiled |")
        print("|---|---|---|---|---|")
        ref = None
        for n in [int(float(v)) for v in a.dem_points.split(",")]:
            laz = cache / f"cloud_{n}.laz"
            if not laz.exists():
                make_cloud(laz, n)
            out = work / f"dem_{n}.tif"
            r = child("_child_dem", laz, out, True, a.dem_tile)
            diff = ""
            if ref is None:
                ref = work / f"dem_{n}_ref.tif"
                rr = child("_child_dem", laz, ref, False, a.dem_tile)
                from gisvis.io.raster import read_raster
                x, _ = read_raster(out)
                y, _ = read_raster(ref)
                same = np.array_equal(np.isnan(x), np.isnan(y))
                diff = f"{np.nanmax(np.abs(x - y)):.2g} (nodata equal: {same})"
                print(f"| build_dem (untiled, reference) | {n:.0e} | {rr['seconds']:.1f} | "
                      f"{rr['rss_mb']:.0f} | - |")
            print(f"| build_dem_streamed (tiles {a.dem_tile:.0f} m) | {n:.0e} | "
                  f"{r['seconds']:.1f} | {r['rss_mb']:.0f} | {diff} |", flush=True)


if __name__ == "__main__":
    main()
