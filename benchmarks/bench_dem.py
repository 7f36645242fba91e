"""Benchmark: point cloud -> 0.5 m TIN DSM; gisvis against the floor (Triangle) and the peers.

Run ``python benchmarks/bench_dem.py`` (default sizes 1e5, 1e6, 5e6, 2e7), ``--quick``
(1e5, 1e6) or ``--sizes 1e6,5e6``; ``--kinds lidar,photo``.  For every size and kind, side
by side in one run:

* **gisvis cmd**: the whole command ``gisvis dem build IN.las -o OUT.tif`` in a fresh
  process (start-up, LAS read, build, tiled GeoTIFF write); ``cold`` is its first run
  (file cache cold for the new input), ``warm`` the best of ``--repeat``;
* **gisvis in-proc**: :func:`gisvis.dem.points_to_dem` on the points in memory (a
  warmed process), best of ``--repeat``; peak RSS of that process and its forked workers;
  also its CPU seconds (workers included), which a loaded machine distorts less;
* **Triangle**: Shewchuk's Triangle alone (the python package ``triangle``, its core call
  with switches ``QzNBP``: no copies back, the fastest) on the same deduplicated points
  in the same local frame: the floor of any linear-TIN DSM;
* **gdal_grid** ``-a linear`` (CSV/VRT input written before the clock; up to ``--gdal-max``
  points, it takes minutes above);
* **whitebox-workflows** ``lidar_tin_gridding`` on the same LAS file (up to
  ``--whitebox-max``);
* **PDAL** (``pdal`` on PATH: ``filters.delaunay`` + ``filters.faceraster`` +
  ``writers.raster``), where it is available.

Ratios: ``cmd/T`` and ``in/T`` are gisvis over Triangle (the targets of issue #18: <= 1.2
and < 0.8); for a peer, ``x`` is peer time / gisvis whole-command time.  ``maxdiff`` is the
largest |gdal_grid - gisvis| over cells both fill (gdal_grid writes Float32).

Inputs (RD New coordinates, x ~ 85 km, y ~ 447 km, 1 mm LAS quantisation):

* ``lidar``: airborne-LiDAR-like, 4 points/m^2 on a jittered grid (scan order), flat
  roofs 6-18 m high on a grid of blocks (28 m houses on 40 m blocks), 5 % extra points
  on the walls;
* ``photo``: photogrammetric-like, 25 points/m^2 uniformly random, a smooth surface with
  5 cm noise and 1 % outliers (sigma 2 m) above and below.

The machine this runs on may be shared: the header prints the load average before and the
table a column with it at the end of each row.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

X0, Y0 = 85_000.0, 447_000.0
REPO = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- inputs

def lidar_points(n: int, seed: int = 0):
    """LiDAR-like: jittered 4 pt/m^2 grid, flat roofs on a grid of blocks, wall points."""
    rng = np.random.default_rng(seed)
    n_wall = n // 20
    n_g = n - n_wall
    side = np.sqrt(n_g / 4.0)
    k = int(np.ceil(np.sqrt(n_g)))
    step = side / k
    gx, gy = np.meshgrid(np.arange(k) * step, np.arange(k) * step)
    x = (gx.ravel() + rng.random(k * k) * step)[:n_g]
    y = (gy.ravel() + rng.random(k * k) * step)[:n_g]
    blk, bld = 40.0, 28.0
    bi, bj = np.floor(x / blk), np.floor(y / blk)
    fx, fy = x - bi * blk, y - bj * blk
    roof = (fx > 6) & (fx < 6 + bld) & (fy > 6) & (fy < 6 + bld)
    z = 0.02 * x + rng.normal(0, 0.03, n_g) + np.where(roof, 6 + 3 * ((bi * 7 + bj * 13) % 5), 0)
    nb = int(side // blk) + 1
    wi, wj = rng.integers(0, nb, n_wall).astype(float), rng.integers(0, nb, n_wall).astype(float)
    t, e = rng.random(n_wall) * bld, rng.integers(0, 4, n_wall)
    wx = wi * blk + 6 + np.where(e == 0, 0, np.where(e == 1, bld, t)) + rng.normal(0, 0.05, n_wall)
    wy = wj * blk + 6 + np.where(e == 2, 0, np.where(e == 3, bld, t)) + rng.normal(0, 0.05, n_wall)
    wz = 0.02 * wx + rng.random(n_wall) * (6 + 3 * ((wi * 7 + wj * 13) % 5))
    keep = (wx >= 0) & (wx <= side) & (wy >= 0) & (wy <= side)
    x, y, z = (np.concatenate((a, b[keep])) for a, b in ((x, wx), (y, wy), (z, wz)))
    return np.round(X0 + x, 3), np.round(Y0 + y, 3), np.round(z, 3)


def photo_points(n: int, seed: int = 0):
    """Photogrammetric-like: 25 pt/m^2 random, 5 cm noise, 1 % outliers (sigma 2 m)."""
    rng = np.random.default_rng(seed)
    side = np.sqrt(n / 25.0)
    x, y = rng.random(n) * side, rng.random(n) * side
    z = 5 + 10 * np.sin(x / 20) * np.cos(y / 15) + rng.normal(0, 0.05, n)
    out = rng.random(n) < 0.01
    z[out] += rng.normal(0, 2.0, int(out.sum()))
    return np.round(X0 + x, 3), np.round(Y0 + y, 3), np.round(z, 3)


KINDS = {"lidar": lidar_points, "photo": photo_points}


def write_las(path, x, y, z):
    from gisvis.pointcloud import PointCloud, write_las as _write

    _write(path, PointCloud(x, y, z, "EPSG:28992"), overwrite=True)
    import laspy  # the points as stored (1 mm), which every tool then reads

    las = laspy.read(str(path))
    return np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)


# --------------------------------------------------------------------------- timed runs

# In-process timings run in a child process so its peak memory is its own.
_INPROC = textwrap.dedent("""
    import json, resource, sys, time
    import numpy as np
    from gisvis.dem import points_to_dem, dedup_points
    from gisvis.dem.build import aligned_grid
    d = np.load(sys.argv[1]); x, y, z = d["x"], d["y"], d["z"]; repeat = int(sys.argv[2])
    w = None if sys.argv[3] == "auto" else int(sys.argv[3])
    points_to_dem((x[:3000], y[:3000], z[:3000]))             # load the compiled kernels
    points_to_dem((x[:400000], y[:400000], z[:400000]), workers=w)
    def cpu():  # this process and its (joined) forked workers, seconds
        s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime
    best = best_cpu = np.inf
    for _ in range(repeat):
        c0 = cpu(); t = time.perf_counter(); dem, grid = points_to_dem((x, y, z), workers=w)
        best = min(best, time.perf_counter() - t); best_cpu = min(best_cpu, cpu() - c0)
    # gisvis' peak, before Triangle runs.  VmHWM, not ru_maxrss: after exec the latter
    # still holds the peak of the (forked) bench process that started this one.
    try:
        me = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM"))
    except (OSError, StopIteration):
        me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    ch = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    np.save(sys.argv[4], dem)
    ux, uy, _ = dedup_points(x, y, z)
    pts = np.column_stack((ux - grid.x0, uy - (grid.y_top - grid.height * grid.res)))
    from triangle.core import triang
    tri = tri_cpu = np.inf
    for _ in range(repeat):
        c0 = cpu(); t = time.perf_counter(); triang({"pointlist": pts}, "QzNBP")
        tri = min(tri, time.perf_counter() - t); tri_cpu = min(tri_cpu, cpu() - c0)
    print(json.dumps({"inproc": best, "triangle": tri, "cells": int(dem.size),
                      "inproc_cpu": best_cpu, "triangle_cpu": tri_cpu,
                      "rss_mb": max(me, ch) / 1024}))
""")


def run_inproc(x, y, z, folder, repeat, workers):
    npz = Path(folder) / "pts.npz"
    np.savez(npz, x=x, y=y, z=z)
    out = Path(folder) / "dem.npy"
    r = subprocess.run([sys.executable, "-c", _INPROC, str(npz), str(repeat), workers, str(out)],
                       capture_output=True, text=True, check=True)
    res = json.loads(r.stdout.strip().splitlines()[-1])
    res["dem"] = np.load(out)
    return res


def gisvis_cmd(las, tif, workers):
    exe = Path(sys.executable).with_name("gisvis")
    cmd = [str(exe) if exe.exists() else "gisvis", "dem", "build", str(las), "-o", str(tif),
           "--overwrite", "--quiet"]
    if workers != "auto":
        cmd += ["--workers", workers]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t


def read_tif(path):
    import rasterio

    with rasterio.open(path) as src:
        a = src.read(1).astype(float)
        a[a == src.nodata] = np.nan
    return a


def gdal_linear(x, y, z, grid, folder):
    ox, oy = grid.x0, grid.y_top - grid.height * grid.res
    csv = Path(folder) / "pts.csv"
    np.savetxt(csv, np.column_stack((x - ox, y - oy, z)), delimiter=",", header="x,y,z",
               comments="", fmt="%.4f")
    vrt = Path(folder) / "pts.vrt"
    vrt.write_text('<OGRVRTDataSource><OGRVRTLayer name="pts"><SrcDataSource>' + str(csv)
                   + '</SrcDataSource><GeometryType>wkbPoint</GeometryType><GeometryField '
                   'encoding="PointFromColumns" x="x" y="y" z="z"/></OGRVRTLayer>'
                   '</OGRVRTDataSource>')
    out = Path(folder) / "gdal.tif"
    cmd = ["gdal_grid", "-q", "-a", "linear:radius=0:nodata=-9999", "-txe", "0",
           repr(grid.width * grid.res), "-tye", repr(grid.height * grid.res), "0",
           "-outsize", str(grid.width), str(grid.height), "-ot", "Float32", "-l", "pts",
           str(vrt), str(out)]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t, read_tif(out)


def whitebox_tin(las, folder):
    try:
        import whitebox_workflows as wbw
    except Exception:
        return None
    wbe = wbw.WbEnvironment()
    wbe.verbose = False
    out = Path(folder) / "wb.tif"
    t = time.perf_counter()
    wbe.lidar.interpolation_gridding.lidar_tin_gridding(
        input=str(las), resolution=0.5, output=str(out), interpolation_parameter="elevation",
        returns_included="all")
    dt = time.perf_counter() - t
    return dt if out.exists() else None


def pdal_tin(las, folder):
    if shutil.which("pdal") is None:
        return None
    pipe = Path(folder) / "pdal.json"
    pipe.write_text(json.dumps([str(las), {"type": "filters.delaunay"},
                                {"type": "filters.faceraster", "resolution": 0.5},
                                {"type": "writers.raster", "filename": str(Path(folder) / "p.tif")}]))
    t = time.perf_counter()
    subprocess.run(["pdal", "pipeline", str(pipe)], check=True, capture_output=True)
    return time.perf_counter() - t


def max_diff(a, b):
    both = np.isfinite(a) & np.isfinite(b)
    return float(np.max(np.abs(a[both] - b[both]))) if both.any() else float("nan")


# --------------------------------------------------------------------------- main

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="1e5,1e6,5e6,2e7", help="comma-separated point counts")
    ap.add_argument("--quick", action="store_true", help="sizes 1e5 and 1e6 only")
    ap.add_argument("--kinds", default="lidar,photo")
    ap.add_argument("--repeat", type=int, default=3, help="best of N (1 above 2e6 points)")
    ap.add_argument("--workers", default="auto", help="gisvis --workers (default: its own)")
    ap.add_argument("--gdal-max", type=float, default=1e6,
                    help="run gdal_grid up to this many points (it takes minutes above)")
    ap.add_argument("--whitebox-max", type=float, default=5e6)
    args = ap.parse_args(argv)
    sizes = [100_000, 1_000_000] if args.quick else [int(float(s)) for s in args.sizes.split(",")]
    have_gdal = shutil.which("gdal_grid") is not None
    try:
        import whitebox_workflows  # noqa: F401
        have_wb = True
    except Exception:
        have_wb = False
    have_pdal = shutil.which("pdal") is not None

    print(f"# bench_dem: 0.5 m TIN DSM; {os.cpu_count()} CPUs; load average "
          f"{' '.join(f'{v:.1f}' for v in os.getloadavg())}; python {sys.version.split()[0]}; "
          f"gisvis --workers {args.workers}")
    head = (f"{'input':>5} {'points':>10} {'cells':>10} | {'cmd cold':>8} {'cmd':>7} "
            f"{'in-proc':>7} {'peak MB':>7} | {'Triangle':>8} {'cmd/T':>5} {'in/T':>5} | "
            f"{'gdal_grid':>9} {'x':>5} {'maxdiff':>7} | {'whitebox':>8} {'x':>5} | "
            f"{'PDAL':>6} {'x':>5} | {'in CPU':>6} {'T CPU':>6} {'/':>5} | {'load':>4}")
    print(head)
    print("-" * len(head), flush=True)
    skipped = []
    for n in sizes:
        for kind in args.kinds.split(","):
            rep = args.repeat if n <= 2_000_000 else 1
            with tempfile.TemporaryDirectory(dir=os.environ.get("BENCH_TMP")) as tmp:
                las = Path(tmp) / f"{kind}.las"
                x, y, z = write_las(las, *KINDS[kind](n))
                tif = Path(tmp) / "gisvis.tif"
                cold = gisvis_cmd(las, tif, args.workers)
                warm = min([cold] + [gisvis_cmd(las, tif, args.workers) for _ in range(rep - 1)])
                ours = read_tif(tif)
                r = run_inproc(x, y, z, tmp, rep, args.workers)
                assert np.array_equal(np.isnan(r["dem"]), np.isnan(ours))
                tri = r["triangle"]
                tg = dg = tw = tp = float("nan")
                if have_gdal and n <= args.gdal_max:
                    from gisvis.dem import dedup_points
                    from gisvis.grid import aligned_grid
                    grid = aligned_grid(x.min(), y.min(), x.max(), y.max(), 0.5)
                    ux, uy, uz = dedup_points(x, y, z)
                    tg, ga = gdal_linear(ux, uy, uz, grid, tmp)
                    dg = max_diff(r["dem"].astype(np.float32), ga)
                elif have_gdal:
                    skipped.append(f"gdal_grid at {n:.0e} {kind}")
                if have_wb and n <= args.whitebox_max:
                    tw = whitebox_tin(las, tmp) or float("nan")
                elif have_wb:
                    skipped.append(f"whitebox at {n:.0e} {kind}")
                if have_pdal:
                    tp = pdal_tin(las, tmp) or float("nan")
            print(f"{kind:>5} {n:>10,d} {r['cells']:>10,d} | {cold:>7.2f}s {warm:>6.2f}s "
                  f"{r['inproc']:>6.2f}s {r['rss_mb']:>7.0f} | {tri:>7.2f}s {warm / tri:>5.2f} "
                  f"{r['inproc'] / tri:>5.2f} | {tg:>8.2f}s {tg / warm:>5.1f} {dg:>7.1e} | "
                  f"{tw:>7.2f}s {tw / warm:>5.1f} | {tp:>5.1f}s {tp / warm:>5.1f} | "
                  f"{r['inproc_cpu']:>5.2f}s {r['triangle_cpu']:>5.2f}s "
                  f"{r['inproc_cpu'] / r['triangle_cpu']:>5.2f} | "
                  f"{os.getloadavg()[0]:>4.1f}", flush=True)
    print("cmd = whole `gisvis dem build` (fresh process: start-up, read LAS, build, write "
          "GeoTIFF), cold = its first run, else best of --repeat; in-proc = points_to_dem in a "
          "warm process; peak MB = peak RSS of that process or of one of its forked workers (shared pages counted in each); Triangle = "
          "its core call 'QzNBP' alone on the same deduplicated points; cmd/T, in/T = gisvis "
          "over Triangle; x = peer time / gisvis cmd time; in CPU / T CPU = CPU seconds of the "
          "in-process build (with its workers) and of Triangle, steadier than wall time on a "
          "loaded machine; nan = not run.")
    if not have_pdal:
        print("PDAL: not available here (no `pdal` on PATH, python module not importable).")
    if skipped:
        print("skipped (minutes each; raise --gdal-max / --whitebox-max): " + ", ".join(skipped))


if __name__ == "__main__":
    main()
