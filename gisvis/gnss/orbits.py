"""Satellite position, velocity and clock from broadcast ephemerides.

* GPS, QZSS, Galileo, BeiDou: IS-GPS-200 Keplerian algorithm with each
  system's constants (mu, Earth rotation rate); BeiDou GEO satellites
  (C01-C05, C59-C63) use the BDS ICD rotation (-5 deg about x, then Earth
  rotation by omega_E * tk).  Velocities are the analytic time derivatives.
* GLONASS: PZ-90 state vector of the nearest record integrated with RK4
  (60 s steps) under central gravity + J2 + Earth rotation + the record's
  luni-solar accelerations (GLONASS ICD A.3.1.2).  No PZ-90 -> ITRF
  transformation is applied (it is at the cm-dm level since PZ-90.11).
* Clock: ``dt_sv = af0 + af1*dt + af2*dt^2 + F*e*sqrt(A)*sin(E) - TGD*(f_ref/f)^2``
  (group delay of the reference single frequency: GPS/QZSS L1 C/A TGD,
  Galileo BGD matching the clock (E5b/E1 I/NAV, E5a/E1 F/NAV), BeiDou TGD1
  for B1I), GLONASS ``-tau_n + gamma_n * dt``.

**Sign convention**: ``sv_clock_m = c * dt_sv`` is *added* to a pseudorange
to correct it: ``pr + sv_clock_m = range + c*dt_rx + iono + tropo``.

Positions are in the ECEF frame at the time they are evaluated at (the
transmit time); :func:`gisvis.gnss.geometry.add_sv_states` rotates them into
the receive-time frame (Sagnac).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from gisvis.errors import EphemerisError, ParameterError
from gisvis.gnss import _kernels as K
from gisvis.gnss.constants import C_MPS, GM_BDS, GM_GAL, GM_GPS, OMEGA_E, OMEGA_E_BDS, STATE_COLUMNS
from gisvis.gnss.readers.nav import NavData
from gisvis.gnss.signals import normalize_sv

__all__ = ["sv_states", "sv_states_rel", "select_ephemeris", "DEFAULT_MAX_AGE_S", "SYSTEM_CONSTANTS", "STATE_COLUMNS"]

#: Largest accepted |t - toe| per system (seconds); beyond it the row is flagged.
DEFAULT_MAX_AGE_S = {"G": 7200.0, "J": 7200.0, "E": 14400.0, "C": 3600.0, "R": 1800.0}

#: (mu [m^3/s^2], omega_E [rad/s]) per system, from each ICD.
SYSTEM_CONSTANTS = {
    "G": (GM_GPS, OMEGA_E),
    "J": (GM_GPS, OMEGA_E),
    "E": (GM_GAL, OMEGA_E),
    "C": (GM_BDS, OMEGA_E_BDS),
}


def _is_bds_geo(prn):
    prn = np.asarray(prn)
    return (prn <= 5) | (prn >= 59)


def _usable(nav: NavData, use_unhealthy: bool) -> pd.DataFrame:
    rec = nav.records
    keep = np.ones(len(rec), bool) if use_unhealthy else (rec["health"].to_numpy() == 0)
    if "gal_fnav" in rec:
        # Galileo: prefer I/NAV where an I/NAV record exists for the same toe.
        gal = rec["constellation"].to_numpy() == "E"
        fnav = rec["gal_fnav"].to_numpy(bool) & gal
        inav_keys = set(zip(rec["sv"][gal & ~fnav & keep], rec["toe_gps_s"][gal & ~fnav & keep]))
        dup = np.array([(s, t) in inav_keys for s, t in zip(rec["sv"], rec["toe_gps_s"])]) & fnav
        keep &= ~dup
    return rec[keep]


def select_ephemeris(nav: NavData, sv, gps_time_s, *, max_age_s=None, use_unhealthy=False):
    """Pick, per row, the record with the nearest ``toe`` for that satellite.

    Parameters
    ----------
    nav : NavData
    sv : array_like of str, shape (N,)
        Satellite names in any spelling :func:`gisvis.gnss.signals.normalize_sv`
        accepts ("G5" or "G05", "J193" or "J01", "C16" or "B16"); the
        records' names are normalised too.
    gps_time_s : array_like of float, shape (N,)
    max_age_s : dict, optional
        Per system letter, the largest accepted ``|t - toe|`` (s); defaults to
        :data:`DEFAULT_MAX_AGE_S`.
    use_unhealthy : bool, default False
        Also consider records whose health flag is not 0.

    Returns
    -------
    rec : int64 ndarray, shape (N,)
        Row positions into ``nav.records`` (-1: no valid ephemeris).
    toe_age_s : float64 ndarray, shape (N,)
        ``t - toe`` of the chosen record (NaN where none).
    """
    sv = np.atleast_1d(np.asarray(sv, dtype=object))
    t = np.asarray(gps_time_s, dtype=np.float64)
    ages = dict(DEFAULT_MAX_AGE_S, **(max_age_s or {}))
    usable = _usable(nav, use_unhealthy)
    pos_in_nav = np.flatnonzero(nav.records.index.isin(usable.index))
    qinv, quniq = pd.factorize(sv, use_na_sentinel=False)  # hash once; the rest works on the few unique names
    quniq = normalize_sv(np.asarray(quniq, dtype=object))
    rec_sv = normalize_sv(usable["sv"].to_numpy())
    cats = pd.Index(sorted(set(rec_sv).union(quniq.tolist())))
    rcode = cats.get_indexer(rec_sv)
    qcode = cats.get_indexer(np.asarray(quniq))[qinv] if len(sv) else np.zeros(0, dtype=np.int64)
    toe = usable["toe_gps_s"].to_numpy(np.float64)
    base = np.nanmin(toe) if len(toe) else 0.0
    span = 1e10  # > any |t - toe| of interest, keeps keys exact in float64
    rkey = rcode * span + (toe - base)
    order = np.lexsort((toe, rcode))
    rkey_s = rkey[order]
    qkey = qcode * span + (t - base)
    hi = np.searchsorted(rkey_s, qkey)
    best = np.full(len(t), -1, dtype=np.int64)
    best_age = np.full(len(t), np.inf)
    for cand in (hi - 1, hi):
        ok = (cand >= 0) & (cand < len(rkey_s))
        c = np.clip(cand, 0, max(len(rkey_s) - 1, 0))
        if len(rkey_s) == 0:
            break
        r = order[c]
        ok &= rcode[r] == qcode
        age = np.abs(t - toe[r])
        better = ok & (age < best_age)
        best = np.where(better, r, best)
        best_age = np.where(better, age, best_age)
    cat_limit = np.array([ages.get(c[:1], 0.0) for c in cats], dtype=np.float64)
    limit = cat_limit[qcode] if len(sv) else np.zeros(0)
    valid = (best >= 0) & (best_age <= limit)
    out = np.where(valid, pos_in_nav[np.clip(best, 0, None)] if len(pos_in_nav) else -1, -1)
    toe_all = nav.records["toe_gps_s"].to_numpy(np.float64)
    age = np.where(valid, t - toe_all[np.clip(out, 0, None)], np.nan)
    return out.astype(np.int64), age


def _kepler_params(rec: pd.DataFrame, t_ref: float) -> np.ndarray:
    n = len(rec)
    p = np.zeros((n, K.N_KEPLER))
    if n == 0:
        return p
    g = rec.get
    p[:, K.K_TOE] = rec["toe_gps_s"].to_numpy(np.float64) - t_ref
    p[:, K.K_TOC] = rec["toc_gps_s"].to_numpy(np.float64) - t_ref
    for col, name in [
        (K.K_AF0, "af0_s"), (K.K_AF1, "af1_sps"), (K.K_AF2, "af2_sps2"), (K.K_CRS, "crs_m"),
        (K.K_DN, "delta_n_radps"), (K.K_M0, "m0_rad"), (K.K_CUC, "cuc_rad"), (K.K_E, "e"),
        (K.K_CUS, "cus_rad"), (K.K_SQA, "sqrt_a_sqrtm"), (K.K_CIC, "cic_rad"), (K.K_OM0, "omega0_rad"),
        (K.K_CIS, "cis_rad"), (K.K_I0, "i0_rad"), (K.K_CRC, "crc_m"), (K.K_OMG, "omega_rad"),
        (K.K_OMD, "omega_dot_radps"), (K.K_IDOT, "idot_radps"), (K.K_TOESOW, "toe_sow_s"),
    ]:
        p[:, col] = np.nan_to_num(g(name).to_numpy(np.float64))
    cons = rec["constellation"].to_numpy()
    mu = np.array([SYSTEM_CONSTANTS.get(c, SYSTEM_CONSTANTS["G"])[0] for c in cons])
    we = np.array([SYSTEM_CONSTANTS.get(c, SYSTEM_CONSTANTS["G"])[1] for c in cons])
    p[:, K.K_MU] = mu
    p[:, K.K_WE] = we
    p[:, K.K_F] = -2.0 * np.sqrt(mu) / C_MPS**2
    p[:, K.K_GEO] = ((cons == "C") & _is_bds_geo(rec["prn"].to_numpy())).astype(np.float64)
    return p


def _glonass_params(rec: pd.DataFrame, t_ref: float) -> np.ndarray:
    p = np.zeros((len(rec), K.N_GLONASS))
    if len(rec) == 0:
        return p
    p[:, 0] = rec["toe_gps_s"].to_numpy(np.float64) - t_ref
    cols = ["clock_bias_s", "gamma_n", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps",
            "ax_mps2", "ay_mps2", "az_mps2"]
    for i, c in enumerate(cols):
        p[:, 1 + i] = np.nan_to_num(rec[c].to_numpy(np.float64))
    return p


def sv_states_rel(nav, sv, t_ref, dt, carrier_hz=None, max_age_s=None, use_unhealthy=False):
    """Satellite states at ``t_ref + dt`` as arrays: :func:`sv_states` without the table.

    The time is split into an integer reference and small offsets so that callers who
    iterate on the transmit time (the light-time loops of :mod:`gisvis.gnss.geometry` and
    :mod:`gisvis.simulate.scenario`) keep full float64 precision on ``dt``.

    Parameters
    ----------
    nav : NavData
        From :func:`gisvis.gnss.readers.nav.read_nav`.
    sv : ndarray of str, shape (N,)
        Canonical satellite names.
    t_ref : float
        Reference GPS time in whole seconds.
    dt : ndarray of float, shape (N,)
        Offsets from ``t_ref`` (s).
    carrier_hz, max_age_s, use_unhealthy
        As in :func:`sv_states`.

    Returns
    -------
    states : ndarray, shape (N, 8)
        The columns of :data:`STATE_COLUMNS`; NaN where ``ok`` is False.
    ok : ndarray of bool, shape (N,)
        A valid ephemeris was found.
    age : ndarray of float, shape (N,)
        ``t - toe`` of the chosen record (s).

    Raises
    ------
    EphemerisError
        No row at all has a valid ephemeris.
    ParameterError
        ``sv`` and ``dt`` are not 1-D of equal length.
    """
    sv = np.asarray(sv)
    dt = np.asarray(dt, dtype=np.float64)
    if sv.shape != dt.shape or sv.ndim != 1:
        raise ParameterError(f"sv and times must be 1-D of equal length, got {sv.shape} and {dt.shape}")
    rec_idx, age = select_ephemeris(nav, sv, t_ref + dt, max_age_s=max_age_s, use_unhealthy=use_unhealthy)
    if len(sv) and not np.any(rec_idx >= 0):
        raise EphemerisError(
            f"none of the {len(sv)} rows ({len(np.unique(sv))} satellites) has a valid ephemeris "
            f"in {', '.join(nav.files) or 'the navigation data'}"
        )
    records = nav.records
    cons = records["constellation"].to_numpy()
    out = np.full((len(sv), 8), np.nan)
    is_glo = cons == "R"
    for glo in (False, True):
        sel_rec = np.flatnonzero(is_glo == glo)
        if len(sel_rec) == 0:
            continue
        local = np.full(len(records), -1, dtype=np.int64)
        local[sel_rec] = np.arange(len(sel_rec))
        r = np.where(rec_idx >= 0, local[np.clip(rec_idx, 0, None)], -1)
        rows = np.flatnonzero(r >= 0)
        if len(rows) == 0:
            continue
        sub = records.iloc[sel_rec]
        if glo:
            res = K.glonass_states(_glonass_params(sub, t_ref), r[rows], dt[rows])
        else:
            res = K.kepler_states(_kepler_params(sub, t_ref), r[rows], dt[rows])
        out[rows] = res
    ok = rec_idx >= 0
    # Group delay of the reference frequency, scaled to the signal's carrier.
    gd = records["group_delay_s"].to_numpy(np.float64)[np.clip(rec_idx, 0, None)]
    if carrier_hz is not None:
        f = np.asarray(carrier_hz, dtype=np.float64)
        fref = records["ref_freq_hz"].to_numpy(np.float64)[np.clip(rec_idx, 0, None)]
        scale = np.where(np.isfinite(f) & np.isfinite(fref) & (f > 0), (fref / np.where(f > 0, f, 1.0)) ** 2, 1.0)
        gd = gd * scale
    out[:, 6] -= np.where(ok, np.nan_to_num(gd), 0.0)
    out[:, 6:8] *= C_MPS
    return out, ok, age


def sv_states(nav: NavData, sv, gps_time_s, *, carrier_hz=None, max_age_s=None, use_unhealthy=False):
    """Satellite ECEF states and clocks from broadcast ephemerides, vectorised.

    Parameters
    ----------
    nav : NavData
        From :func:`gisvis.gnss.readers.nav.read_nav`.
    sv : array_like of str, shape (N,)
        Satellite names, canonical ("G5", "R7", "E21", "C16", "J194") or any
        spelling :func:`gisvis.gnss.signals.normalize_sv` accepts ("G05", "J02").
    gps_time_s : array_like of float, shape (N,)
        GPS time (seconds since 1980-01-06) at which to evaluate -- normally
        the signal transmit time.
    carrier_hz : array_like of float, shape (N,), optional
        Signal carrier frequency; the group delay is scaled by
        ``(f_ref / f)^2``.  Default: the reference frequency (GPS L1, E1, B1I).
    max_age_s : dict, optional
        Overrides of :data:`DEFAULT_MAX_AGE_S` (per system letter).
    use_unhealthy : bool, default False
        Use records flagged unhealthy.

    Returns
    -------
    pandas.DataFrame, N rows
        ``sv_x_m, sv_y_m, sv_z_m`` (ECEF at ``gps_time_s``), ``sv_vx_mps,
        sv_vy_mps, sv_vz_mps``, ``sv_clock_m`` (c * dt_sv, relativistic
        correction and group delay included; add it to the pseudorange),
        ``sv_clock_drift_mps``, ``eph_ok`` (bool), ``toe_age_s`` (t - toe).
        Rows without a valid ephemeris are NaN with ``eph_ok`` False; their
        count is in ``.attrs["n_missing"]``.

    Raises
    ------
    EphemerisError
        No row at all has a valid ephemeris.
    ParameterError
        ``sv`` and ``gps_time_s`` differ in shape.
    """
    t = np.atleast_1d(np.asarray(gps_time_s, dtype=np.float64))
    sv = np.atleast_1d(np.asarray(sv))
    finite = t[np.isfinite(t)]
    t_ref = float(np.floor(np.median(finite))) if len(finite) else 0.0
    out, ok, age = sv_states_rel(nav, sv, t_ref, t - t_ref, carrier_hz, max_age_s, use_unhealthy)
    df = pd.DataFrame(out, columns=STATE_COLUMNS)
    df["eph_ok"] = ok
    df["toe_age_s"] = age
    df.attrs["n_missing"] = int((~ok).sum())
    return df
