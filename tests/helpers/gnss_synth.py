"""Synthetic GNSS sessions for tests and benchmarks (independent truth).

Satellites move on circular orbits (radius 26,560 km for GPS-like, 25,500 for
Galileo/GLONASS-like, 27,900 km BeiDou-MEO-like) with evenly spread planes;
pseudoranges are built from the exact geometry with the Sagnac effect and a
known receiver clock bias per constellation.
"""

import numpy as np
import pandas as pd

C = 299792458.0
OMEGA_E = 7.2921151467e-5
GM = 3.986004418e14
RADII = {"G": 26_560e3, "R": 25_510e3, "E": 29_600e3, "C": 27_900e3, "J": 26_560e3}


def receiver_ecef(lat_deg=37.69, lon_deg=-122.09, h_m=20.0):
    a, e2 = 6378137.0, 6.69437999014e-3
    la, lo = np.radians(lat_deg), np.radians(lon_deg)
    n = a / np.sqrt(1 - e2 * np.sin(la) ** 2)
    return np.array([(n + h_m) * np.cos(la) * np.cos(lo), (n + h_m) * np.cos(la) * np.sin(lo),
                     (n * (1 - e2) + h_m) * np.sin(la)])


def _sv_state(const, k, n_per, t):
    """ECEF position/velocity (inertial circular orbit, then Earth rotation)."""
    r = RADII[const]
    w = np.sqrt(GM / r ** 3)
    plane = (k % 3) * 2 * np.pi / 3 + {"G": 0, "R": 0.3, "E": 0.6, "C": 0.9, "J": 1.2}[const]
    inc = np.radians(55.0)
    u0 = 2 * np.pi * k / n_per + 0.5 * (k % 3)
    u = u0 + w * t
    xo, yo = r * np.cos(u), r * np.sin(u)
    vxo, vyo = -r * w * np.sin(u), r * w * np.cos(u)
    ci, si, cO, sO = np.cos(inc), np.sin(inc), np.cos(plane), np.sin(plane)
    X = np.array([cO * xo - sO * ci * yo, sO * xo + cO * ci * yo, si * yo])
    V = np.array([cO * vxo - sO * ci * vyo, sO * vxo + cO * ci * vyo, si * vyo])
    th = OMEGA_E * t
    c, s = np.cos(th), np.sin(th)
    Rz = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
    pos = Rz @ X
    vel = Rz @ V - np.cross([0, 0, OMEGA_E], pos)
    return pos, vel


def make_session(n_epochs=5, n_per_const=10, consts=("G", "R", "E", "C"), rx=None,
                 clocks=None, noise_m=0.0, prr_noise_mps=0.0, drift_mps=0.0, min_el_deg=5.0,
                 dt_s=1.0, seed=0, t0_ns=1_378_000_000_000_000_000):
    """Measurement table of a static receiver; returns (obs, truth dict)."""
    rng = np.random.default_rng(seed)
    rx = receiver_ecef() if rx is None else np.asarray(rx, float)
    clocks = clocks or {c: 1000.0 * (i + 1) + 37.5 * i for i, c in enumerate(consts)}
    up = rx / np.linalg.norm(rx)
    rows = []
    for e in range(n_epochs):
        t = 40_000.0 + e * dt_s
        for c in consts:
            for k in range(n_per_const):
                pos_rx, vel = _sv_state(c, k, n_per_const, t)
                d = pos_rx - rx
                if np.degrees(np.arcsin(d @ up / np.linalg.norm(d))) < min_el_deg:
                    continue
                # transmit-frame position: iterate light time, rotate back by +omega*tau
                tau = np.linalg.norm(d) / C
                for _ in range(3):
                    p_tx, v_tx = _sv_state(c, k, n_per_const, t - tau)
                    th = OMEGA_E * tau
                    p_rot = np.array([np.cos(th) * p_tx[0] + np.sin(th) * p_tx[1],
                                      -np.sin(th) * p_tx[0] + np.cos(th) * p_tx[1], p_tx[2]])
                    tau = np.linalg.norm(p_rot - rx) / C
                th = OMEGA_E * tau
                p_rot = np.array([np.cos(th) * p_tx[0] + np.sin(th) * p_tx[1],
                                  -np.sin(th) * p_tx[0] + np.cos(th) * p_tx[1], p_tx[2]])
                rho = np.linalg.norm(p_rot - rx)
                u = (p_rot - rx) / rho
                el = np.degrees(np.arcsin(u @ up))
                sig = 3.0 + 2.0 * rng.random()
                pr = rho + clocks[c] + noise_m * sig / 4.0 * rng.standard_normal()
                prr = (v_tx - 0) @ u + drift_mps + prr_noise_mps * rng.standard_normal()
                prn = k + 1 if c != "J" else 193 + k
                rows.append(dict(gps_time_ns=t0_ns + int(round(e * dt_s * 1e9)), sv=f"{c}{prn}",
                                 constellation=c, signal="L1", carrier_hz=1575.42e6, pseudorange_m=pr,
                                 pseudorange_sigma_m=sig, prr_mps=prr, prr_sigma_mps=0.1,
                                 cn0_dbhz=45.0 - 0.1 * (90 - el) / 3, sv_x_m=p_tx[0], sv_y_m=p_tx[1],
                                 sv_z_m=p_tx[2], sv_vx_mps=v_tx[0], sv_vy_mps=v_tx[1], sv_vz_mps=v_tx[2],
                                 sv_clock_m=0.0, sv_clock_drift_mps=0.0, iono_m=0.0, tropo_m=0.0,
                                 el_deg=el, az_deg=0.0))
    return pd.DataFrame(rows), {"rx": rx, "clocks": clocks}
