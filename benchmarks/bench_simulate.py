"""Simulator benchmark: numba LOS ray casting vs brute-force numpy sampling, on the sample
scene and on the Delft AHN3 DSM of ``benchmarks/bench_methods.py`` (both
``../shared/data/lidar/ahn3_cropped_*.laz`` tiles, highest point per cell, when present),
at its stations DC1 (canal-side quay street) and DN1 (4 m row-house street).

Prints one table: per scene, rays, agreement, time of the numba kernel and of the brute force,
their ratio, and a 60-s session's LOS / NLOS / blocked shares at the scene centre.

    python benchmarks/bench_simulate.py
"""

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "simulate"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from test_sim_propagation import brute_blocked  # noqa: E402

from gisvis.horizon.sweep import load_dsm, observer_z  # noqa: E402
from gisvis.simulate import propagation as P  # noqa: E402
from gisvis.simulate.scenario import simulate_session  # noqa: E402


def scenes(tmp):
    from gisvis.sample import campus_stations, sample_paths

    st = {s["station_id"]: s for s in campus_stations()}["HR1"]
    yield "campus HR1", sample_paths()["dsm"], (st["x_m"], st["y_m"])
    # Delft: the DSM and stations of the proof benchmark (both AHN3 tiles, per-cell max)
    from bench_methods import DELFT, delft_dsm

    t = time.perf_counter()
    out = delft_dsm(tmp)
    if out is None:
        print("(Delft skipped: ../shared/data/lidar/ahn3_cropped_1/2.laz not found)")
        return
    print(f"(Delft DSM built in {time.perf_counter() - t:.1f} s)")
    for sid, xy in DELFT.items():
        yield f"Delft {sid}", out, xy


def main():
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, dsm, (x, y) in scenes(tmp):
            arr, grid = load_dsm(dsm)
            z = float(observer_z(arr, grid, x, y)[0]) + 1.5
            rng = np.random.default_rng(0)
            n = 200
            el, az = rng.uniform(5, 85, n), rng.uniform(0, 360, n)
            P.trace_paths(arr, grid, [x], [y], [z], [30.0], [0.0], reflections=False)  # compile
            t = time.perf_counter()
            los = P.trace_paths(arr, grid, np.full(n, x), np.full(n, y), np.full(n, z), el, az,
                                reflections=False)["los"]
            t_k = time.perf_counter() - t
            t = time.perf_counter()
            bf = np.array([not brute_blocked(arr, grid, x, y, z, el[k], az[k], step=0.02) for k in range(n)])
            t_b = time.perf_counter() - t
            t = time.perf_counter()
            s = simulate_session(dsm, (x, y), duration_s=60)
            t_s = time.perf_counter() - t
            share = s.labels.drop_duplicates(["truth_gps_time_ns", "sv"]).path.value_counts(normalize=True)
            rows.append((name, n, (los == bf).mean(), t_k, t_b, t_b / t_k, t_s, share.get("LOS", 0),
                         share.get("NLOS-reflected", 0), share.get("blocked", 0)))
    print(f"{'scene':12s} {'rays':>5s} {'agree':>6s} {'numba s':>9s} {'brute s':>9s} {'ratio':>7s} "
          f"{'60s sess s':>10s} {'LOS':>5s} {'NLOS':>5s} {'blk':>5s}")
    for r in rows:
        print(f"{r[0]:12s} {r[1]:5d} {r[2]:6.3f} {r[3]:9.4f} {r[4]:9.3f} {r[5]:7.0f}x {r[6]:10.2f} "
              f"{r[7]:5.2f} {r[8]:5.2f} {r[9]:5.2f}")


if __name__ == "__main__":
    main()
