"""Start-up benchmark: whole ``gisvis`` commands on a cold and a warm numba cache, beside GRASS.

Run:  python benchmarks/bench_startup.py [--baseline TREE] [--repeat N] [--no-grass]
      python benchmarks/bench_startup.py --kernels   (what a cold run compiles, CPU s each)

Every command runs as a fresh process (start-up, imports, reading, the work, writing),
the way a user or a script runs it:

- ``gisvis horizon point`` on the sample DSM (one station, 360 azimuths, 300 m), and
  ``gisvis position`` on the sample ``open_field`` session (5 minutes at 1 Hz, with the
  DSM: WLS, sky mask, selection, GeoPackage/GeoJSON/JSON);
- *cold*: the first run with a fresh, empty ``NUMBA_CACHE_DIR`` (a temporary folder, so
  nothing of the user's cache is used or touched); *warm*: the median of ``--repeat``
  runs after it;
- 20 single-point ``gisvis horizon point`` commands (warm) beside GRASS ``r.horizon``
  for the same 20 points (one GRASS session: the DSM imported once, then 20 point-mode
  ``r.horizon`` calls, each its own process like ours; the session start and import are
  included);
- the in-process engine beside the whole command: ``compute_horizon`` and
  ``run_position`` timed warm inside one interpreter.

``--baseline TREE`` runs the same commands from another source tree (for example
``git archive <rev> | tar -x -C /tmp/before``) with its own fresh cache, side by side
with this checkout, and prints before / after with the ratio.  Wall time and the
process's CPU time (user + system, from ``getrusage``) are both shown: on a shared,
loaded machine the CPU time is the steadier figure.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_dem"
DSM = SAMPLE / "campus_dsm.tif"
SESSION = SAMPLE / "sessions" / "open_field"
CRS = "EPSG:5186"
ORIGIN = (358700.0, 177600.0)  # gisvis.sample.CAMPUS_ORIGIN (300 m x 300 m)

_CLI = "import sys; from gisvis.cli.main import cli; sys.argv[0] = 'gisvis'; cli()"
_IN_PROCESS = """
import sys, time, statistics, tempfile, os
from gisvis.horizon import compute_horizon
from gisvis.pipelines.position import run_position
dsm, x, y, log, nav = sys.argv[1:6]
compute_horizon(dsm, float(x), float(y))  # load the kernels
t = []
for _ in range(5):
    t0 = time.perf_counter(); compute_horizon(dsm, float(x), float(y)); t.append(time.perf_counter() - t0)
out = os.path.join(tempfile.mkdtemp(), "p.gpkg")
kw = dict(nav=[nav], dsm=dsm, output=out, overwrite=True, quiet=True)
run_position(log, **kw)
p = []
for _ in range(3):
    t0 = time.perf_counter(); run_position(log, **kw); p.append(time.perf_counter() - t0)
print(statistics.median(t), statistics.median(p))
"""


_KERNELS = """
import sys, time
from numba.core import event
stack, own, n = [], {}, {}
class L(event.Listener):  # numba's compile events nest: a caller's span holds its callees'
    def on_start(self, ev):
        f = ev.data["dispatcher"].py_func
        stack.append([f.__module__ + "." + f.__name__, time.process_time(), 0.0])
    def on_end(self, ev):
        name, t0, inner = stack.pop()
        dt = time.process_time() - t0
        if stack:
            stack[-1][2] += dt
        own[name] = own.get(name, 0.0) + dt - inner
        n[name] = n.get(name, 0) + 1
event.register("numba:compile", L())
from gisvis.cli.main import cli
sys.argv = ["gisvis"] + sys.argv[1:]
try:
    cli()
except SystemExit as exc:
    assert not exc.code, exc.code
print("%-58s %9s %6s" % ("compiled function (own CPU s, callees excluded)", "cpu s", "times"))
for name, t in sorted(own.items(), key=lambda kv: -kv[1])[:25]:
    print("%-58s %9.2f %6d" % (name, t, n[name]))
print("%-58s %9.2f %6d" % ("all compiles", sum(own.values()), sum(n.values())))
print("%-58s %9.2f" % ("process CPU", time.process_time()))
"""


def kernel_report(tree, tmp):
    """Per-function compile CPU of a cold ``horizon point`` and ``position`` (``--kernels``)."""
    x, y = points20()[0]
    for name, args in (("horizon point", hp_args(tmp / "k.csv", x, y)),
                       ("position", pos_args(tmp / "k.gpkg") + ["--quiet"])):
        print(f"\n{tree.label}: cold {name}")
        print(tree.run(args, _KERNELS)[2].stdout)


def points20():
    """Six sample stations and 14 points on a grid over the campus (DSM CRS)."""
    stations = [(70.0, 65.0), (220.0, 35.0), (253.0, 88.0), (43.0, 212.5), (133.0, 212.5),
                (245.0, 230.0)]
    grid = [(u, v) for v in (40.0, 110.0, 180.0, 250.0) for u in (30.0, 100.0, 170.0, 240.0)]
    grid = [p for p in grid if p not in stations][:14]
    return [(ORIGIN[0] + u, ORIGIN[1] + v) for u, v in stations + grid]


class Tree:
    """One source tree run as ``gisvis`` with its own numba cache folder."""

    def __init__(self, label, path, cache):
        self.label, self.path, self.cache = label, Path(path), Path(cache)
        self.env = {**os.environ, "NUMBA_CACHE_DIR": str(self.cache),
                    "PYTHONPATH": str(self.path)}

    def run(self, args, code=_CLI):
        """Wall and CPU seconds of one process; fails loudly on an error."""
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-c", code, *map(str, args)], env=self.env,
                           cwd=self.path, capture_output=True, text=True, check=False)
        wall = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        if p.returncode != 0:
            raise SystemExit(f"{self.label}: {' '.join(map(str, args))} failed:\n{p.stderr}")
        cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        return wall, cpu, p

    def check(self):
        code = "import gisvis, sys; print(gisvis.__file__)"
        _, _, p = self.run([], code)
        where = Path(p.stdout.strip()).resolve()
        if not where.is_relative_to(self.path.resolve()):
            raise SystemExit(f"{self.label}: imports gisvis from {where}, not {self.path}")


def hp_args(out, x, y):
    return ["horizon", "point", DSM, "--x", x, "--y", y, "-o", out, "--overwrite"]


def pos_args(out):
    return ["position", SESSION / "gnss_log.txt.gz", "--nav", SESSION / "nav.rnx.gz",
            "--dsm", DSM, "-o", out, "--overwrite"]


def measure(tree, tmp, repeat):
    """Cold and warm whole-command times, 20 warm points, the in-process engine."""
    x, y = points20()[0]
    res = {}
    cold = tree.run(hp_args(tmp / "hp.csv", x, y))
    res["notice"] = "compiling numerical kernels" in cold[2].stderr
    res["hp_cold"] = cold[:2]
    warm = [tree.run(hp_args(tmp / "hp.csv", x, y))[:2] for _ in range(repeat)]
    res["hp_warm"] = tuple(statistics.median(w[i] for w in warm) for i in (0, 1))
    res["pos_cold"] = tree.run(pos_args(tmp / "pos.gpkg"))[:2]
    warm = [tree.run(pos_args(tmp / "pos.gpkg"))[:2] for _ in range(repeat)]
    res["pos_warm"] = tuple(statistics.median(w[i] for w in warm) for i in (0, 1))
    runs = [tree.run(hp_args(tmp / f"p{k}.csv", px, py))[:2]
            for k, (px, py) in enumerate(points20())]
    res["hp20"] = (sum(r[0] for r in runs), sum(r[1] for r in runs))
    _, _, p = tree.run([DSM, x, y, SESSION / "gnss_log.txt.gz", SESSION / "nav.rnx.gz"],
                       _IN_PROCESS)
    res["hp_engine"], res["pos_engine"] = map(float, p.stdout.split()[-2:])
    return res


def grass_20(tmp):
    """GRASS r.horizon for the 20 points: one session, the DSM imported once."""
    grass = shutil.which("grass")
    if grass is None:
        return None
    script = tmp / "grass20.sh"
    lines = ["#!/bin/bash", "set -e", f"r.in.gdal input={DSM} output=dsm -o --quiet",
             "g.region raster=dsm"]
    lines += [f"r.horizon -d -c elevation=dsm coordinates={x},{y} step=1 maxdistance=300 "
              f"file=- --quiet > {tmp}/grass_{k}.csv" for k, (x, y) in enumerate(points20())]
    script.write_text("\n".join(lines) + "\n")
    script.chmod(0o755)
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run([grass, "--tmp-location", CRS, "--exec", str(script)],
                       capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0 or not all((tmp / f"grass_{k}.csv").stat().st_size for k in range(20)):
        print(f"GRASS failed: {p.stderr[-400:]}")
        return None
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", type=Path, default=None,
                    help="Another source tree to run beside this checkout (before/after).")
    ap.add_argument("--repeat", type=int, default=3, help="Warm runs per command (median).")
    ap.add_argument("--no-grass", action="store_true", help="Skip GRASS r.horizon.")
    ap.add_argument("--kernels", action="store_true",
                    help="Only list what a cold horizon point and position compile, and the "
                         "CPU seconds of each function (numba's compile events).")
    a = ap.parse_args(argv)
    if a.kernels:
        with tempfile.TemporaryDirectory(prefix="gisvis_bench_startup_") as tmp:
            kernel_report(Tree("this tree", ROOT, Path(tmp) / "cache"), Path(tmp))
        return
    with tempfile.TemporaryDirectory(prefix="gisvis_bench_startup_") as tmp:
        tmp = Path(tmp)
        trees = [Tree("after", ROOT, tmp / "cache_after")]
        if a.baseline is not None:
            trees.insert(0, Tree("before", a.baseline.resolve(), tmp / "cache_before"))
        for t in trees:
            t.check()
        results = {}
        for t in trees:  # one after the other, in the same run: the same machine load
            (tmp / t.label).mkdir()
            results[t.label] = measure(t, tmp / t.label, a.repeat)
        grass = None if a.no_grass else grass_20(tmp)
        load = os.getloadavg()

    labels = [t.label for t in trees]
    print(f"\ngisvis start-up, whole commands (fresh NUMBA_CACHE_DIR per tree); "
          f"load average at the end {load[0]:.1f} on {os.cpu_count()} CPUs")
    head = f"{'':42s}" + "".join(f"{lb + ' wall s':>14s}{lb + ' cpu s':>13s}" for lb in labels)
    if len(labels) == 2:
        head += f"{'before/after':>14s}"
    print(head)
    rows = [("horizon point, cold (first run)", "hp_cold"),
            ("horizon point, warm", "hp_warm"),
            ("position open_field 5 min, cold", "pos_cold"),
            ("position open_field 5 min, warm", "pos_warm"),
            ("20 x horizon point, warm", "hp20")]
    for name, key in rows:
        line = f"{name:42s}"
        for lb in labels:
            w, c = results[lb][key]
            line += f"{w:14.2f}{c:13.2f}"
        if len(labels) == 2:
            line += f"{results['before'][key][0] / results['after'][key][0]:13.1f}x"
        print(line)
    for name, key in (("  in-process compute_horizon, warm", "hp_engine"),
                      ("  in-process run_position, warm", "pos_engine")):
        line = f"{name:42s}"
        for lb in labels:
            line += f"{results[lb][key]:14.3f}{'':13s}"
        print(line)
    for lb in labels:
        print(f"{lb}: first run said it was compiling: {'yes' if results[lb]['notice'] else 'no'}")
    if grass is not None:
        w, c = grass
        print(f"\n20 single points: GRASS r.horizon (one session, DSM imported once) "
              f"{w:.2f} s wall, {c:.2f} s cpu")
        for lb in labels:
            ow, oc = results[lb]["hp20"]
            print(f"  gisvis {lb:6s} 20 x horizon point {ow:6.2f} s wall, {oc:6.2f} s cpu: "
                  f"{ow / w:.2f}x GRASS's wall time, {oc / c:.2f}x its cpu time")


if __name__ == "__main__":
    main()
