"""Benchmark: points -> 0.5 m TIN DSM, gisvis vs scipy and gdal_grid, side by side.

Run ``python benchmarks/bench_dem.py`` (``--sizes 1e5,1e6,5e6``, ``--repeat``,
``--peer-max``, ``--delaunay``).  Every timing includes the Delaunay
triangulation and the rasterization of the whole grid; inputs are in RD New
range coordinates (x ~ 85 km, y ~ 447 km) like the Delft AHN3 tiles.

Inputs:
* ``lidar``: a jittered grid of 4 points/m^2 (airborne LiDAR-like, scan order);
* ``random``: the same number of uniform random points over the same square.

Peers: scipy ``LinearNDInterpolator`` (qhull; on locally shifted coordinates)
and ``gdal_grid -a linear`` (when on PATH; its CSV/VRT input is written before
the clock starts).  Ratios are peer time / gisvis time, from the same run.
``--delaunay`` also times the triangulation alone with several options.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

X0, Y0 = 85_000.0, 447_000.0


def make_points(kind: str, n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    side = np.sqrt(n / 4.0)  # 4 points per m^2
    if kind == "lidar":
        k = int(np.ceil(np.sqrt(n)))
        step = side / k
        gx, gy = np.meshgrid(np.arange(k) * step, np.arange(k) * step)
        x = (gx.ravel() + rng.random(k * k) * step)[:n]
        y = (gy.ravel() + rng.random(k * k) * step)[:n]
    else:
        x = rng.random(n) * side
        y = rng.random(n) * side
    z = 5 + 10 * np.sin(x / 20) * np.cos(y / 15) + rng.normal(0, 0.1, n)
    # LAS-like 1 mm quantisation
    return np.round(X0 + x, 3), np.round(Y0 + y, 3), np.round(z, 3)


def best_of(fn, repeat):
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def run_gisvis(x, y, z, workers):
    from gisvis.dem import points_to_dem
    return points_to_dem((x, y, z), res_m=0.5, workers=workers)


def run_scipy(x, y, z, grid):
    """qhull Delaunay + find_simplex + barycentric weights: LinearNDInterpolator's algorithm.

    (``LinearNDInterpolator.__call__`` itself took 39 s for 1e5 cells on scipy 1.17 here,
    a pathological point-location walk, so its building blocks are timed instead.)
    """
    from scipy.spatial import Delaunay
    ox, oy = grid.x0, grid.y_top - grid.height * grid.res
    xs, ys = grid.cell_centers()
    cx, cy = np.meshgrid(xs - ox, ys - oy)
    q = np.column_stack((cx.ravel(), cy.ravel()))
    tri = Delaunay(np.column_stack((x - ox, y - oy)))
    s = tri.find_simplex(q)
    t = tri.transform[s]
    b = np.einsum("nij,nj->ni", t[:, :2], q - t[:, 2])
    w = np.column_stack((b, 1 - b.sum(1)))
    out = (w * z[tri.simplices[s]]).sum(1)
    out[s < 0] = np.nan
    return out.reshape(grid.shape)


def run_qhull(x, y, grid):
    """scipy's Delaunay alone (the triangulation inside LinearNDInterpolator)."""
    from scipy.spatial import Delaunay
    ox, oy = grid.x0, grid.y_top - grid.height * grid.res
    return Delaunay(np.column_stack((x - ox, y - oy)))


def prepare_gdal(x, y, z, grid, folder):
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
    return ["gdal_grid", "-q", "-a", "linear:radius=0:nodata=-9999", "-txe", "0",
            repr(grid.width * grid.res), "-tye", repr(grid.height * grid.res), "0",
            "-outsize", str(grid.width), str(grid.height), "-ot", "Float32", "-l", "pts",
            str(vrt), str(out)], out


def run_gdal(cmd, out):
    import rasterio
    if out.exists():
        out.unlink()
    subprocess.run(cmd, check=True, capture_output=True)
    with rasterio.open(out) as src:
        a = src.read(1).astype(float)
    a[a == -9999] = np.nan
    return a


def max_diff(a, b):
    both = np.isfinite(a) & np.isfinite(b)
    return float(np.max(np.abs(a[both] - b[both]))) if both.any() else float("nan")


def morton_order(u, v):
    q = np.column_stack((u, v))
    q = ((q - q.min(0)) / max(np.ptp(q, 0).max(), 1e-12) * 65535).astype(np.uint64)

    def spread(a):
        a = (a | (a << np.uint64(16))) & np.uint64(0x0000FFFF0000FFFF)
        a = (a | (a << np.uint64(8))) & np.uint64(0x00FF00FF00FF00FF)
        a = (a | (a << np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
        a = (a | (a << np.uint64(2))) & np.uint64(0x3333333333333333)
        return (a | (a << np.uint64(1))) & np.uint64(0x5555555555555555)

    return np.argsort(spread(q[:, 0]) | (spread(q[:, 1]) << np.uint64(1)), kind="stable")


def delaunay_options(x, y, repeat):
    """Time the triangulation alone with several tools and switches."""
    from concurrent.futures import ThreadPoolExecutor

    from scipy.spatial import Delaunay
    from triangle.core import triang

    u = x - x.min()
    v = y - y.min()
    pts = np.column_stack((u, v))
    rows = []
    for sw in ("Qz", "QzNBP", "QzNBPn", "QzNBPni", "QzNBPnF"):
        rows.append((f"Triangle '{sw}'", best_of(lambda: triang({"pointlist": pts}, sw), repeat)[0]))
    t_sort, order = best_of(lambda: morton_order(u, v), repeat)
    ps = np.ascontiguousarray(pts[order])
    t_tri = best_of(lambda: triang({"pointlist": ps}, "QzNBPn"), repeat)[0]
    rows.append(("Triangle 'QzNBPn' on Morton-sorted input (sort + tri)", t_sort + t_tri))
    half = u < np.median(u)
    a, b = np.ascontiguousarray(pts[half]), np.ascontiguousarray(pts[~half])
    with ThreadPoolExecutor(2) as ex:
        t = best_of(lambda: list(ex.map(lambda p: triang({"pointlist": p}, "QzNBPn"), (a, b))),
                    repeat)[0]
    rows.append(("Triangle, two halves in two threads (GIL held?)", t))
    rows.append(("Triangle, one half alone", best_of(lambda: triang({"pointlist": a}, "QzNBPn"),
                                                   repeat)[0]))
    rows.append(("scipy Delaunay 'Qbb Qc Qz Q12'",
                 best_of(lambda: Delaunay(pts, qhull_options="Qbb Qc Qz Q12"), 1)[0]))
    rows.append(("scipy Delaunay 'Qbb Qz Q12' (no Qc)",
                 best_of(lambda: Delaunay(pts, qhull_options="Qbb Qz Q12"), 1)[0]))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="1e5,1e6,5e6", help="comma-separated point counts")
    ap.add_argument("--kinds", default="lidar,random")
    ap.add_argument("--repeat", type=int, default=3, help="best of N (1 above 2e6 points)")
    ap.add_argument("--peer-max", type=float, default=1e6,
                    help="run the (slow) peers only up to this many points")
    ap.add_argument("--scipy-full-max", type=float, default=1e5,
                    help="full scipy interpolation only up to this many points (its point "
                         "location is very slow on scipy 1.17); above, only its Delaunay is timed")
    ap.add_argument("--no-gdal", action="store_true")
    ap.add_argument("--delaunay", action="store_true", help="also time Delaunay options at 1e6")
    args = ap.parse_args(argv)
    sizes = [int(float(s)) for s in args.sizes.split(",")]
    have_gdal = shutil.which("gdal_grid") is not None and not args.no_gdal

    from gisvis.dem import points_to_dem
    x, y, z = make_points("lidar", 2000)
    points_to_dem((x, y, z))  # compile / load the numba cache
    points_to_dem((x, y, z), workers=2)

    print(f"# bench_dem: 0.5 m TIN DSM; {os.cpu_count()} CPUs; load avg "
          f"{os.getloadavg()[0]:.2f}; python {sys.version.split()[0]}")
    head = (f"{'input':>7} {'points':>9} {'cells':>9} | {'gisvis 1p':>9} {'gisvis 2p':>9} | "
            f"{'scipy full':>10} {'x':>6} {'maxdiff':>8} | {'qhull only':>10} {'x':>6} | "
            f"{'gdal_grid':>9} {'x':>6} {'maxdiff':>8}")
    print(head)
    print("-" * len(head))
    for n in sizes:
        for kind in args.kinds.split(","):
            x, y, z = make_points(kind, n)
            rep = args.repeat if n <= 2_000_000 else 1
            t1, (d1, grid) = best_of(lambda: run_gisvis(x, y, z, 1), rep)
            t2, (d2, _) = best_of(lambda: run_gisvis(x, y, z, 2), rep)
            assert np.array_equal(d1, d2, equal_nan=True)
            best = min(t1, t2)
            ts = tg = tq = float("nan")
            ds = dg = float("nan")
            if n <= args.peer_max:
                from gisvis.dem import dedup_points
                ux, uy, uz = dedup_points(x, y, z)  # same points for every tool
                if n <= args.scipy_full_max:
                    ts, ref = best_of(lambda: run_scipy(ux, uy, uz, grid), 1)
                    ds = max_diff(d1, ref)
                tq = best_of(lambda: run_qhull(ux, uy, grid), 1)[0]
                if have_gdal:
                    with tempfile.TemporaryDirectory() as tmp:
                        cmd, out = prepare_gdal(ux, uy, uz, grid, tmp)
                        tg, ga = best_of(lambda: run_gdal(cmd, out), 1)
                        dg = max_diff(d1.astype(np.float32), ga)
            print(f"{kind:>7} {n:>9,d} {grid.width * grid.height:>9,d} | {t1:>8.3f}s "
                  f"{t2:>8.3f}s | {ts:>9.2f}s {ts / best:>5.1f}x {ds:>8.1e} | "
                  f"{tq:>9.2f}s {tq / best:>5.1f}x | "
                  f"{tg:>8.2f}s {tg / best:>5.1f}x {dg:>8.1e}", flush=True)
    print("x = peer time / best gisvis time; maxdiff = max |peer - gisvis| over cells both "
          "fill (gdal_grid writes Float32).  'scipy full' = qhull Delaunay + find_simplex + "
          "barycentric (LinearNDInterpolator's algorithm); 'qhull only' = its triangulation, "
          "a lower bound for any scipy-based TIN raster.  1p/2p = gisvis with 1 or 2 processes.")

    if args.delaunay:
        x, y, _ = make_points("lidar", 1_000_000)
        xr, yr, _ = make_points("random", 1_000_000)
        print("\n# Delaunay alone, 1e6 points (seconds, best of", args.repeat, ")")
        a = delaunay_options(x, y, args.repeat)
        b = delaunay_options(xr, yr, args.repeat)
        print(f"{'option':<58} {'lidar':>7} {'random':>7}")
        for (name, ta), (_, tb) in zip(a, b):
            print(f"{name:<58} {ta:>7.3f} {tb:>7.3f}")


if __name__ == "__main__":
    main()
