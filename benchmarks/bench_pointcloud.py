"""Benchmark: point-cloud filters and window reads, gisvis against a baseline, side by side.

Run ``python benchmarks/bench_pointcloud.py`` (``--n 1e6``; ``--repeat 3``).  Inputs are the
real AHN3 tile ``../shared/data/lidar/ahn3_cropped_2.laz`` (208,432 points), repeated on a
grid of shifted copies to ``--n`` points (RD New, 1 mm quantisation), written once as LAZ
and as COPC (tests/helpers/copc_writer.py; laspy cannot write COPC).  Rows:

* **outlier filter** (k = 8, 2 sigma, PDAL's statistical method): gisvis
  :func:`gisvis.pointcloud.filters.outlier_mask` (cKDTree, all cores, blocks) against the
  same computation as one single-threaded cKDTree query of all points;
* **window read**, a window of about 1/16 of the area: gisvis ``read_points(bounds=)`` on the
  COPC file (only the octree nodes the window meets) against the same call on the LAZ file
  (every chunk decompressed, then cropped);
* **whole command** ``gisvis dem build --bounds`` (fresh process: start-up, read, build,
  GeoTIFF) on the COPC file against the LAZ file; ``cold`` is the first run, ``warm`` the
  best of ``--repeat``;
* **noise filter cost**: ``dem build`` in process with the default filters (noise classes
  dropped) against ``keep_noise=True`` (nothing to drop in AHN3: the check's own cost).

Every time is the best of ``--repeat``; ``x`` is baseline / gisvis.  The machine may be
shared: the load average is printed before and after.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SRC = REPO.parent / "shared" / "data" / "lidar" / "ahn3_cropped_2.laz"


def best(f, repeat):
    t = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        t.append(time.perf_counter() - t0)
    return min(t)


def make_inputs(n, d):
    import laspy
    import pyproj

    sys.path.insert(0, str(REPO / "tests" / "helpers"))
    from copc_writer import write_copc

    src = laspy.read(str(SRC))
    x, y, z = np.asarray(src.x), np.asarray(src.y), np.asarray(src.z)
    cls = np.asarray(src.classification)
    w, h = x.max() - x.min() + 1, y.max() - y.min() + 1
    k = int(np.ceil(n / x.size))
    side = int(np.ceil(np.sqrt(k)))
    xs, ys = [], []
    for i in range(k):
        xs.append(x + (i % side) * w)
        ys.append(y + (i // side) * h)
    X, Y = np.concatenate(xs)[:n], np.concatenate(ys)[:n]
    Z, C = np.tile(z, k)[:n], np.tile(cls, k)[:n]
    rd = pyproj.CRS("EPSG:28992")
    hdr = laspy.LasHeader(version="1.4", point_format=6)
    hdr.scales, hdr.offsets = [0.001] * 3, [85000.0, 447000.0, 0.0]
    hdr.add_crs(rd)
    las = laspy.LasData(hdr)
    las.x, las.y, las.z, las.classification = X, Y, Z, C
    laz = d / "cloud.laz"
    las.write(str(laz))
    copc = d / "cloud.copc.laz"
    write_copc(copc, X, Y, Z, C, scales=np.array([0.001] * 3),
               offsets=np.array([85000.0, 447000.0, 0.0]), wkt=rd.to_wkt(), max_level=4)
    x0, y0, x1, y1 = X.min(), Y.min(), X.max(), Y.max()
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    win = (cx - (x1 - x0) / 8, cy - (y1 - y0) / 8, cx + (x1 - x0) / 8, cy + (y1 - y0) / 8)
    return laz, copc, (X, Y, Z), tuple(float(v) for v in win)


def single_thread_outliers(x, y, z, k=8, std=2.0):
    from scipy.spatial import cKDTree

    p = np.column_stack((x, y, z))
    p -= p.mean(axis=0)
    d, _ = cKDTree(p).query(p, k=k + 1, workers=1)
    m = d.sum(axis=1) / k
    return m > m.mean() + std * m.std(ddof=1)


def cmd(args):
    t0 = time.perf_counter()
    subprocess.run([str(Path(sys.executable).parent / "gisvis"), *args], check=True,
                   capture_output=True)
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=float, default=1e6)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    from gisvis.dem import build_dem
    from gisvis.pointcloud import read_points
    from gisvis.pointcloud.filters import outlier_mask

    print(f"load average before: {os.getloadavg()}, cores: {os.cpu_count()}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        laz, copc, (x, y, z), win = make_inputs(int(a.n), d)
        n = x.size
        sub = slice(0, n)
        assert np.array_equal(outlier_mask(x[sub], y[sub], z[sub]),
                              single_thread_outliers(x[sub], y[sub], z[sub]))
        t_g = best(lambda: outlier_mask(x, y, z), a.repeat)
        t_b = best(lambda: single_thread_outliers(x, y, z), a.repeat)
        rows.append((f"outlier filter, {n:.0e} pts", "cKDTree 1 thread", t_g, t_b))

        n_win = len(read_points(copc, bounds=win))
        assert n_win == len(read_points(laz, bounds=win))
        t_g = best(lambda: read_points(copc, bounds=win), a.repeat)
        t_b = best(lambda: read_points(laz, bounds=win), a.repeat)
        rows.append((f"window read, {n_win} of {n} pts", "LAZ read + crop", t_g, t_b))

        bflag = ",".join(f"{v:.3f}" for v in win)
        for name, src in (("copc", copc), ("laz", laz)):
            for i in range(a.repeat):
                out = d / f"{name}{i}.tif"
                t = cmd(["dem", "build", str(src), "-o", str(out), "--bounds", bflag, "--quiet"])
                if i == 0:
                    cold = t
                    warm = np.inf
                else:
                    warm = min(warm, t)
            if name == "copc":
                g = (cold, warm)
            else:
                b = (cold, warm)
        rows.append(("dem build --bounds (cold)", "same on LAZ", g[0], b[0]))
        rows.append(("dem build --bounds (warm)", "same on LAZ", g[1], b[1]))

        t_g = best(lambda: build_dem(laz, d / "f.tif", overwrite=True, quiet=True,
                                     bounds=win), a.repeat)
        t_b = best(lambda: build_dem(laz, d / "k.tif", overwrite=True, quiet=True,
                                     bounds=win, keep_noise=True), a.repeat)
        rows.append(("build_dem, noise filter on", "keep_noise=True", t_g, t_b))

    print(f"\n| task | gisvis s | baseline | baseline s | x (baseline/gisvis) |")
    print("|---|---:|---|---:|---:|")
    for task, base, tg, tb in rows:
        print(f"| {task} | {tg:.3f} | {base} | {tb:.3f} | {tb / tg:.2f} |")
    print(f"\nload average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
