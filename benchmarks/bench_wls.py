"""WLS throughput: numba batch kernel vs the plain per-epoch numpy reference.

Synthetic static sessions, 30 satellites per epoch over 4 constellations
(one clock each), 3 m noise.  Prints epochs/s for: the numpy reference
(``wls_epoch`` in a Python loop), the numba kernel alone
(``_wls_kernels.wls_batch`` on packed arrays) and the full table driver
(``solve_wls`` including pandas packing), best of 5 calls each, with ratios,
and checks that both give the same fixes.

    python benchmarks/bench_wls.py [--sizes 300 3000 30000]
"""

import argparse
import time

import numpy as np
import pandas as pd

from gisvis.gnss import _wls_kernels as K
from gisvis.gnss.wls import solve_wls, wls_epoch

RX = np.array([-2684704.9, -4281446.2, 3878285.1])


def session(n_epochs, n_sats=30, seed=0):
    rng = np.random.default_rng(seed)
    up = RX / np.linalg.norm(RX)
    d = rng.normal(size=(n_epochs, n_sats, 3))
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    d = np.where((d @ up)[..., None] < 0.1, d - 2 * ((d @ up)[..., None] - 0.3) * up, d)   # above the horizon
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    sv = RX + 2.2e7 * d
    const = np.tile(np.repeat(np.array(list("GREC")), -(-n_sats // 4))[:n_sats], n_epochs)
    clk = pd.Series({"G": 100.0, "R": 350.0, "E": -80.0, "C": 900.0})[const].to_numpy()
    pr = np.linalg.norm(sv - RX, axis=2).ravel() + clk + rng.normal(0, 3.0, n_epochs * n_sats)
    return pd.DataFrame({"gps_time_ns": np.repeat(np.arange(n_epochs, dtype=np.int64) * 10 ** 9, n_sats),
                         "sv": np.tile([f"X{i}" for i in range(n_sats)], n_epochs), "constellation": const,
                         "pseudorange_m": pr, "pseudorange_sigma_m": 3.0,
                         "sv_x_m": sv[..., 0].ravel(), "sv_y_m": sv[..., 1].ravel(), "sv_z_m": sv[..., 2].ravel()})


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[300, 3000, 30000])
    ap.add_argument("--numpy-max", type=int, default=3000, help="largest size timed with the numpy loop")
    a = ap.parse_args()
    warm = session(5)                                      # JIT warm-up (cached after the first run)
    solve_wls(warm, sagnac=False)
    K.wls_batch(np.arange(0, 151, 30, dtype=np.int64), warm[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy(),
                warm["pseudorange_m"].to_numpy(), np.ones(150), np.zeros(150, np.int64), 4, np.zeros((5, 3)),
                False, 20, 1e-4)
    print(f"{'epochs':>7} {'sats':>5} | {'numpy ep/s':>11} {'kernel ep/s':>12} {'solve_wls ep/s':>15} | "
          f"{'kernel/numpy':>12} {'driver/numpy':>12} | {'max |dx| m':>10}")
    for n in a.sizes:
        obs = session(n)
        g = pd.factorize(obs["constellation"], sort=True)[0]
        S = obs[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()
        pr = obs["pseudorange_m"].to_numpy()
        w = np.full(len(obs), 1 / 9.0)
        off = np.arange(0, len(obs) + 1, 30, dtype=np.int64)
        x0 = np.zeros((n, 3))
        t_k = t_d = np.inf
        for _ in range(5):  # best of 5 (a 300-epoch call lasts ~1 ms)
            t = time.perf_counter()
            pos, *_ = K.wls_batch(off, S, pr, w, g.astype(np.int64), 4, x0, False, 20, 1e-4)
            t_k = min(t_k, time.perf_counter() - t)
            t = time.perf_counter()
            f = solve_wls(obs, sagnac=False)
            t_d = min(t_d, time.perf_counter() - t)
        m = min(n, a.numpy_max)
        t = time.perf_counter()
        ref = np.array([wls_epoch(S[i * 30:(i + 1) * 30], pr[i * 30:(i + 1) * 30], w[i * 30:(i + 1) * 30],
                                  g[i * 30:(i + 1) * 30], sagnac=False)["x_ecef_m"] for i in range(m)])
        t_n = (time.perf_counter() - t) * n / m
        dx = np.abs(ref - pos[:m]).max()
        dx = max(dx, np.abs(f[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy()[:m] - ref).max())
        note = "" if m == n else f" (numpy timed on {m}, scaled)"
        print(f"{n:>7} {30:>5} | {n / t_n:>11.0f} {n / t_k:>12.0f} {n / t_d:>15.0f} | {t_n / t_k:>11.1f}x "
              f"{t_n / t_d:>11.1f}x | {dx:>10.1e}{note}")


if __name__ == "__main__":
    main()
