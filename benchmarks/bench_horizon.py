"""Benchmark of the horizon engine against the brute-force reference (and GRASS).

Run:  python benchmarks/bench_horizon.py [--quick]

Each figure of the new (pruned) engine is printed beside the previous
kernels, which stay callable through the private ``_fast=False`` switch of
``horizon_arrays`` / ``horizon_grid`` (same results; the tests check it).

Single stations and batches are timed through the public API after
compilation, both one-shot (``compute_horizon((dsm, grid), x, y)``: every call
validates, crops the window and prepares it) and on a held
``HorizonEngine((dsm, grid))`` (built once, its build time printed; it holds
the DSM copy, its block maxima, nodata list and pyproj objects; every call
still validates its options and station and builds the SkyMask).  On the
campus scene the single station cycles over ``gisvis.sample.campus_stations()``;
elsewhere over random street points.  ``horizon_batch`` is timed end to end
(stations file -> GeoPackage) with its compute share.

``--batch`` prints only the table of ``gisvis horizon batch`` on the synthetic
1 km city of issue #20: compute-only rate, whole-command rate and bytes per
station for GPKG and GeoParquet, default (compact) and all layers, beside
another checkout's ("today", ``--baseline ROOT``).

Scenes: the sample scene (``sample_dem/campus_dsm.tif``) or, while it does not
exist, a synthetic 600 x 600 0.5 m DSM with buildings; Göteborg (1 m) and a
0.5 m Delft DSM built from AHN3 points (per-cell maximum), when
``../shared/data`` is present.  Everything runs side by side in one process
and is printed as a table with ratios.  360 azimuths, 300 m, ray mode unless
noted.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gisvis.grid import Grid, to_crs  # noqa: E402
from gisvis.horizon import _reference as R  # noqa: E402
from gisvis.horizon import sweep as _sweep  # noqa: E402
from gisvis.horizon import (HorizonEngine, compute_horizon, horizon_arrays,  # noqa: E402
                            horizon_grid, load_dsm)

SHARED = ROOT.parent / "shared" / "data"


def synthetic(seed=0, n=600, res=0.5):
    rng = np.random.default_rng(seed)
    dsm = rng.uniform(0.0, 0.2, (n, n))
    for _ in range(150):
        r, c = rng.integers(0, n - 40, 2)
        dsm[r:r + rng.integers(10, 40), c:c + rng.integers(10, 40)] = rng.uniform(5, 30)
    return dsm, Grid(0.0, n * res, res, n, n, to_crs("EPSG:28992"))


def delft():
    from scipy import ndimage

    from gisvis.dem.build import points_to_dem
    from gisvis.pointcloud import read_points

    cloud = read_points(SHARED / "lidar" / "ahn3_cropped_1.laz", crs="EPSG:28992")
    # A quick 0.5 m DSM: highest point per cell (the DEM stage's "max" method),
    # holes filled from the nearest cell.
    dsm, g = points_to_dem(cloud, res_m=0.5, method="max")
    idx = ndimage.distance_transform_edt(np.isnan(dsm), return_distances=False,
                                         return_indices=True)
    return dsm[tuple(idx)], g


def scenes():
    """(name, (dsm, grid), GeoTIFF path or None, EPSG) of each available scene."""
    out = []
    campus = ROOT / "sample_dem" / "campus_dsm.tif"
    if campus.exists():
        out.append(("campus 0.5 m", load_dsm(campus), campus, "EPSG:5186"))
    else:
        out.append(("synthetic 600x600 0.5 m", synthetic(), None, None))
    gbg = SHARED / "dsm" / "goteborg_DSM.tif"
    if gbg.exists():
        out.append(("Goteborg 1 m", load_dsm(gbg), gbg, "EPSG:3007"))
    if (SHARED / "lidar" / "ahn3_cropped_1.laz").exists():
        out.append(("Delft 0.5 m", delft(), None, None))
    return out


def grass_seconds(tif, epsg, xs, ys, step_deg=1.0, max_distance_m=300.0):
    """Wall time of GRASS r.horizon point mode per station (import excluded), or None.

    All stations run in one GRASS session (one import); r.horizon takes one
    coordinate per call, so each station is one r.horizon run.
    """
    grass = shutil.which("grass")
    if grass is None or tif is None:
        return None
    import os
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        script = os.path.join(tmp, "run.sh")
        with open(script, "w") as fh:
            fh.write("#!/bin/bash\nset -e\n"
                     f"r.in.gdal input={tif} output=dsm -o --quiet\n"
                     "g.region raster=dsm\n")
            for x, y in zip(np.atleast_1d(xs), np.atleast_1d(ys)):
                fh.write("t0=$(date +%s.%N)\n"
                         f"r.horizon -d -c elevation=dsm coordinates={x},{y} step={step_deg} "
                         f"maxdistance={max_distance_m} file=- --quiet > /dev/null\n"
                         "t1=$(date +%s.%N)\n"
                         "echo SECONDS $t0 $t1\n")
        os.chmod(script, 0o755)
        out = subprocess.run([grass, "--tmp-location", epsg, "--exec", script],
                             capture_output=True, text=True, timeout=600)
    ts = [float(ln.split()[2]) - float(ln.split()[1]) for ln in out.stdout.splitlines()
          if ln.startswith("SECONDS")]
    return np.array(ts) if len(ts) == np.atleast_1d(xs).size else None


def whitebox_seconds(dsm, grid, xs, ys, max_distance_m=300.0):
    """Wall time per station of whitebox-workflows ``skyline_analysis`` (1 deg
    steps, eye 1.5 m above the DSM), all stations in one call on a raster read
    beforehand, or None when whitebox-workflows is not installed.

    It misreads compressed GeoTIFFs, so the DSM is first written uncompressed
    (excluded from the time, like the raster read).
    """
    try:
        import whitebox_workflows as wbw
    except ImportError:
        return None
    import tempfile

    import geopandas as gpd
    import shapely

    from gisvis.io.raster import write_raster

    with tempfile.TemporaryDirectory() as tmp:
        tif, pts = Path(tmp, "dsm.tif"), Path(tmp, "pts.shp")
        write_raster(tif, dsm, grid, compress="none")
        gpd.GeoDataFrame({"id": np.arange(len(xs))}, geometry=shapely.points(xs, ys),
                         crs=grid.crs).to_file(pts)
        env = wbw.WbEnvironment()
        env.verbose = False
        ras, vec = env.read_raster(str(tif)), env.read_vector(str(pts))
        t = time.perf_counter()
        env.skyline_analysis(ras, vec, max_dist=max_distance_m, observer_hgt_offset=1.5,
                             output_as_polygons=False, az_fraction=1.0,
                             output_path=str(Path(tmp, "sky.shp")),
                             report_path=str(Path(tmp, "report.html")))
        return (time.perf_counter() - t) / len(xs)


def street_points(dsm, grid, k, seed=1):
    """Random ground-level points (lowest 40 % of the heights) away from the border."""
    rng = np.random.default_rng(seed)
    lo = np.nanpercentile(dsm, 40)
    m = dsm <= lo
    b = max(2, int(0.15 * min(dsm.shape)))
    m[:b] = m[-b:] = False
    m[:, :b] = m[:, -b:] = False
    rr, cc = np.nonzero(m)
    i = rng.choice(rr.size, k)
    return (grid.x0 + (cc[i] + rng.uniform(0.05, 0.95, k)) * grid.res,
            grid.y_top - (rr[i] + rng.uniform(0.05, 0.95, k)) * grid.res)


def best_of(f, reps=3):
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return min(ts)


def cold_start(cache_dir=None):
    """(import s, first ray-mode s, first sector-mode s) in a fresh process.

    ``cache_dir``: an empty NUMBA_CACHE_DIR, i.e. compilation from scratch.
    """
    import os

    code = ("import time; t=time.perf_counter(); import numpy as np; "
            "from gisvis.grid import Grid, to_crs; from gisvis.horizon import compute_horizon; "
            "d=np.zeros((50,50)); g=Grid(0.,25.,.5,50,50,to_crs('EPSG:28992')); "
            "t1=time.perf_counter(); compute_horizon((d,g),12.3,12.4); t2=time.perf_counter(); "
            "compute_horizon((d,g),12.3,12.4,mode='sector'); t3=time.perf_counter(); "
            "print(t1-t, t2-t1, t3-t2)")
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = str(cache_dir)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True, env=env).stdout.split()
    return float(out[0]), float(out[1]), float(out[2])


def batch_end_to_end(tif, xs, ys, epsg):
    """(n, total s, compute s) of ``horizon_batch`` from a CSV to a GeoPackage."""
    import tempfile

    import pandas as pd

    from gisvis.batch.horizons import horizon_batch

    with tempfile.TemporaryDirectory() as tmp:
        csv = Path(tmp) / "stations.csv"
        pd.DataFrame({"id": [f"s{i}" for i in range(len(xs))], "x": xs, "y": ys}).to_csv(
            csv, index=False)
        best = None
        for rep in range(2):
            t = time.perf_counter()
            # the README's figures were taken with horizon_batch's former default tiling
            # (2 * max_distance_m blocks, 256 stations): kept so they stay comparable
            s = horizon_batch(tif, csv, Path(tmp) / f"out{rep}.gpkg", crs=epsg,
                              max_distance_m=300.0, block_size_m=600.0, chunk_size=256,
                              progress=False)
            tot = time.perf_counter() - t
            if best is None or tot < best[1]:
                best = (len(xs), tot, s.compute_seconds)
    return best


def grid_only(reps=3):
    """Candidate grids (+-30 m at 1 m, 3721 nodes, 360 azimuths, 300 m), one table.

    Per scene and centre: the plain gather over the shared offset table
    (``_fast=False``, the reference kernel), the same nodes through the
    per-station batch kernel (``horizon_arrays``), the seeded grid kernel
    (default), its ratios to both, and whether all three agree bit for bit
    (el, dist, edge).  Runs are interleaved so that load from other
    processes hits all of them.
    """
    print("candidate grid +-30 m at 1 m (3721 nodes), 360 azimuths, 300 m, ray mode; "
          f"best of {reps} interleaved runs")
    hdr = (f"{'scene':<22}{'centre':<8}{'plain gather':>14}{'per node':>11}{'seeded':>10}"
           f"{'x plain':>9}{'x node':>8}{'exact':>7}")
    print(hdr)
    print(f"{'':<30}{'nodes/s':>14}{'nodes/s':>11}{'nodes/s':>10}")
    print("-" * len(hdr))
    for name, (dsm, grid), _tif, _epsg in scenes():
        xs, ys = street_points(dsm, grid, 2000)
        centres = [("street", xs[1], ys[1])]  # the main table's grid centre
        if name.startswith("campus"):
            from gisvis.sample import campus_stations
            hr1 = [s for s in campus_stations() if s["station_id"] == "HR1"][0]
            centres.append(("HR1", hr1["x_m"], hr1["y_m"]))
        for label, x, y in centres:
            out = {}
            best = {}
            hg = horizon_grid((dsm, grid), x, y, half_width_m=30, spacing_m=1.0)
            xx, yy = np.meshgrid(hg.xs, hg.ys)

            def run(kind):
                if kind == "node":
                    out[kind] = horizon_arrays((dsm, grid), xx.ravel(), yy.ravel(),
                                               errors="mask")
                else:
                    out[kind] = horizon_grid((dsm, grid), x, y, half_width_m=30,
                                             spacing_m=1.0, _fast=kind == "seeded")

            horizon_grid((dsm, grid), x, y, half_width_m=1, _fast=False)  # warm up
            for i in range(reps):
                for kind in (("plain", "node", "seeded") if i == 0 else ("seeded",)):
                    best[kind] = min(best.get(kind, np.inf), best_of(lambda: run(kind), reps=1))
            n_az = out["seeded"].az_deg.size
            exact = all(np.array_equal(getattr(out["seeded"], f), getattr(out["plain"], f),
                                       equal_nan=True) for f in ("el_deg", "dist_m", "edge"))
            exact &= all(np.array_equal(getattr(out["seeded"], f).reshape(-1, n_az),
                                        out["node"][f], equal_nan=True)
                         for f in ("el_deg", "dist_m", "edge"))
            n = out["seeded"].valid.size
            print(f"{name:<22}{label:<8}{n / best['plain']:>14.0f}{n / best['node']:>11.0f}"
                  f"{n / best['seeded']:>10.0f}{best['plain'] / best['seeded']:>9.1f}"
                  f"{best['node'] / best['seeded']:>8.1f}{'yes' if exact else 'NO':>7}",
                  flush=True)


def city(n=2000, res=0.5, seed=0):
    """The synthetic 1 km x 1 km 0.5 m city of issue #20: boxes 5-30 m high on flat ground."""
    rng = np.random.default_rng(seed)
    dsm = rng.uniform(0.0, 0.2, (n, n))
    for _ in range(int(150 * (n / 600) ** 2)):
        r, c = rng.integers(0, n - 40, 2)
        dsm[r:r + rng.integers(10, 40), c:c + rng.integers(10, 40)] = rng.uniform(5, 30)
    return dsm, Grid(0.0, n * res, res, n, n, to_crs("EPSG:28992"))


def _cli_batch(root, tif, csv, out, extra=()):
    """(wall s, CPU s) of ``gisvis horizon batch`` in a fresh process run from ``root``."""
    import os
    import resource

    env = dict(os.environ, PYTHONPATH=str(root))
    cmd = [sys.executable, "-c", "import sys; from gisvis.cli.main import cli; "
           "sys.argv[0] = 'gisvis'; cli()", "horizon", "batch", str(tif), str(csv),
           "--crs", "EPSG:28992", "-o", str(out), "--quiet", *extra]
    if Path(out).exists():
        Path(out).unlink()
    c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    r = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t
    c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {r.stderr[-2000:]}")
    return dt, (c1.ru_utime + c1.ru_stime) - (c0.ru_utime + c0.ru_stime)


def batch_table(quick=False, baseline=None, reps=2):
    """``--batch``: horizon batch end to end on the city DSM (issue #20), ours beside today's.

    Compute-only: ``horizon_arrays`` on a held ``HorizonEngine`` of the whole DSM
    (in process, the kernel alone).  Whole command: ``gisvis horizon batch`` in a
    fresh process (start-up, DSM and station reads, windows, checkpoint, the
    written file), for GPKG and GeoParquet, the default (compact) layers and
    ``--layers all``.  Rates are marginal: ``(n2 - n1) / (t2 - t1)`` between a
    small and a large station list, so start-up and fixed costs cancel; bytes per
    station are the large run's file size / n2.  ``baseline``: the root of
    another checkout (e.g. ``git archive <rev>``) whose ``horizon batch`` (five
    layers, no compact form) runs the same lists, interleaved with ours.  Every
    run is repeated ``reps`` times, all configurations interleaved, and the
    best wall time kept; the CPU time (all threads, from the child's rusage)
    is far less sensitive to other load on a shared machine: ``CPU us/st`` is
    its marginal per station, the same for the engine alone.
    """
    import os
    import tempfile

    import pandas as pd

    n1, n2 = (300, 1500) if quick else (1000, 5000)
    dsm, grid = city()
    from gisvis.io.raster import write_raster
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        tif = tmp / "city.tif"
        write_raster(tif, dsm.astype(np.float32), grid)
        xs, ys = street_points(dsm, grid, n2, seed=7)
        csvs = {}
        for n in (n1, n2):
            csvs[n] = tmp / f"st{n}.csv"
            pd.DataFrame({"id": [f"s{i}" for i in range(n)], "x": xs[:n], "y": ys[:n]}).to_csv(
                csvs[n], index=False)
        # compute only, in process
        eng = HorizonEngine(load_dsm(tif))
        horizon_arrays(eng, xs[:4], ys[:4])
        tc = {n: best_of(lambda n=n: horizon_arrays(eng, xs[:n], ys[:n]), reps=2)
              for n in (n1, n2)}
        cc = {}
        for n in (n1, n2):
            c = time.process_time()
            horizon_arrays(eng, xs[:n], ys[:n])
            cc[n] = time.process_time() - c
        comp_rate = (n2 - n1) / (tc[n2] - tc[n1])
        comp_cpu = (cc[n2] - cc[n1]) / (n2 - n1)
        runs = [("ours", ROOT, ext, layers) for layers in ("default", "all")
                for ext in (".gpkg", ".parquet")]
        if baseline is not None:
            runs += [("today", Path(baseline), ext, "all") for ext in (".gpkg", ".parquet")]
        # warm-up: numba's on-disk cache of each checkout, GDAL/pyproj files
        for root in {r[1] for r in runs}:
            _cli_batch(root, tif, csvs[n1], tmp / "warm.gpkg", ("--overwrite",))
        best = {}
        for _ in range(reps):
            for who, root, ext, layers in runs:
                extra = ("--layers", "all") if (who == "ours" and layers == "all") else ()
                for n in (n1, n2):
                    out = tmp / f"{who}_{layers}_{n}{ext}"
                    w, c = _cli_batch(root, tif, csvs[n], out, extra)
                    k = (who, ext, layers, n)
                    old = best.get(k, (np.inf, np.inf))
                    best[k] = (min(old[0], w), min(old[1], c))
        rows = []
        for who, root, ext, layers in runs:
            t = {n: best[(who, ext, layers, n)] for n in (n1, n2)}
            size = os.path.getsize(tmp / f"{who}_{layers}_{n2}{ext}")
            rows.append((who, ext, layers, t[n1][0], t[n2][0],
                         (n2 - n1) / (t[n2][0] - t[n1][0]), size / n2,
                         (t[n2][1] - t[n1][1]) / (n2 - n1)))
    print(f"horizon batch, synthetic city 1 km x 1 km at 0.5 m (2000 x 2000), 360 azimuths, "
          f"300 m; stations {n1} and {n2}; machine load {os.getloadavg()[0]:.1f}")
    print(f"compute only (HorizonEngine, in process): {n1} in {tc[n1]:.2f} s, {n2} in "
          f"{tc[n2]:.2f} s: marginal {comp_rate:.0f} st/s, CPU {comp_cpu * 1e6:.0f} us/st")
    hdr = (f"{'run':<8}{'format':<10}{'layers':<9}{f't {n1}':>9}{f't {n2}':>9}{'marginal':>10}"
           f"{'x compute':>10}{'CPU':>7}{'x comp':>8}{'KB/st':>8}{'x today':>9}{'CPU x':>7}"
           f"{'size x':>8}")
    print(hdr)
    print(f"{'':<27}{'s':>9}{'s':>9}{'st/s':>10}{'':>10}{'us/st':>7}{'CPU':>8}{'':>8}"
          f"{'rate':>9}{'today':>7}{'today':>8}")
    print("-" * len(hdr))
    today = {r[1]: r for r in rows if r[0] == "today"}
    for who, ext, layers, t1, t2, rate, bps, cpu in rows:
        ref = today.get(ext)
        tx = f"{rate / ref[5]:>9.2f}{ref[7] / cpu:>7.2f}" if ref else f"{'-':>9}{'-':>7}"
        sx = f"{ref[6] / bps:>8.1f}" if ref else f"{'-':>8}"
        print(f"{who:<8}{ext[1:]:<10}{layers:<9}{t1:>9.2f}{t2:>9.2f}{rate:>10.0f}"
              f"{rate / comp_rate:>10.2f}{cpu * 1e6:>7.0f}{comp_cpu / cpu:>8.2f}"
              f"{bps / 1024:>8.2f}{tx}{sx}")
    print(f"(t: whole command in a fresh process, warm numba cache, best of {reps} interleaved; "
          f"marginal: ({n2} - {n1}) / (t {n2} - t {n1}); x compute: marginal / compute-only "
          "marginal; CPU: marginal CPU time per station, all threads; x comp CPU: the engine's "
          "CPU per station / this one's; x today: marginal rate / today's, CPU x today: "
          "today's CPU per station / ours, same format; size x today: today's bytes per "
          "station / ours)")
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer stations / azimuths")
    ap.add_argument("--grid", action="store_true",
                    help="only the candidate-grid table (plain gather, per node, seeded kernel)")
    ap.add_argument("--batch", action="store_true",
                    help="only the horizon batch table (compute only, whole command, bytes per "
                         "station; GPKG and GeoParquet; default and all layers)")
    ap.add_argument("--baseline", default=None, metavar="ROOT",
                    help="with --batch: another checkout's root (e.g. `git archive REV | tar -x "
                         "-C ROOT`) run side by side as 'today'")
    ap.add_argument("--reps", type=int, default=2,
                    help="with --batch: runs of each configuration (best wall time kept)")
    args = ap.parse_args(argv)
    if args.grid:
        return grid_only()
    if args.batch:
        return batch_table(args.quick, args.baseline, args.reps)
    n_batch = 500 if args.quick else 2000
    n_ref_az = 6 if args.quick else 18

    import tempfile

    imp, first, first_s = cold_start()
    print(f"cold start (fresh process, numba cache warm): import {imp:.2f} s, "
          f"first compute_horizon {first * 1e3:.0f} ms (sector {first_s * 1e3:.0f} ms)")
    with tempfile.TemporaryDirectory() as tmp:
        imp, first, first_s = cold_start(tmp)
    print(f"cold start (empty numba cache, compiling): import {imp:.2f} s, "
          f"first compute_horizon {first:.1f} s (sector {first_s:.1f} s)")
    grass = shutil.which("grass")
    print(f"GRASS r.horizon: {'found at ' + grass if grass else 'not installed (skipped)'}")
    print()
    rows = []
    before = []
    suffix = []
    engine_rows = []
    grass_rows = []
    wbw_rows = []
    e2e = []
    for name, (dsm, grid), tif, epsg in scenes():
        xs, ys = street_points(dsm, grid, n_batch)
        if name.startswith("campus"):
            from gisvis.sample import campus_stations
            st1 = campus_stations()
            sx = np.array([s["x_m"] for s in st1])
            sy = np.array([s["y_m"] for s in st1])
        else:
            sx, sy = xs[:20], ys[:20]
        # warm up (compilation is cached on disk; this loads it)
        compute_horizon((dsm, grid), xs[0], ys[0])
        horizon_grid((dsm, grid), xs[0], ys[0], half_width_m=1)
        # single station, exact ray mode: one-shot, and on a held engine
        t = time.perf_counter()
        eng = HorizonEngine((dsm, grid))
        t_build = time.perf_counter() - t
        compute_horizon(eng, sx[0], sy[0])
        k = 60
        ks = [i % len(sx) for i in range(k)]
        t1o = best_of(lambda: [compute_horizon((dsm, grid), sx[i], sy[i]) for i in ks]) / k
        t1 = best_of(lambda: [compute_horizon(eng, sx[i], sy[i]) for i in ks]) / k
        # the GRASS stations (campus: all six; else the first three), on the engine
        ng = len(sx) if name.startswith("campus") else 3
        t1g = np.array([best_of(lambda i=i: [compute_horizon(eng, sx[i], sy[i])
                                             for _ in range(10)]) / 10 for i in range(ng)])
        # brute force: n_ref_az azimuths, scaled to 360
        z0 = compute_horizon((dsm, grid), xs[0], ys[0]).observer[2]
        azs = np.linspace(0, 360, n_ref_az, endpoint=False)
        t = time.perf_counter()
        R.ray_mask(dsm, grid, xs[0], ys[0], z0, azs, 300.0)
        tref = (time.perf_counter() - t) * 360 / n_ref_az
        # batch: on the engine (kernel-bound) and one-shot
        tb = best_of(lambda: horizon_arrays(eng, xs, ys), reps=3)
        tbo1 = best_of(lambda: horizon_arrays((dsm, grid), xs, ys), reps=3)
        # CPU seconds of the engine batch (all threads): what 2 idle cores would give,
        # on a machine shared with other work
        cpu_b = np.inf
        for _ in range(3):
            c = time.process_time()
            horizon_arrays(eng, xs, ys)
            cpu_b = min(cpu_b, time.process_time() - c)
        # candidate grid +-30 m at 1 m (3721 nodes) and the same nodes per station
        hg = None

        def run_grid():
            nonlocal hg
            hg = horizon_grid((dsm, grid), xs[1], ys[1], half_width_m=30, spacing_m=1.0)

        tg = best_of(run_grid, reps=2)
        nodes = hg.valid.size
        xx, yy = np.meshgrid(hg.xs, hg.ys)
        tgs = best_of(lambda: horizon_arrays((dsm, grid), xx.ravel(), yy.ravel(),
                                             errors="mask"), reps=1)
        # sector mode, a few stations
        ns = 5
        ts = best_of(lambda: [compute_horizon((dsm, grid), xs[2 + i], ys[2 + i], mode="sector")
                              for i in range(ns)], reps=2) / ns
        tgr = grass_seconds(tif, epsg, sx[:ng], sy[:ng])
        twb = whitebox_seconds(dsm, grid, sx[:ng], sy[:ng])
        if twb is not None:
            wbw_rows.append((name, ng, twb, t1g.mean()))
        if tgr is not None:
            grass_rows.append((name, tgr, t1g))
            tgr = tgr.sum() / ng
        t1g = t1g.mean()
        rows.append((name, t1, tref, n_batch / tb, nodes / tg, nodes / tgs, ts, tgr, t1g))
        engine_rows.append((name, t1o, t1, t_build, n_batch / tbo1, n_batch / tb,
                            cpu_b / n_batch))
        if tif is not None and name.startswith("campus"):
            e2e.append((name,) + batch_end_to_end(tif, xs, ys, epsg))
        # the previous kernels, same stations, same process
        t1o = best_of(lambda: [horizon_arrays((dsm, grid), [xs[i]], [ys[i]], _fast=False)
                               for i in range(k)]) / k
        tbo = best_of(lambda: horizon_arrays((dsm, grid), xs, ys, _fast=False), reps=2)
        tgo = best_of(lambda: horizon_grid((dsm, grid), xs[1], ys[1], half_width_m=30,
                                           spacing_m=1.0, _fast=False), reps=1)
        tso = best_of(lambda: horizon_arrays((dsm, grid), [xs[2]], [ys[2]], mode="sector",
                                             _fast=False), reps=1)
        t1a = best_of(lambda: [horizon_arrays((dsm, grid), [xs[i]], [ys[i]])
                               for i in range(k)]) / k
        # the ray-mode exit without / with the per-ray block bound (private
        # switch), interleaved so that load from other processes hits both
        shift = _sweep.SUFFIX_SHIFT
        tt = {0: [np.inf, np.inf], shift: [np.inf, np.inf]}
        try:
            for _ in range(3):
                for sh in (0, shift):
                    _sweep.SUFFIX_SHIFT = sh
                    t_1 = best_of(lambda: [horizon_arrays((dsm, grid), [xs[i]], [ys[i]])
                                           for i in range(k)], reps=1) / k
                    t_b = best_of(lambda: horizon_arrays((dsm, grid), xs, ys), reps=1)
                    tt[sh] = [min(tt[sh][0], t_1), min(tt[sh][1], t_b)]
        finally:
            _sweep.SUFFIX_SHIFT = shift
        suffix.append((name, tt[0][0], tt[shift][0], n_batch / tt[0][1],
                       n_batch / tt[shift][1]))
        before.append((name, t1o, t1a, n_batch / tbo, n_batch / tb, nodes / tgo, nodes / tg,
                       tso, ts))

    hdr = (f"{'scene':<26}{'1 station':>11}{'brute':>10}{'ratio':>8}{'batch':>11}"
           f"{'grid':>11}{'grid/node':>11}{'ratio':>7}{'sector':>9}{'GRASS':>9}{'ratio':>8}")
    print(hdr)
    print(f"{'':<26}{'ms':>11}{'ms':>10}{'x':>8}{'st/s':>11}{'nodes/s':>11}{'nodes/s':>11}"
          f"{'x':>7}{'ms/st':>9}{'ms':>9}{'x':>8}")
    print("-" * len(hdr))
    for name, t1, tref, bs, gs, gss, ts, tgr, t1g in rows:
        gcol = f"{tgr * 1e3:>9.0f}{tgr / t1g:>8.0f}" if tgr else f"{'-':>9}{'-':>8}"
        print(f"{name:<26}{t1 * 1e3:>11.2f}{tref * 1e3:>10.0f}{tref / t1:>8.0f}{bs:>11.0f}"
              f"{gs:>11.0f}{gss:>11.0f}{gs / gss:>7.1f}{ts * 1e3:>9.2f}" + gcol)
    print("\nsingle station and batch through the public API: one-shot (dsm, grid) / held "
          "HorizonEngine, same process:")
    hdr4 = (f"{'scene':<26}{'1 st 1-shot':>12}{'engine':>8}{'x':>6}{'build':>8}"
            f"{'batch 1-shot':>13}{'engine':>8}{'x':>6}{'CPU':>8}{'2 cores':>9}")
    print(hdr4)
    print(f"{'':<26}{'ms':>12}{'ms':>8}{'':>6}{'ms':>8}{'st/s':>13}{'st/s':>8}{'':>6}"
          f"{'ms/st':>8}{'st/s':>9}")
    print("-" * len(hdr4))
    for name, t1o, t1e, tbu, bo, be, cpu in engine_rows:
        print(f"{name:<26}{t1o * 1e3:>12.2f}{t1e * 1e3:>8.2f}{t1o / t1e:>6.1f}{tbu * 1e3:>8.1f}"
              f"{bo:>13.0f}{be:>8.0f}{be / bo:>6.2f}{cpu * 1e3:>8.3f}{2 / cpu:>9.0f}")
    print("(1 st: compute_horizon incl. validation and SkyMask; batch: horizon_arrays of "
          f"{n_batch} stations, arrays only; build: HorizonEngine((dsm, grid)) once;\n"
          " CPU: process CPU time of the engine batch per station, all threads; 2 cores: "
          "2 / CPU, the rate on two otherwise idle cores)")
    for name, n, tot, comp in e2e:
        print(f"horizon_batch end to end, {name}: {n} stations in {tot:.2f} s = {n / tot:.0f} "
              f"st/s (compute {comp:.2f} s = {n / comp:.0f} st/s incl. window reads and "
              f"checkpoint; the rest writes the GeoPackage: {360 * n} barrier points)")
    for name, tgr, t1g in grass_rows:
        print(f"GRASS r.horizon / HorizonEngine per station, {name}: "
              + ", ".join(f"{a * 1e3:.0f}/{b * 1e3:.2f} ms = {a / b:.0f}x"
                          for a, b in zip(tgr, t1g))
              + f"; all {tgr.sum() / t1g.sum():.0f}x")
    for name, ng, twb, t1g in wbw_rows:
        print(f"whitebox-workflows skyline_analysis / HorizonEngine per station, {name} "
              f"({ng} stations in one call): {twb * 1e3:.0f}/{t1g * 1e3:.2f} ms = "
              f"{twb / t1g:.0f}x")
    print("\nbefore (previous kernels, _fast=False) / after, same process:")
    hdr2 = (f"{'scene':<26}{'1 st old':>10}{'new':>8}{'x':>6}{'batch old':>11}{'new':>8}"
            f"{'x':>6}{'grid old':>10}{'new':>8}{'x':>6}{'sector old':>12}{'new':>9}{'x':>6}")
    print(hdr2)
    print(f"{'':<26}{'ms':>10}{'ms':>8}{'':>6}{'st/s':>11}{'st/s':>8}{'':>6}{'nodes/s':>10}"
          f"{'nodes/s':>8}{'':>6}{'ms/st':>12}{'ms/st':>9}{'':>6}")
    print("-" * len(hdr2))
    for name, t1o, t1a, bo, bn, go, gn, tso, tsn in before:
        print(f"{name:<26}{t1o * 1e3:>10.2f}{t1a * 1e3:>8.2f}{t1o / t1a:>6.1f}{bo:>11.0f}"
              f"{bn:>8.0f}{bn / bo:>6.1f}{go:>10.0f}{gn:>8.0f}{gn / go:>6.1f}"
              f"{tso * 1e3:>12.1f}{tsn * 1e3:>9.2f}{tso / tsn:>6.0f}")
    print("(1 st: horizon_arrays of one station, ray mode, without the SkyMask wrapping)")
    print("\nray-mode early exit: global maximum (SUFFIX_SHIFT = 0) / per-ray block bound, "
          "same process:")
    hdr3 = (f"{'scene':<26}{'1 st glob':>11}{'block':>8}{'x':>6}{'batch glob':>12}"
            f"{'block':>8}{'x':>6}")
    print(hdr3)
    print(f"{'':<26}{'ms':>11}{'ms':>8}{'':>6}{'st/s':>12}{'st/s':>8}{'':>6}")
    print("-" * len(hdr3))
    for name, t1g, t1b, bg, bb in suffix:
        print(f"{name:<26}{t1g * 1e3:>11.2f}{t1b * 1e3:>8.2f}{t1g / t1b:>6.2f}{bg:>12.0f}"
              f"{bb:>8.0f}{bb / bg:>6.2f}")
    print("\n1 station: compute_horizon incl. validation; brute: _reference.ray_mask (numpy slab "
          "test of every cell),\nextrapolated from a subset of azimuths; grid: horizon_grid +-30 m "
          "at 1 m (3721 nodes);\ngrid/node: the same nodes through the per-station batch kernel; "
          "GRASS: r.horizon point mode,\nstep 1 deg, maxdistance 300, mean over the same "
          "stations (campus: the six sample stations, else 3 street points; eye at the DSM, "
          "nearest-cell sampling),\nimport excluded; ratio against compute_horizon on a "
          "held HorizonEngine for the same stations.  1 station / batch: on the engine.")


if __name__ == "__main__":
    main()
