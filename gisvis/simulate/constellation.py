"""Synthetic five-constellation broadcast ephemeris and a RINEX 3 navigation writer.

The synthetic constellation imitates the 2023 sky (nominal orbits):

* GPS: 31 satellites in 6 planes (A-F, nodes 60 deg apart), a = 26 559.7 km,
  i = 55 deg, e ~ 0.01.
* GLONASS: 24 satellites, 3 planes, 8 slots each, a = 25 508 km, i = 64.8 deg,
  real slot -> FDMA channel table.  Broadcast as PZ-90 state vectors every
  30 min (UTC quarter hours) with zero luni-solar accelerations; the states
  come from a tight DOP853 integration of the GLONASS ICD force model
  (central + J2 + Earth rotation), started from a Keplerian state.
* Galileo: Walker 24/3/1, a = 29 600 km, i = 56 deg.
* BeiDou: MEO Walker 24/3/1 (a = 27 906 km, i = 55 deg), 5 IGSO (C06-C10,
  geosynchronous, i = 55 deg, figure-8 centred on 118 E) and 5 GEO (C01 140 E,
  C02 80 E, C03 110.5 E, C04 160 E, C05 58.75 E) broadcast in the BDS GEO
  frame (orbit elements in a frame tilted by +5 deg about x).
* QZSS: J02, J03, J04 on a quasi-zenith orbit (geosynchronous, i = 41 deg,
  e = 0.075, perigee argument 270 deg, figure-8 centred on 136 E) and J07
  quasi-geostationary at 127 E.

Keplerian satellites follow an exact two-body orbit with a secular node drift
(``omega_dot``); every record of a satellite describes the same orbit, so the
position is continuous across records and equals :func:`truth_ecef`.  The
orbit elements are given in the inertial frame that coincides with ECEF at
``t_ref_gps_s`` (the GPS day start of the session).  Records are hourly
(GPS/Galileo/QZSS at GPS hours, BeiDou at BDT hours), health 0, small clock
parameters.  Values are rounded to the 13 significant digits of a RINEX
``D19.12`` field, so writing the ephemeris and reading it back with
:func:`gisvis.gnss.readers.nav.read_nav` gives identical records.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from gisvis.errors import ParameterError
from gisvis.gnss import timesys as ts
from gisvis.gnss.constants import GLO_AE_M, GLO_GM, GLO_J2, GLO_OMEGA_E
from gisvis.gnss.readers.nav import KEPLER_COLUMNS, NavData, read_nav
from gisvis.gnss.orbits import SYSTEM_CONSTANTS

__all__ = [
    "synthetic_constellation",
    "synthetic_nav",
    "write_rinex3_nav",
    "truth_ecef",
    "glonass_truth_ecef",
    "GLONASS_CHANNELS",
    "BDS_GEO_SLOTS_DEG",
    "IONO_ALPHA",
    "IONO_BETA",
]

#: GLONASS slot -> FDMA channel k (antipodal slots share k), as broadcast in 2023.
GLONASS_CHANNELS = {1: 1, 2: -4, 3: 5, 4: 6, 5: 1, 6: -4, 7: 5, 8: 6, 9: -2, 10: -7, 11: 0, 12: -1,
                    13: -2, 14: -7, 15: 0, 16: -1, 17: 4, 18: -3, 19: 3, 20: 2, 21: 4, 22: -3,
                    23: 3, 24: 2}
#: BeiDou GEO slot longitudes (deg east) by PRN.
BDS_GEO_SLOTS_DEG = {1: 140.0, 2: 80.0, 3: 110.5, 4: 160.0, 5: 58.75}
#: Klobuchar coefficients written to the header (typical mid-activity values).
IONO_ALPHA = np.array([1.1176e-08, 1.4901e-08, -5.9605e-08, -1.1921e-07])
IONO_BETA = np.array([9.0112e04, 1.6384e04, -1.9661e05, -6.5536e04])

_GPS_PRNS = [p for p in range(1, 33) if p != 21]  # 31 satellites
_GAL_PRNS = [1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12, 13, 14, 15, 18, 19, 21, 24, 25, 26, 27, 30, 31, 33]
_BDS_MEO_PRNS = [11, 12, 14, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 32, 33, 34, 35, 36,
                 37, 41, 42, 43]
_GLO_MU, _GLO_AE, _GLO_J2, _GLO_WE = GLO_GM, GLO_AE_M, GLO_J2, GLO_OMEGA_E
_D5 = math.radians(5.0)


def _r13(v):
    """Round to 13 significant digits (a RINEX D19.12 field)."""
    return float(f"{float(v):.12E}")


def _geosync_a(sysc):
    mu, we = SYSTEM_CONSTANTS[sysc]
    return (mu / we**2) ** (1.0 / 3.0)


def synthetic_constellation(*, seed: int = 0) -> pd.DataFrame:
    """Orbit elements of the synthetic constellation (inertial frame at ``t_ref``).

    Parameters
    ----------
    seed : int, default 0
        Jitters the phases (< 2 deg), eccentricities and clock parameters.

    Returns
    -------
    pandas.DataFrame
        One row per satellite: ``sv`` (RINEX name, "G05"), ``constellation``,
        ``prn``, ``kind`` ("MEO", "IGSO", "GEO", "QZO"), ``a_m``, ``e``,
        ``i_rad``, ``raan_rad``, ``argp_rad``, ``m0_rad`` (at ``t_ref``),
        ``raan_dot_radps``, ``af0_s``, ``af1_sps``, ``tgd_s``, ``glo_channel``.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED]))
    rows = []

    def add(sysc, prn, kind, a, e, inc, raan, argp, m0, raan_dot=0.0):
        rows.append(dict(sv=f"{sysc}{prn:02d}", constellation=sysc, prn=prn, kind=kind, a_m=a, e=e,
                         i_rad=math.radians(inc), raan_rad=math.radians(raan) % (2 * math.pi),
                         argp_rad=math.radians(argp), m0_rad=math.radians(m0) % (2 * math.pi),
                         raan_dot_radps=raan_dot,
                         af0_s=rng.uniform(-1e-4, 1e-4), af1_sps=rng.uniform(-5e-12, 5e-12),
                         tgd_s=rng.uniform(-1e-8, 1e-8),
                         glo_channel=GLONASS_CHANNELS.get(prn, 0) if sysc == "R" else np.nan))

    jit = lambda: rng.uniform(-2.0, 2.0)  # noqa: E731 - phase jitter, deg
    # GPS: 6 planes, 5-6 slots, unevenly spaced like the real constellation.
    k = 0
    for p in range(6):
        n_slots = 6 if p == 0 else 5
        for s in range(n_slots):
            prn = _GPS_PRNS[k]
            k += 1
            add("G", prn, "MEO", 26_559_700.0, rng.uniform(0.002, 0.015), 55.0 + rng.uniform(-1, 1),
                60.0 * p + 17.0, rng.uniform(0, 360), 360.0 * s / n_slots + 13.0 * p + jit(),
                raan_dot=-8.0e-9)
    # Galileo / BeiDou MEO: Walker 24/3/1.
    for sysc, prns, a, inc, off in (("E", _GAL_PRNS, 29_600_000.0, 56.0, 40.0),
                                     ("C", _BDS_MEO_PRNS, 27_906_000.0, 55.0, 75.0)):
        for j, prn in enumerate(prns):
            p, s = divmod(j, 8)
            add(sysc, prn, "MEO", a, rng.uniform(0.0001, 0.002), inc, 120.0 * p + off,
                rng.uniform(0, 360), 45.0 * s + 15.0 * p + jit(), raan_dot=-7.0e-9)
    # BeiDou IGSO: 3 share a figure-8 at 118 E, 2 more at 95 E.
    for j, (prn, lam) in enumerate(((6, 118.0), (8, 118.0), (9, 118.0), (7, 95.0), (10, 95.0))):
        u0 = (120.0 * j) if lam == 118.0 else (180.0 * (j - 3) + 60.0)
        add("C", prn, "IGSO", _geosync_a("C"), rng.uniform(0.002, 0.008), 55.0, lam - u0, 0.0,
            u0 + jit())
    # BeiDou GEO: near-equatorial, at their slots.
    for prn, lam in BDS_GEO_SLOTS_DEG.items():
        raan = rng.uniform(0, 360)
        add("C", prn, "GEO", _geosync_a("C"), rng.uniform(0.0001, 0.0006), rng.uniform(0.3, 1.5),
            raan, 0.0, lam - raan)
    # GLONASS: 3 planes x 8 slots (slots 1-8, 9-16, 17-24).
    for slot in range(1, 25):
        p, s = divmod(slot - 1, 8)
        add("R", slot, "MEO", 25_508_000.0, rng.uniform(0.0002, 0.002), 64.8, 120.0 * p + 5.0,
            rng.uniform(0, 360), 45.0 * s + 15.0 * p + jit())
    # QZSS: three on a QZO sharing one figure-8 at 136 E, one quasi-GEO at 127 E.
    for j, prn in enumerate((2, 3, 4)):
        u0 = 120.0 * j
        add("J", prn, "QZO", _geosync_a("J"), 0.075, 41.0, 136.0 - u0, 270.0, u0 - 270.0 + jit())
    add("J", 7, "GEO", _geosync_a("J"), 0.0002, 0.1, 0.0, 0.0, 127.0)
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------- orbits

def _kepler_eci(el, dt):
    """Two-body position and velocity (inertial frame at t_ref) ``dt`` s after t_ref."""
    sysc = el["constellation"]
    mu = SYSTEM_CONSTANTS.get(sysc, (_GLO_MU, _GLO_WE))[0] if sysc != "R" else _GLO_MU
    a, e, inc = el["a_m"], el["e"], el["i_rad"]
    n = math.sqrt(mu / a**3)
    m = el["m0_rad"] + n * dt
    ea = m
    for _ in range(50):
        ea -= (ea - e * math.sin(ea) - m) / (1 - e * math.cos(ea))
    nu = math.atan2(math.sqrt(1 - e * e) * math.sin(ea), math.cos(ea) - e)
    r = a * (1 - e * math.cos(ea))
    p = a * (1 - e * e)
    raan = el["raan_rad"] + el["raan_dot_radps"] * dt
    u = el["argp_rad"] + nu
    cO, sO, ci, si = math.cos(raan), math.sin(raan), math.cos(inc), math.sin(inc)
    cu, su = math.cos(u), math.sin(u)
    pos = np.array([r * (cO * cu - sO * su * ci), r * (sO * cu + cO * su * ci), r * su * si])
    h = math.sqrt(mu * p)
    vr = math.sqrt(mu / p) * e * math.sin(nu)
    vt = h / r
    # d/dt of the node itself (raan_dot) moves the frame: include it for exactness.
    pdir = np.array([cO * cu - sO * su * ci, sO * cu + cO * su * ci, su * si])
    tdir = np.array([-cO * su - sO * cu * ci, -sO * su + cO * cu * ci, cu * si])
    vel = vr * pdir + vt * tdir + el["raan_dot_radps"] * np.array([-pos[1], pos[0], 0.0])
    return pos, vel


def _rot_z(th, v):
    """Passive rotation by ``th`` about z (inertial -> frame rotated by th)."""
    c, s = math.cos(th), math.sin(th)
    return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])


def truth_ecef(elements: pd.Series, t_ref_gps_s: float, gps_time_s) -> np.ndarray:
    """ECEF positions of a Keplerian synthetic satellite (the generating orbit).

    Parameters
    ----------
    elements : pandas.Series
        A row of :func:`synthetic_constellation` (not GLONASS).
    t_ref_gps_s : float
    gps_time_s : array_like of float

    Returns
    -------
    ndarray, shape (N, 3)
    """
    we = SYSTEM_CONSTANTS[elements["constellation"]][1]
    out = []
    for t in np.atleast_1d(np.asarray(gps_time_s, dtype=np.float64)):
        dt = t - t_ref_gps_s
        pos, _ = _kepler_eci(elements, dt)
        out.append(_rot_z(we * dt, pos))
    return np.array(out)


def _glo_rhs(_t, y):
    s = y.reshape(-1, 6)
    x, yy, z = s[:, 0], s[:, 1], s[:, 2]
    vx, vy, vz = s[:, 3], s[:, 4], s[:, 5]
    r2 = x * x + yy * yy + z * z
    r = np.sqrt(r2)
    a = 1.5 * _GLO_J2 * _GLO_MU * _GLO_AE**2 / (r2 * r2 * r)
    b = 5.0 * z * z / r2
    c = -_GLO_MU / (r2 * r) - a * (1.0 - b)
    w2 = _GLO_WE**2
    d = np.empty_like(s)
    d[:, 0], d[:, 1], d[:, 2] = vx, vy, vz
    d[:, 3] = (c + w2) * x + 2.0 * _GLO_WE * vy
    d[:, 4] = (c + w2) * yy - 2.0 * _GLO_WE * vx
    d[:, 5] = (c - 2.0 * a) * z
    return d.ravel()


def glonass_truth_ecef(elements: pd.DataFrame, t_ref_gps_s: float, gps_time_s) -> np.ndarray:
    """GLONASS generating trajectories: DOP853 (rtol 1e-13) of the ICD force model.

    Parameters
    ----------
    elements : pandas.DataFrame
        GLONASS rows of :func:`synthetic_constellation`; each starts at
        ``t_ref_gps_s`` from its Keplerian state.
    t_ref_gps_s : float
    gps_time_s : array_like of float, shape (T,)
        Times >= ``t_ref_gps_s``.

    Returns
    -------
    ndarray, shape (T, S, 6)
        ECEF position (m) and velocity (m/s) per time and satellite.
    """
    from scipy.integrate import solve_ivp

    t = np.atleast_1d(np.asarray(gps_time_s, dtype=np.float64)) - t_ref_gps_s
    if np.any(t < 0):
        raise ParameterError("GLONASS truth times must not precede t_ref")
    y0 = []
    for _, el in elements.iterrows():
        pos, vel = _kepler_eci(el, 0.0)
        # ECEF velocity at t_ref: inertial velocity minus omega x r.
        y0 += [*pos, vel[0] + _GLO_WE * pos[1], vel[1] - _GLO_WE * pos[0], vel[2]]
    order = np.argsort(t)
    ts_sorted = t[order]
    span = (0.0, max(float(ts_sorted[-1]), 1.0))
    sol = solve_ivp(_glo_rhs, span, np.array(y0), method="DOP853", t_eval=ts_sorted,
                    rtol=1e-13, atol=1e-7)
    out = np.empty((len(t), len(elements), 6))
    out[order] = sol.y.T.reshape(len(t), len(elements), 6)
    return out


def _rv2coe(r, v, mu):
    """State vector -> (a, e, i, raan, argp, M) of a non-circular, inclined orbit."""
    rn, vn = np.linalg.norm(r), np.linalg.norm(v)
    h = np.cross(r, v)
    hn = np.linalg.norm(h)
    inc = math.acos(h[2] / hn)
    raan = math.atan2(h[0], -h[1])
    a = 1.0 / (2.0 / rn - vn * vn / mu)
    p = hn * hn / mu
    e_vec = ((vn * vn - mu / rn) * r - np.dot(r, v) * v) / mu
    e = float(np.linalg.norm(e_vec))
    u = math.atan2(r[2] / math.sin(inc), r[0] * math.cos(raan) + r[1] * math.sin(raan))
    nu = math.atan2(math.sqrt(p / mu) * np.dot(r, v) / rn, p / rn - 1.0)
    argp = u - nu
    ea = math.atan2(math.sqrt(1 - e * e) * math.sin(nu), e + math.cos(nu))
    return a, e, inc, raan, argp, ea - e * math.sin(ea)


def _wrap(x):
    return (x + math.pi) % (2 * math.pi) - math.pi


# ----------------------------------------------------------------------------- records

def _civil(sec):
    """Seconds since 1980-01-06 (any scale) -> (y, mo, d, h, mi, s) integers."""
    t = np.datetime64("1980-01-06T00:00:00", "s") + np.timedelta64(int(round(sec)), "s")
    s = str(t)
    return (int(s[0:4]), int(s[5:7]), int(s[8:10]), int(s[11:13]), int(s[14:16]), int(s[17:19]))


def _kepler_record(el, toe_gps, t_ref):
    sysc = el["constellation"]
    mu, we = SYSTEM_CONSTANTS[sysc]
    dt = toe_gps - t_ref
    bds = sysc == "C"
    toe_sys = toe_gps - (ts.BDT_GPST_OFFSET_S if bds else 0.0)
    week_sys, toe_sow = divmod(int(round(toe_sys)), ts.SECONDS_PER_WEEK)
    week = week_sys - (ts.BDS_WEEK_OFFSET if bds else 0)
    if el["kind"] == "GEO" and bds:
        pos, vel = _kepler_eci(el, dt)
        th = we * dt
        rp, vp = _rot_z(th, pos), _rot_z(th, vel)  # inertial frame aligned with ECEF at toe
        c, s = math.cos(_D5), math.sin(_D5)
        # Inverse of the ICD's R_X(-5 deg): GK = R_X(+5 deg) applied back.
        rg = np.array([rp[0], c * rp[1] + s * rp[2], -s * rp[1] + c * rp[2]])
        vg = np.array([vp[0], c * vp[1] + s * vp[2], -s * vp[1] + c * vp[2]])
        a, e, inc, raan, argp, m = _rv2coe(rg, vg, mu)
        om0, omd = raan + we * toe_sow, 0.0
    else:
        a, e, inc, argp = el["a_m"], el["e"], el["i_rad"], el["argp_rad"]
        m = el["m0_rad"] + math.sqrt(mu / a**3) * dt
        omd = el["raan_dot_radps"]
        om0 = el["raan_rad"] + omd * dt - we * dt + we * toe_sow
    iod = int(round(toe_sow / 3600)) % 256
    rec = {
        "af0_s": el["af0_s"] + el["af1_sps"] * dt, "af1_sps": el["af1_sps"], "af2_sps2": 0.0,
        "iode": float(iod), "crs_m": 0.0, "delta_n_radps": 0.0, "m0_rad": _wrap(m),
        "cuc_rad": 0.0, "e": e, "cus_rad": 0.0, "sqrt_a_sqrtm": math.sqrt(a),
        "toe_sow_s": float(toe_sow), "cic_rad": 0.0, "omega0_rad": _wrap(om0), "cis_rad": 0.0,
        "i0_rad": inc, "crc_m": 0.0, "omega_rad": _wrap(argp), "omega_dot_radps": omd,
        "idot_radps": 0.0, "week": float(week), "health": 0.0,
        "tx_time_s": float(max(toe_sow - 1800, 0)),
    }
    if sysc in ("G", "J"):
        rec.update(l2_codes=1.0, l2p_flag=0.0, accuracy_m=2.0, tgd_s=el["tgd_s"], iodc=float(iod),
                   fit_interval_h=4.0)
    elif sysc == "E":
        rec.update(data_source=517.0, accuracy_m=3.12, bgd_e5a_e1_s=el["tgd_s"],
                   bgd_e5b_e1_s=el["tgd_s"] * 1.1)
    else:
        rec.update(accuracy_m=2.0, tgd1_s=el["tgd_s"], tgd2_s=el["tgd_s"] * 0.5, aodc=1.0)
    toc_sys = toe_sys
    return {k: _r13(v) for k, v in rec.items()}, toc_sys


def _record_times(start_gps_s, end_gps_s):
    """toe lists (GPS seconds): Kepler hourly, BeiDou at BDT hours, GLONASS UTC quarter hours."""
    lo, hi = start_gps_s - 1800.0, end_gps_s + 1800.0
    kep = np.arange(math.floor(lo / 3600) * 3600, hi + 1, 3600.0)
    kep = kep[(kep >= lo) & (kep <= hi)]
    bds = np.arange(math.floor(lo / 3600) * 3600 - 3600, hi + 3600, 3600.0) + ts.BDT_GPST_OFFSET_S
    bds = bds[(bds >= lo) & (bds <= hi)]
    leap = float(ts.leap_seconds(ts.gps_to_utc_s(start_gps_s)))
    # GLONASS: UTC hh:15 / hh:45, every instant within 900 s of one.
    k0 = math.ceil((start_gps_s - leap - 1800.0) / 1800.0)
    k1 = math.floor((end_gps_s - leap) / 1800.0)
    glo = 900.0 + 1800.0 * np.arange(k0, k1 + 1) + leap
    return kep, bds, glo, leap


def synthetic_nav(start_gps_s: float, *, duration_s: float = 3600.0, seed: int = 0) -> NavData:
    """A synthetic five-constellation broadcast ephemeris covering a session.

    Parameters
    ----------
    start_gps_s : float
        Session start, GPS seconds since 1980-01-06.
    duration_s : float, default 3600
        Session length; records are written so every instant of
        ``[start, start + duration]`` has one within the age limits of
        :data:`gisvis.gnss.orbits.DEFAULT_MAX_AGE_S` (the nearest ``toe`` is at
        most 30 min away, 15 min for GLONASS).
    seed : int, default 0
        See :func:`synthetic_constellation`.

    Returns
    -------
    NavData
        As :func:`gisvis.gnss.readers.nav.read_nav` returns it (it is read back from
        the RINEX 3 text of :func:`write_rinex3_nav`); ``files`` is
        ``["<synthetic seed=N>"]``; GPS Klobuchar coefficients and 18 leap
        seconds in the header.

    Raises
    ------
    ParameterError
        Non-finite start or non-positive duration.
    """
    if not (np.isfinite(start_gps_s) and np.isfinite(duration_s)) or duration_s <= 0:
        raise ParameterError(f"need a finite start and duration_s > 0, got {start_gps_s}, {duration_s}")
    start_gps_s = float(start_gps_s)
    t_ref = math.floor(start_gps_s / 86400.0) * 86400.0
    els = synthetic_constellation(seed=seed)
    kep_t, bds_t, glo_t, leap = _record_times(start_gps_s, start_gps_s + float(duration_s))
    rows = []
    for _, el in els[els.constellation != "R"].iterrows():
        for toe in (bds_t if el["constellation"] == "C" else kep_t):
            rec, toc_sys = _kepler_record(el, float(toe), t_ref)
            rows.append({"sv": el["sv"], "constellation": el["constellation"], "epoch_sys_s": toc_sys,
                         **rec})
    glo = els[els.constellation == "R"].reset_index(drop=True)
    if len(glo_t):
        states = glonass_truth_ecef(glo, t_ref, glo_t)
        for ti, toe in enumerate(glo_t):
            utc = toe - leap
            for si, el in glo.iterrows():
                st = states[ti, si]
                rec = {"clock_bias_s": el["af0_s"] + el["af1_sps"] * (toe - t_ref),
                       "gamma_n": el["af1_sps"] * 0.1,
                       "frame_time_s": float((utc % 86400.0) - 900.0) % 86400.0,
                       "x_m": st[0], "vx_mps": st[3], "ax_mps2": 0.0, "health": 0.0,
                       "y_m": st[1], "vy_mps": st[4], "ay_mps2": 0.0, "freq_num": float(el["glo_channel"]),
                       "z_m": st[2], "vz_mps": st[5], "az_mps2": 0.0, "age_days": 0.0}
                rows.append({"sv": el["sv"], "constellation": "R", "epoch_sys_s": utc, **rec})
    text = _render(rows, IONO_ALPHA, IONO_BETA, int(round(leap)))
    fd, tmp = tempfile.mkstemp(suffix=".rnx")
    try:
        with os.fdopen(fd, "w", newline="\n") as f:
            f.write(text)
        nav = read_nav(tmp)
    finally:
        os.unlink(tmp)
    nav.records["file"] = f"<synthetic seed={seed}>"
    nav.files = [f"<synthetic seed={seed}>"]
    return nav


# ----------------------------------------------------------------------------- writer

_KEP_FIELDS = {
    "G": KEPLER_COLUMNS[:20] + ["l2_codes", "week", "l2p_flag", "accuracy_m", "health", "tgd_s", "iodc",
                                "tx_time_s", "fit_interval_h"],
    "J": KEPLER_COLUMNS[:20] + ["l2_codes", "week", "l2p_flag", "accuracy_m", "health", "tgd_s", "iodc",
                                "tx_time_s", "fit_interval_h"],
    "E": KEPLER_COLUMNS[:20] + ["data_source", "week", None, "accuracy_m", "health", "bgd_e5a_e1_s",
                                "bgd_e5b_e1_s", "tx_time_s", None],
    "C": KEPLER_COLUMNS[:20] + [None, "week", None, "accuracy_m", "health", "tgd1_s", "tgd2_s",
                                "tx_time_s", "aodc"],
}
_GLO_FIELDS = ["clock_bias_s", "gamma_n", "frame_time_s", "x_km", "vx_kmps", "ax_kmps2", "health",
               "y_km", "vy_kmps", "ay_kmps2", "freq_num", "z_km", "vz_kmps", "az_kmps2", "age_days"]


def _fmt(v):
    if v is None or not np.isfinite(v):
        return " " * 19
    s = f"{float(v):19.12E}"
    if len(s) != 19:
        raise ParameterError(f"value {v!r} does not fit a RINEX D19.12 field")
    return s


def _render(rows, alpha, beta, leap):
    out = [f"{3.04:9.2f}{'':11s}{'N: GNSS NAV DATA':20s}{'M: MIXED':20s}RINEX VERSION / TYPE",
           f"{'gisvis':20s}{'gisvis':20s}{'':20s}PGM / RUN BY / DATE"]
    for key, vals in (("GPSA", alpha), ("GPSB", beta)):
        if vals is not None:
            body = f"{key:4s} " + "".join(f"{float(v):12.4E}" for v in vals)
            out.append(f"{body:60s}IONOSPHERIC CORR")
    if leap is not None:
        out.append(f"{int(leap):6d}{'':54s}LEAP SECONDS")
    out.append(f"{'':60s}END OF HEADER")
    for r in rows:
        y, mo, d, h, mi, s = _civil(r["epoch_sys_s"])
        head = f"{r['sv']:3s} {y:04d} {mo:02d} {d:02d} {h:02d} {mi:02d} {s:02d}"
        if r["constellation"] == "R":
            vals = []
            for n in _GLO_FIELDS:
                if n.endswith("_km"):
                    vals.append(r[n[:-3] + "_m"] / 1000.0)
                elif n.endswith("_kmps"):
                    vals.append(r[n[:-5] + "_mps"] / 1000.0)
                elif n.endswith("_kmps2"):
                    vals.append(r[n[:-6] + "_mps2"] / 1000.0)
                else:
                    vals.append(r.get(n))
        else:
            vals = [r.get(n) if n else None for n in _KEP_FIELDS[r["constellation"]]]
        out.append(head + "".join(_fmt(v) for v in vals[:3]))
        for k in range(3, len(vals), 4):
            out.append("    " + "".join(_fmt(v) for v in vals[k:k + 4]).rstrip())
    return "\n".join(out) + "\n"


def write_rinex3_nav(nav: NavData, path, *, overwrite: bool = False) -> Path:
    """Write broadcast ephemerides as a RINEX 3.04 mixed navigation file.

    Parameters
    ----------
    nav : NavData
        From :func:`synthetic_nav` or :func:`gisvis.gnss.readers.nav.read_nav`
        (GPS, GLONASS, Galileo, BeiDou, QZSS records).
    path : path-like
        Output file; a name ending in ``.gz`` is gzip-compressed (``read_nav``
        reads both).
    overwrite : bool, default False

    Returns
    -------
    pathlib.Path

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``overwrite`` is False.
    ParameterError
        A value does not fit a RINEX field.
    """
    from gisvis.gnss.signals import rinex_sv
    from gisvis.io.table import write_text

    rows = []
    names = rinex_sv(nav.records["sv"].to_numpy())  # canonical "J193" -> the file's "J01"
    for name, r in zip(names, nav.records.to_dict("records")):
        r["sv"] = name
        sysc = r["constellation"]
        if sysc == "R":
            epoch = float(ts.gps_to_utc_s(r["toe_gps_s"]))
        elif sysc == "C":
            epoch = r["toc_gps_s"] - ts.BDT_GPST_OFFSET_S
        else:
            epoch = r["toc_gps_s"]
        rows.append({**r, "epoch_sys_s": epoch})
    text = _render(rows, nav.iono_alpha, nav.iono_beta, nav.leap_seconds)
    return write_text(path, text, overwrite=overwrite, encoding="ascii")
