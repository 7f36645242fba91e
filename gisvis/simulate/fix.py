"""The simulated phone's own position (the log's ``Fix`` records): ``phone_fixes``, ``filter_positions``.

A phone reports a *filtered solution of its own measurements*, so in a street
canyon its fix carries the same NLOS bias as a plain all-satellite solution.
The simulator derives the ``Fix`` from the logged pseudoranges the same way
(no random draw: deterministic for a given log):

1. **Per-epoch WLS** (:func:`gisvis.gnss.wls.solve_wls`) with every valid
   received satellite, reflected (NLOS) ones included: one signal per
   satellite (:func:`gisvis.gnss.wls.primary_signals`), weights
   ``1 / sigma**2`` from ``ReceivedSvTimeUncertaintyNanos``, one clock per
   constellation, satellite states from the session's broadcast ephemeris
   (:func:`gisvis.gnss.geometry.add_sv_states`).  Three passes: the first
   without atmosphere, the next ones with the Klobuchar ionosphere and the
   Saastamoinen troposphere at the epoch's previous-pass position (epochs
   without one: the median of the others; a phone uses its last fix).  Epochs that are not solved or
   that ``solve_wls`` flags ``outlier`` (not converged, GDOP > 50, > 1 km
   off) give no measurement to the filter.
2. **Constant-position Kalman filter** (a random-walk position, first order),
   in a local east-north-up frame at the first usable fix, each axis
   independently::

       P- = P + q dt                  (prediction; the position is kept)
       K  = P- / (P- + R)
       x  = x + K (z - x),  P = (1 - K) P-

   with ``z`` the WLS position, ``R_e = R_n = (s hdop)**2 / 2``,
   ``R_u = (s vdop)**2``, ``s = max(rms_residual_m, floor_m)`` (the epoch's
   residual scatter: large where reflected signals disagree), ``q`` the
   profile's ``fix_q_h_m2ps`` (east, north) and ``fix_q_v_m2ps`` (up).  The
   first usable epoch starts the filter at ``x = z, P = R``; epochs before
   it have no fix (no ``Fix`` record).  An epoch without a measurement keeps
   the position and grows ``P``.
3. **Reported accuracy**: ``accuracy_m = sqrt(P_e + P_n)`` (horizontal 1-sigma
   radius), ``vaccuracy_m = sqrt(P_u)``, floored at ``floor_m``.

A static session's fix mean is therefore (up to the filter's start
transient) the mean of the all-satellite WLS fixes: unbiased in an open
field, pulled towards the reflected signals' extra paths in a canyon.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from gisvis._validate import positive
from gisvis.errors import InsufficientSatellitesError, ParameterError

__all__ = ["filter_positions", "phone_fixes", "wls_fixes", "enu_rotation"]


def enu_rotation(lat_deg, lon_deg) -> np.ndarray:
    """3x3 rotation taking ECEF offsets to local east, north, up at (lat, lon)."""
    la, lo = np.radians(float(lat_deg)), np.radians(float(lon_deg))
    return np.array([[-np.sin(lo), np.cos(lo), 0.0],
                     [-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)],
                     [np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)]])


def filter_positions(t_s, z_m, r_m2, ok, *, q_m2ps):
    """Constant-position (random-walk) Kalman filter, independent per axis.

    Parameters
    ----------
    t_s : ndarray, shape (E,)
        Epoch times (s), increasing.
    z_m : ndarray, shape (E, A)
        Measured positions (any axes, e.g. ENU).
    r_m2 : ndarray, shape (E, A)
        Measurement variances.
    ok : ndarray of bool, shape (E,)
        Epochs with a usable measurement.
    q_m2ps : array_like, shape (A,)
        Process-noise spectral density per axis (m^2/s).

    Returns
    -------
    x_m : ndarray, shape (E, A)
        Filtered positions; NaN before the first usable epoch.
    p_m2 : ndarray, shape (E, A)
        Their variances.

    Raises
    ------
    ParameterError
        Shapes disagree, non-increasing times or a negative process noise.
    """
    t = np.asarray(t_s, np.float64).ravel()
    z = np.asarray(z_m, np.float64)
    r = np.asarray(r_m2, np.float64)
    good = np.asarray(ok, bool).ravel()
    q = np.asarray(q_m2ps, np.float64).ravel()
    if z.ndim != 2 or z.shape != r.shape or z.shape[0] != len(t) or len(good) != len(t) or \
            q.shape != (z.shape[1],):
        raise ParameterError(f"filter_positions: shapes disagree (t {t.shape}, z {z.shape}, r {r.shape}, "
                             f"ok {good.shape}, q {q.shape})")
    if np.any(np.diff(t) < 0) or not np.all(q >= 0):
        raise ParameterError("filter_positions needs non-decreasing times and q_m2ps >= 0")
    good = good & np.isfinite(z).all(axis=1) & np.isfinite(r).all(axis=1) & (r > 0).all(axis=1)
    x_out = np.full(z.shape, np.nan)
    p_out = np.full(z.shape, np.nan)
    x = p = None
    for k in range(len(t)):
        if x is None:
            if not good[k]:
                continue
            x, p = z[k].copy(), r[k].copy()
        else:
            p = p + q * (t[k] - t[k - 1])
            if good[k]:
                gain = p / (p + r[k])
                x = x + gain * (z[k] - x)
                p = (1.0 - gain) * p
        x_out[k], p_out[k] = x, p
    return x_out, p_out


def wls_fixes(raw: pd.DataFrame, nav, *, n_passes: int = 3) -> pd.DataFrame:
    """All-satellite WLS of a measurement table (step 1 of the module docstring).

    The first pass has no atmosphere; each further pass computes the
    ionosphere and troposphere at the previous pass's epoch position.
    Returns the :func:`gisvis.gnss.wls.solve_wls` table of the last pass.
    """
    from gisvis.gnss.geometry import add_sv_states
    from gisvis.gnss.wls import solve_wls

    f = solve_wls(add_sv_states(raw, nav))
    k = None
    for _ in range(int(n_passes) - 1):
        xyz = f[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy(np.float64).copy()
        use = (f["status"].to_numpy() == "ok") & ~f["outlier"].to_numpy(bool) & np.isfinite(xyz).all(axis=1)
        if not use.any():
            raise InsufficientSatellitesError("no epoch of the log gives a usable WLS position for the phone's fix")
        xyz[~use] = np.median(xyz[use], axis=0)
        if k is None:
            k = np.searchsorted(f["gps_time_ns"].to_numpy(np.int64), raw["gps_time_ns"].to_numpy(np.int64))
        f = solve_wls(add_sv_states(raw, nav, receiver_ecef=xyz[k]))
    return f


def phone_fixes(raw: pd.DataFrame, nav, *, q_h_m2ps: float, q_v_m2ps: float, floor_m: float = 1.0) -> pd.DataFrame:
    """The phone's filtered position per epoch (module docstring).

    Parameters
    ----------
    raw : pandas.DataFrame
        Measurement table as :func:`gisvis.gnss.readers.android.read_android` gives it.
    nav : NavData
    q_h_m2ps, q_v_m2ps : float
        Process noise of the horizontal axes and of the up axis (m^2/s).
    floor_m : float, default 1
        Floor of the residual scale and of the reported accuracies.

    Returns
    -------
    pandas.DataFrame
        One row per epoch of ``raw``: ``gps_time_ns``, ``x_ecef_m, y_ecef_m,
        z_ecef_m``, ``lat_deg, lon_deg, alt_m``, ``accuracy_m``,
        ``vaccuracy_m``, ``n_used`` (satellites of the epoch's WLS) and the
        WLS position ``wls_x_ecef_m, wls_y_ecef_m, wls_z_ecef_m``; NaN before
        the first usable epoch.

    Raises
    ------
    InsufficientSatellitesError
        No epoch gives a usable WLS position.
    """
    from gisvis.gnss.geometry import ecef_to_geodetic

    positive("floor_m", floor_m)
    f = wls_fixes(raw, nav)
    xyz = f[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy(np.float64)
    ok = (f["status"].to_numpy() == "ok") & ~f["outlier"].to_numpy(bool) & np.isfinite(xyz).all(axis=1)
    t_ns = f["gps_time_ns"].to_numpy(np.int64)
    ref = xyz[np.argmax(ok)]
    lat0, lon0, _ = ecef_to_geodetic(*ref)
    rot = enu_rotation(lat0, lon0)
    z = (xyz - ref) @ rot.T
    s = np.maximum(f["rms_residual_m"].to_numpy(np.float64), floor_m)
    hd, vd = f["hdop"].to_numpy(np.float64), f["vdop"].to_numpy(np.float64)
    r = np.column_stack([(s * hd) ** 2 / 2, (s * hd) ** 2 / 2, (s * vd) ** 2])
    x, p = filter_positions((t_ns - t_ns[0]) / 1e9, z, r, ok, q_m2ps=[q_h_m2ps, q_h_m2ps, q_v_m2ps])
    out = ref + x @ rot
    lat, lon, h = ecef_to_geodetic(out[:, 0], out[:, 1], out[:, 2])
    return pd.DataFrame({
        "gps_time_ns": t_ns, "x_ecef_m": out[:, 0], "y_ecef_m": out[:, 1], "z_ecef_m": out[:, 2],
        "lat_deg": lat, "lon_deg": lon, "alt_m": h,
        "accuracy_m": np.maximum(np.sqrt(p[:, 0] + p[:, 1]), floor_m),
        "vaccuracy_m": np.maximum(np.sqrt(p[:, 2]), floor_m),
        "n_used": np.where(np.isfinite(x[:, 0]), f["n_sats"].to_numpy(np.int64), 0),
        "wls_x_ecef_m": xyz[:, 0], "wls_y_ecef_m": xyz[:, 1], "wls_z_ecef_m": xyz[:, 2]})
