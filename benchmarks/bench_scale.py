"""Scale-out benchmark: horizon batch in-process vs dask workers; streamed DEM build.

Synthetic city: a ``--size`` x ``--size`` DSM at 0.5 m (default 20000 cells =
10 km x 10 km), tiled + deflate, written block by block; streets every 50 m,
buildings as random boxes in the blocks; ``--stations`` stations on streets.

Reported (each run in its own process, so peak memory is clean):

* horizon batch stations/s (compute phase and end to end) for in-process
  (numba threads on all cores), 1 worker and 2 workers (LocalCluster,
  1 thread each); scaling efficiency rate(2w) / (2 rate(1w)); the 2-worker
  rate against in-process (same cores); peak RSS per worker;
* time against number of stations (in-process, 1/4, 1/2, 1 x ``--stations``);
* streamed DEM build of ``--dem-points`` (default 1e6 and 1e7) synthetic
  points: time and peak RSS, next to the untiled ``gisvis.dem.build_dem``
  on the smallest cloud (reference; max |difference|).

Usage::

    python benchmarks/bench_scale.py                       # full size (long)
    python benchmarks/bench_scale.py --size 8000 --stations 8000 --dem-points 1e6,1e7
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


def make_dsm(path, size, seed=0):
    from gisvis.grid import Grid, to_crs
    from gisvis.rasterio_io import raster_window_writer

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


def _child_horizon(dsm, stations, out, workers, step_deg, max_distance_m):
    from gisvis.scale.horizon import run_horizon_batch
    from gisvis.scale.executors import peak_rss_mb

    kw = {} if workers == 0 else {"workers": workers}
    s = run_horizon_batch(dsm, stations, out, crs=RD, step_deg=step_deg,
                          max_distance_m=max_distance_m, progress=False, overwrite=True, **kw)
    rss = dict(s.worker_peak_rss_mb)
    return {"seconds": s.seconds, "compute_s": s.compute_seconds, "rate": s.items_per_s,
            "n": s.n_items, "parts": s.n_partitions, "worker_rss_mb": rss,
            "client_rss_mb": peak_rss_mb(), "max_window_cells": s.max_window_cells}


def _child_dem(inp, out, streamed, tile_size_m):
    from gisvis.scale.executors import peak_rss_mb
    t0 = time.perf_counter()
    if streamed:
        from gisvis.scale.dem import run_dem_streamed
        run_dem_streamed(inp, out, tile_size_m=tile_size_m, progress=False, overwrite=True,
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


def make_cloud(path, n, seed=2):
    from gisvis.grid import to_crs
    from gisvis.pointcloud import PointCloud, write_las

    rng = np.random.default_rng(seed)
    side = np.sqrt(n / 10.0)  # 10 points / m2
    x = rng.uniform(0, side, n)
    y = rng.uniform(0, side, n)
    z = 2 + 0.01 * x + 15 * (((x // 30) % 2) * ((y // 30) % 2))
    write_las(path, PointCloud(x, y, z, crs=to_crs(RD)), overwrite=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=20000, help="DSM side, cells (0.5 m)")
    ap.add_argument("--stations", type=int, default=100_000)
    ap.add_argument("--step", type=float, default=1.0, help="azimuth step, degrees")
    ap.add_argument("--max-distance", type=float, default=300.0)
    ap.add_argument("--dem-points", default="1e6,1e7")
    ap.add_argument("--dem-tile", type=float, default=250.0)
    ap.add_argument("--skip-horizon", action="store_true")
    ap.add_argument("--skip-dem", action="store_true")
    ap.add_argument("--dir", default=None, help="work folder (default: a temp folder)")
    a = ap.parse_args(argv)
    work = Path(a.dir or tempfile.mkdtemp(prefix="bench_scale_"))
    work.mkdir(parents=True, exist_ok=True)
    print(f"# cores {os.cpu_count()}, work {work}")

    if not a.skip_horizon:
        dsm = work / f"dsm_{a.size}.tif"
        t0 = time.perf_counter()
        if not dsm.exists():
            make_dsm(dsm, a.size)
        print(f"# DSM {a.size} x {a.size} cells ({a.size * 0.5 / 1000:.1f} km side, "
              f"{dsm.stat().st_size / 2**20:.0f} MiB on disk): {time.perf_counter() - t0:.1f} s")
        rows = []
        for n in sorted({max(a.stations // 4, 1), max(a.stations // 2, 1), a.stations}):
            st = work / f"stations_{n}.csv"
            make_stations(st, a.size, n)
            for workers in ((0, 1, 2) if n == a.stations else (0,)):
                r = child("_child_horizon", dsm, st, work / f"out_{n}_{workers}.gpkg", workers,
                          a.step, a.max_distance)
                r["workers"] = workers
                rows.append(r)
                label = "in-process" if workers == 0 else f"{workers} worker(s)"
                wr = max(r["worker_rss_mb"].values())
                print(f"  {n:>7} stations {label:<12} compute {r['compute_s']:7.1f} s "
                      f"{r['rate']:8.1f} st/s | end-to-end {r['seconds']:7.1f} s "
                      f"{n / r['seconds']:8.1f} st/s | peak RSS per worker {wr:6.0f} MiB "
                      f"(client {r['client_rss_mb']:.0f}) | max window "
                      f"{r['max_window_cells'] / 1e6:.2f} Mcells", flush=True)
        full = {r["workers"]: r for r in rows if r["n"] == a.stations}
        print("\n| executor | stations/s (compute) | stations/s (end-to-end) | "
              "peak RSS / worker MiB |")
        print("|---|---|---|---|")
        for w, lab in ((0, "in-process (numba, all cores)"), (1, "1 worker"), (2, "2 workers")):
            r = full[w]
            print(f"| {lab} | {r['rate']:.1f} | {r['n'] / r['seconds']:.1f} | "
                  f"{max(r['worker_rss_mb'].values()):.0f} |")
        eff = full[2]["rate"] / (2 * full[1]["rate"])
        vs = full[2]["rate"] / full[0]["rate"]
        print(f"\nscaling efficiency rate(2w)/(2 rate(1w)) = {eff:.2f}; "
              f"rate(2w)/rate(in-process, same {os.cpu_count()} cores) = {vs:.2f} (target >= 0.8)")
        inproc = sorted((r["n"], r["compute_s"], r["seconds"]) for r in rows if r["workers"] == 0)
        base = inproc[0]
        print("time vs stations (in-process): " + ", ".join(
            f"{n}: {c:.1f} s compute ({c / base[1] * base[0] / n:.2f} x linear), "
            f"{t:.1f} s total" for n, c, t in inproc))

    if not a.skip_dem:
        print("\n| DEM build | points | seconds | peak RSS MiB | max abs diff vs untiled |")
        print("|---|---|---|---|---|")
        ref = None
        for n in [int(float(v)) for v in a.dem_points.split(",")]:
            laz = work / f"cloud_{n}.laz"
            if not laz.exists():
                make_cloud(laz, n)
            out = work / f"dem_{n}.tif"
            r = child("_child_dem", laz, out, True, a.dem_tile)
            diff = ""
            if ref is None:
                ref = work / f"dem_{n}_ref.tif"
                rr = child("_child_dem", laz, ref, False, a.dem_tile)
                from gisvis.rasterio_io import read_raster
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
