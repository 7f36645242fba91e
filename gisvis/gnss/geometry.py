"""Receiver-side geometry: transmit time, Sagnac, iono/tropo delays, el/az, frames.

* Transmit time: ``t_tx_sv = t_rx - pr/c`` is the transmit time on the
  satellite's clock (exact by the definition of a pseudorange, whatever the
  receiver clock error); the GPS transmit time is ``t_tx_sv - dt_sv(t_tx)``,
  iterated three times (dt_sv changes by < 1e-11 s per s).
* Sagnac: the position at ``t_tx`` (ECEF frame of ``t_tx``) is rotated by
  ``omega_E * tau`` about z into the ECEF frame of the reception time; tau is
  the geometric travel time when the receiver position is known (iterated),
  else ``(pr + sv_clock_m) / c`` (a receiver clock error of 1 ms then moves
  the satellite by ~2 m).
* Ionosphere: GPS Klobuchar (IS-GPS-200 20.3.3.5.2.5) with the header's GPS
  alpha/beta, used for every constellation and scaled by ``(f_L1 / f)^2``.
* Troposphere: Saastamoinen zenith delays with a standard atmosphere
  (1013.25 hPa, 15 C at sea level, lapse 6.5 K/km, relative humidity 50 %)
  and the Black & Eisner mapping ``1.001 / sqrt(0.002001 + sin^2 el)``
  (~1/sin el above 10 deg, finite at the horizon); NaN below the horizon.
* Frames: ECEF <-> geodetic (WGS 84, EPSG:4978 / EPSG:4979) and any map CRS
  are :mod:`gisvis.geo`'s (re-exported here); el/az by the standard ENU
  rotation, azimuth clockwise from north in [0, 360), elevation in degrees.
"""

from __future__ import annotations

import numpy as np

from gisvis.errors import EphemerisError, ParameterError
# The frames are core primitives; re-exported here, where the GNSS code has always found them.
from gisvis.geo import crs_to_ecef, ecef_to_crs, ecef_to_geodetic, geodetic_to_ecef
from gisvis.gnss import orbits
from gisvis.gnss.constants import C_MPS, OMEGA_E, SECONDS_PER_WEEK

__all__ = [
    "OMEGA_E",
    "F_L1_HZ",
    "ecef_to_geodetic",
    "geodetic_to_ecef",
    "ecef_to_crs",
    "crs_to_ecef",
    "el_az",
    "sagnac_rotate",
    "klobuchar_m",
    "tropo_m",
    "add_sv_states",
    "add_el_az",
]

F_L1_HZ = 1575.42e6


def _rx_array(receiver_ecef, n):
    r = np.asarray(receiver_ecef, dtype=np.float64)
    if r.shape == (3,):
        r = np.broadcast_to(r, (n, 3))
    if r.shape != (n, 3):
        raise ParameterError(f"receiver_ecef must have shape (3,) or ({n}, 3), got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ParameterError("receiver_ecef holds non-finite values")
    return r


def el_az(receiver_ecef, sv_ecef):
    """Elevation and azimuth (degrees) of satellites seen from a receiver.

    Parameters
    ----------
    receiver_ecef : array_like, shape (3,) or (N, 3)
    sv_ecef : array_like, shape (N, 3)

    Returns
    -------
    el_deg, az_deg : ndarray, shape (N,)
        Azimuth clockwise from north in [0, 360); elevation above the
        ellipsoid's tangent plane.
    """
    s = np.atleast_2d(np.asarray(sv_ecef, dtype=np.float64))
    r = _rx_array(receiver_ecef, len(s))
    lat, lon, _ = ecef_to_geodetic(r[:, 0], r[:, 1], r[:, 2])
    la, lo = np.radians(lat), np.radians(lon)
    d = s - r
    sl, cl, so, co = np.sin(la), np.cos(la), np.sin(lo), np.cos(lo)
    e = -so * d[:, 0] + co * d[:, 1]
    nn = -sl * co * d[:, 0] - sl * so * d[:, 1] + cl * d[:, 2]
    u = cl * co * d[:, 0] + cl * so * d[:, 1] + sl * d[:, 2]
    el = np.degrees(np.arctan2(u, np.hypot(e, nn)))
    az = np.degrees(np.arctan2(e, nn)) % 360.0
    return el, az


def sagnac_rotate(sv_ecef, tau_s):
    """Rotate positions/vectors of the transmit-time frame into the receive-time frame.

    The Earth turns by ``omega_E * tau`` while the signal travels, so a point
    fixed in the old frame appears rotated by ``-omega_E * tau`` about z.
    """
    v = np.atleast_2d(np.asarray(sv_ecef, dtype=np.float64))
    th = OMEGA_E * np.asarray(tau_s, dtype=np.float64)
    c, s = np.cos(th), np.sin(th)
    out = v.copy()
    out[:, 0] = c * v[:, 0] + s * v[:, 1]
    out[:, 1] = -s * v[:, 0] + c * v[:, 1]
    return out


def klobuchar_m(alpha, beta, lat_deg, lon_deg, el_deg, az_deg, gps_time_s, *, carrier_hz=None):
    """Klobuchar ionospheric slant delay (IS-GPS-200 20.3.3.5.2.5) in metres.

    Parameters
    ----------
    alpha, beta : array_like, shape (4,)
        Broadcast coefficients (s, s/semicircle^n; s, s/semicircle^n).
    lat_deg, lon_deg, el_deg, az_deg, gps_time_s : array_like, broadcastable
        Receiver geodetic position, satellite elevation/azimuth, GPS time.
    carrier_hz : array_like, optional
        Scale the L1 delay by ``(f_L1 / f)^2``.

    Returns
    -------
    ndarray
        Delay in metres (L1 unless ``carrier_hz``); at night the model floor
        is ``F * 5 ns * c`` (F the obliquity factor, 1 at zenith).
    """
    a = np.asarray(alpha, dtype=np.float64)
    b = np.asarray(beta, dtype=np.float64)
    if a.shape != (4,) or b.shape != (4,):
        raise ParameterError("alpha and beta must each hold 4 coefficients")
    phi_u = np.asarray(lat_deg, float) / 180.0
    lam_u = np.asarray(lon_deg, float) / 180.0
    el = np.asarray(el_deg, float) / 180.0
    az = np.radians(np.asarray(az_deg, float))
    psi = 0.0137 / (el + 0.11) - 0.022
    phi_i = np.clip(phi_u + psi * np.cos(az), -0.416, 0.416)
    lam_i = lam_u + psi * np.sin(az) / np.cos(phi_i * np.pi)
    phi_m = phi_i + 0.064 * np.cos((lam_i - 1.617) * np.pi)
    t = np.mod(4.32e4 * lam_i + np.mod(np.asarray(gps_time_s, float), 86400.0), 86400.0)
    f = 1.0 + 16.0 * (0.53 - el) ** 3
    per = np.maximum(b[0] + phi_m * (b[1] + phi_m * (b[2] + phi_m * b[3])), 72000.0)
    amp = np.maximum(a[0] + phi_m * (a[1] + phi_m * (a[2] + phi_m * a[3])), 0.0)
    x = 2.0 * np.pi * (t - 50400.0) / per
    delay = f * np.where(np.abs(x) < 1.57, 5e-9 + amp * (1.0 - x**2 / 2.0 + x**4 / 24.0), 5e-9)
    out = delay * C_MPS
    if carrier_hz is not None:
        out = out * (F_L1_HZ / np.asarray(carrier_hz, float)) ** 2
    return out


def tropo_m(lat_deg, h_m, el_deg, *, rel_humidity=0.5):
    """Saastamoinen slant tropospheric delay (m) with a standard atmosphere.

    Parameters
    ----------
    lat_deg, h_m, el_deg : array_like, broadcastable
        Receiver latitude and ellipsoidal height (clipped to [-500, 9000] m),
        satellite elevation.
    rel_humidity : float, default 0.5

    Returns
    -------
    ndarray
        Slant delay in metres (zenith ~2.3-2.4 m at sea level); NaN for
        ``el_deg < 0``.
    """
    lat = np.radians(np.asarray(lat_deg, float))
    h = np.clip(np.asarray(h_m, float), -500.0, 9000.0)
    el = np.asarray(el_deg, float)
    pres = 1013.25 * (1.0 - 2.2557e-5 * h) ** 5.2568
    temp = 15.0 - 6.5e-3 * h + 273.16
    e = 6.108 * rel_humidity * np.exp((17.15 * temp - 4684.0) / (temp - 38.45))
    zhd = 0.0022768 * pres / (1.0 - 0.00266 * np.cos(2.0 * lat) - 0.00028 * h / 1e3)
    zwd = 0.002277 * (1255.0 / temp + 0.05) * e
    sel = np.sin(np.radians(el))
    mapping = 1.001 / np.sqrt(0.002001 + sel * sel)
    return np.where(el >= 0.0, (zhd + zwd) * mapping, np.nan)


def add_sv_states(obs_df, nav=None, sp3=None, clk=None, receiver_ecef=None, *, max_age_s=None, n_iter=3):
    """Add satellite states at the signal transmit time to a measurement table.

    Parameters
    ----------
    obs_df : pandas.DataFrame
        Columns ``gps_time_ns`` (int64 receiver time, ns since the GPS epoch),
        ``sv``, ``pseudorange_m``; optional ``carrier_hz`` (group-delay and
        ionosphere frequency scaling; L1/E1/B1I assumed where missing).
    nav : NavData, optional
        Broadcast ephemerides (and the Klobuchar coefficients).
    sp3, clk : SP3Data, ClkData, optional
        Precise orbits/clocks; used instead of ``nav`` for the states when
        given (``nav`` then only serves the ionosphere).
    receiver_ecef : array_like, shape (3,) or (N, 3), optional
        Receiver ECEF position: enables the geometric Sagnac travel time and
        the ``iono_m``/``tropo_m`` columns (NaN without it).
    max_age_s : dict, optional
        Ephemeris age limits, see :func:`gisvis.gnss.orbits.sv_states`.
    n_iter : int, default 3
        Transmit-time / light-time iterations.

    Returns
    -------
    pandas.DataFrame
        A copy of ``obs_df`` with ``sv_x_m, sv_y_m, sv_z_m`` (ECEF frame of the
        reception time, i.e. Sagnac applied), ``sv_vx_mps, sv_vy_mps,
        sv_vz_mps``, ``sv_clock_m`` (add to the pseudorange),
        ``sv_clock_drift_mps``, ``eph_ok``, ``tx_time_gps_s``, ``iono_m``,
        ``tropo_m``.  ``.attrs["n_missing"]`` counts rows without ephemeris.

    Raises
    ------
    ParameterError
        Neither ``nav`` nor ``sp3`` given, or missing columns.
    EphemerisError
        No row has a valid ephemeris.
    """
    if nav is None and sp3 is None:
        raise ParameterError("add_sv_states needs nav= (broadcast) or sp3= (precise orbits)")
    missing = [c for c in ("gps_time_ns", "sv", "pseudorange_m") if c not in obs_df.columns]
    if missing:
        raise ParameterError(f"obs_df lacks column(s) {missing}")
    df = obs_df.copy()
    n = len(df)
    t_ns = df["gps_time_ns"].to_numpy(np.int64)
    sv = df["sv"].to_numpy().astype(str)
    pr = df["pseudorange_m"].to_numpy(np.float64)
    f = df["carrier_hz"].to_numpy(np.float64) if "carrier_hz" in df else None
    t_ref = int(np.median(t_ns) // 1_000_000_000) if n else 0
    dt_rx = (t_ns - np.int64(t_ref) * 1_000_000_000).astype(np.float64) / 1e9
    t_tx_sv = dt_rx - pr / C_MPS
    rx = None if receiver_ecef is None else _rx_array(receiver_ecef, n)

    def states(t_rel):
        if sp3 is not None:
            from gisvis.gnss.precise import sp3_states_rel

            return sp3_states_rel(sp3, sv, float(t_ref), t_rel, clk)
        out, ok, _ = orbits.sv_states_rel(nav, sv, float(t_ref), t_rel, f, max_age_s)
        return out, ok

    t_tx = t_tx_sv.copy()
    for _ in range(max(1, int(n_iter))):
        st, ok = states(np.where(np.isfinite(t_tx), t_tx, 0.0))
        t_tx = t_tx_sv - np.nan_to_num(st[:, 6]) / C_MPS
    st, ok = states(t_tx)
    ok &= np.isfinite(pr)
    if n and not ok.any():
        raise EphemerisError("no measurement row has a valid satellite state")
    pos, vel = st[:, 0:3], st[:, 3:6]
    if rx is not None:
        tau = np.linalg.norm(pos - rx, axis=1) / C_MPS
        for _ in range(max(1, int(n_iter))):
            tau = np.linalg.norm(sagnac_rotate(pos, tau) - rx, axis=1) / C_MPS
    else:
        tau = (pr + st[:, 6]) / C_MPS
    pos_r = sagnac_rotate(pos, tau)
    vel_r = sagnac_rotate(vel, tau)
    for i, c in enumerate(("sv_x_m", "sv_y_m", "sv_z_m")):
        df[c] = np.where(ok, pos_r[:, i], np.nan)
    for i, c in enumerate(("sv_vx_mps", "sv_vy_mps", "sv_vz_mps")):
        df[c] = np.where(ok, vel_r[:, i], np.nan)
    df["sv_clock_m"] = np.where(ok, st[:, 6], np.nan)
    df["sv_clock_drift_mps"] = np.where(ok, st[:, 7], np.nan)
    df["eph_ok"] = ok
    df["tx_time_gps_s"] = np.where(ok, t_ref + t_tx, np.nan)
    iono = np.full(n, np.nan)
    tropo = np.full(n, np.nan)
    if rx is not None and ok.any():
        el, az = el_az(rx, np.where(ok[:, None], pos_r, rx + 1.0))
        lat, lon, h = ecef_to_geodetic(rx[:, 0], rx[:, 1], rx[:, 2])
        tropo = np.where(ok, tropo_m(lat, h, el), np.nan)
        if nav is not None and nav.iono_alpha is not None and nav.iono_beta is not None:
            fr = np.where(np.isfinite(f) & (f > 0), f, F_L1_HZ) if f is not None else None
            t_abs = (t_ref % SECONDS_PER_WEEK) + dt_rx
            iono = klobuchar_m(nav.iono_alpha, nav.iono_beta, lat, lon, np.clip(el, 0.0, 90.0), az, t_abs,
                               carrier_hz=fr)
            iono = np.where(ok & (el >= 0.0), iono, np.nan)
    df["iono_m"] = iono
    df["tropo_m"] = tropo
    df.attrs["n_missing"] = int((~ok).sum())
    return df


def add_el_az(df, receiver_ecef):
    """Add ``el_deg`` and ``az_deg`` from ``sv_x_m, sv_y_m, sv_z_m`` and a receiver position.

    Parameters
    ----------
    df : pandas.DataFrame
        With satellite ECEF columns (e.g. from :func:`add_sv_states`).
    receiver_ecef : array_like, shape (3,) or (N, 3)

    Returns
    -------
    pandas.DataFrame
        A copy with ``el_deg`` and ``az_deg`` (NaN where the satellite position is).
    """
    missing = [c for c in ("sv_x_m", "sv_y_m", "sv_z_m") if c not in df.columns]
    if missing:
        raise ParameterError(f"df lacks column(s) {missing}; run add_sv_states first")
    out = df.copy()
    s = out[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy(np.float64)
    rx = _rx_array(receiver_ecef, len(out))
    good = np.all(np.isfinite(s), axis=1)
    el, az = el_az(rx, np.where(good[:, None], s, rx + 1.0)) if len(out) else (np.zeros(0), np.zeros(0))
    out["el_deg"] = np.where(good, el, np.nan)
    out["az_deg"] = np.where(good, az, np.nan)
    return out
