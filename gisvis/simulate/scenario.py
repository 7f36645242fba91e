"""Simulated smartphone GNSS sessions on a DSM: ``simulate_session``, ``write_session``.

Signal model of one measurement (epoch ``k``, satellite ``s``, signal ``f``)::

    pr = rho + c b_k + isb_f - sv_clock_m + iono_f + tropo + extra + e
    prr = rho_dot + c d_k - sv_clock_drift_mps + d(extra)/dt + e_dot

* ``rho``: geometric range from the truth antenna at true GPS time ``t_k`` to
  the satellite at the transmit time (light-time iterated, Sagnac rotation),
  satellite states from the broadcast ephemeris
  (:mod:`gisvis.gnss.orbits`: the ephemeris *is* the truth orbit);
* ``b_k``, ``d_k``: receiver clock error (s) and drift (random walk);
  the log's time tag is ``t_k + b_k``;
* ``isb_f``: phone inter-system / inter-frequency bias (m);
* ``sv_clock_m``: broadcast satellite clock incl. relativity and group delay
  (``c dt_sv``, as :func:`gisvis.gnss.orbits.sv_states` returns it);
* ``iono_f``: Klobuchar with the navigation header coefficients, scaled by
  ``(f_L1/f)^2``; ``tropo``: Saastamoinen + Black-Eisner
  (:mod:`gisvis.gnss.geometry`), so the reader's correction chain removes
  them exactly;
* ``extra``: reflected extra path (NLOS) from the DSM image-method search;
* ``e``: code noise ``k 10^(-cn0/20)`` plus, for direct signals, wall-distance
  dependent AR(1) multipath and a coexisting reflection's code error.

The phone's own ``Fix`` records are not drawn around the truth: like a real
phone's, they are a filtered solution of its own measurements -- a per-epoch
WLS with every received satellite (reflected ones included) over the logged
pseudoranges, smoothed by a constant-position Kalman filter whose variance
gives the reported accuracy (:mod:`gisvis.simulate.fix`).  In a canyon they
carry the NLOS bias of the all-satellite solution; they involve no random
draw, so they are deterministic per seed like the rest of the log.

DSM heights are taken as ellipsoidal heights (no geoid model) when the
truth is turned into ECEF.  Azimuths in the labels are true azimuths; the
ray casting uses grid azimuths (true minus meridian convergence).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from gisvis.errors import (
    CoverageError, CRSError, EphemerisError, InsufficientSatellitesError, NodataError, OutputExistsError,
    ParameterError,
)
from gisvis.gnss import orbits
from gisvis.gnss import timesys as ts
from gisvis._validate import finite, in_range, positive, positive_int
from gisvis.geo import crs_to_ecef, ecef_to_geodetic, meridian_convergence
from gisvis.gnss.geometry import el_az, klobuchar_m, sagnac_rotate, tropo_m
from gisvis.gnss.readers.nav import NavData, read_nav
from gisvis.sample import SESSION_FILES, SESSION_STATIONS
from gisvis.simulate import propagation as P
from gisvis.simulate.logger import encode_received_sv_time, format_gnss_log
from gisvis.simulate.phone import get_phone

__all__ = ["Session", "simulate_session", "write_session", "read_session", "scenario_session",
           "SCENARIOS", "DEFAULT_START"]

C_MPS = ts.C_MPS
DEFAULT_START = "2023-03-14T02:00:00"
#: Sample-scene environments -> station id of :func:`gisvis.sample.campus_stations`.
SCENARIOS = SESSION_STATIONS

_CTYPE = {"G": 1, "R": 3, "J": 4, "C": 5, "E": 6}
_F = {("G", "L1"): 1575.42e6, ("G", "L5"): 1176.45e6, ("J", "L1"): 1575.42e6, ("J", "L5"): 1176.45e6,
      ("E", "E1"): 1575.42e6, ("E", "E5a"): 1176.45e6, ("C", "B1I"): 1561.098e6, ("C", "B2a"): 1176.45e6}
_PRIMARY = {"G": "L1", "J": "L1", "E": "E1", "C": "B1I", "R": "G1"}
_SECONDARY = {"G": "L5", "J": "L5", "E": "E5a", "C": "B2a"}
_CODE = {"L1": "C", "L5": "Q", "E1": "C", "E5a": "Q", "B1I": "I", "B2a": "P", "G1": "C"}
# GPS satellites with L5 (Block IIF / III PRNs, 2023).
_GPS_L5 = {1, 3, 4, 6, 8, 9, 10, 11, 14, 18, 23, 24, 25, 26, 27, 28, 30, 32}
# android.location.GnssMeasurement state words of a fully locked signal.
_STATE_OK = {"G": 16431, "J": 16431, "E": 23560, "C": 16431, "R": 33007}
_STATE_BDS_GEO = 17163
_STATE_GLO_NO_TOD = 1 | 2 | 64
_STATE_NO_TOW = 1 | 2 | 4


@dataclasses.dataclass
class Session:
    """A simulated session.

    Attributes
    ----------
    raw : pandas.DataFrame
        The measurement table exactly as :func:`gisvis.gnss.readers.android.read_android`
        parses the written log (valid rows only).
    labels : pandas.DataFrame
        One row per epoch x satellite above the mask x signal: ``gps_time_ns``
        (the receiver tag, joins ``raw``), ``truth_gps_time_ns``, ``sv``
        (Android name, ``"J193"``), ``rinex_sv``, ``signal``, ``los`` (bool),
        ``path`` ("LOS", "NLOS-reflected", "blocked"), ``received`` (in the
        log), ``valid`` (passes the reader's state checks), ``extra_delay_m``,
        ``el_deg``, ``az_deg`` (true), ``cn0_dbhz``, ``pr_error_m`` (the
        pseudorange error left after clock, ISB, iono and tropo: extra path +
        noise + multipath), ``wall_dist_m``, ``reflector_x_m/_y_m/_z_m``.
    truth : pandas.DataFrame
        Per epoch: ``t_s``, ``gps_time_ns``, ``x_m, y_m, z_m`` (DSM CRS),
        ``lat_deg, lon_deg, h_m``, ``x_ecef_m, y_ecef_m, z_ecef_m``,
        ``clock_bias_ns``, ``clock_drift_nsps``.
    nav : NavData
    log_text : str
        The GnssLogger file.
    params : dict
        The parameters (JSON-ready) and summary counts.
    measurements : pandas.DataFrame
        The simulated rows written to the log (incl. invalid ones) with the
        simulated ``pseudorange_m`` / ``prr_mps`` before encoding.
    fixes : pandas.DataFrame
        The phone's ``Fix`` records as :func:`gisvis.gnss.readers.android.read_android`
        parses the written log (rounded as logged).
    phone_fix : pandas.DataFrame
        The same fixes unrounded, one row per epoch (NaN before the first
        fix), with the underlying WLS position (:mod:`gisvis.simulate.fix`).
    """

    raw: pd.DataFrame
    labels: pd.DataFrame
    truth: pd.DataFrame
    nav: NavData
    log_text: str
    params: dict
    measurements: pd.DataFrame
    fixes: pd.DataFrame | None = None
    phone_fix: pd.DataFrame | None = None


def _start_gps(start, start_gps_s):
    if start_gps_s is not None:
        return finite("start_gps_s", start_gps_s, nonneg=True)
    try:
        t = np.datetime64(str(start).replace("Z", ""), "ns")
    except ValueError:
        raise ParameterError(f"start must be an ISO date-time (UTC), got {start!r}") from None
    utc_s = (t - np.datetime64("1980-01-06T00:00:00", "ns")).astype(np.int64) / 1e9
    return float(ts.utc_to_gps_s(utc_s))


def _load_dsm(dsm):
    from gisvis.io.raster import read_dsm

    arr, grid = read_dsm(dsm)
    if grid.crs is None:
        raise CRSError("the DSM has no CRS; the simulator needs one to place the receiver on Earth")
    return arr, grid


def _positions(arr, grid, truth_xy, track, t_rel, observer_height_m):
    from gisvis.horizon.sweep import observer_z

    if track is not None:
        tr = np.asarray(track, dtype=np.float64)
        if tr.ndim != 2 or tr.shape[1] != 3 or len(tr) < 1 or not np.isfinite(tr).all():
            raise ParameterError("track must be a sequence of finite (t_s, x, y) triples")
        tr = tr[np.argsort(tr[:, 0], kind="stable")]
        if tr[0, 0] > t_rel[0] + 1e-9 or tr[-1, 0] < t_rel[-1] - 1e-9:
            raise ParameterError(
                f"track covers t = {tr[0, 0]}..{tr[-1, 0]} s but the session needs 0..{t_rel[-1]} s")
        x = np.interp(t_rel, tr[:, 0], tr[:, 1])
        y = np.interp(t_rel, tr[:, 0], tr[:, 2])
    else:
        try:
            x0, y0 = (float(v) for v in truth_xy)
        except (TypeError, ValueError):
            raise ParameterError(f"truth_xy must be an (x, y) pair, got {truth_xy!r}") from None
        if not (np.isfinite(x0) and np.isfinite(y0)):
            raise ParameterError(f"truth_xy must be finite, got {truth_xy!r}")
        x = np.full(len(t_rel), x0)
        y = np.full(len(t_rel), y0)
    inside = grid.contains(x, y)
    if not inside.all():
        k = int(np.argmin(inside))
        raise CoverageError(f"truth point ({x[k]:.3f}, {y[k]:.3f}) lies outside the DSM bounds {grid.bounds}")
    zs = observer_z(arr, grid, x, y)
    if not np.isfinite(zs).all():
        k = int(np.argmin(np.isfinite(zs)))
        raise NodataError(f"the DSM has no data under the truth point ({x[k]:.3f}, {y[k]:.3f})")
    return x, y, zs + float(observer_height_m)


def _get_nav(nav, start_gps, duration_s, seed):
    from gisvis.simulate.constellation import synthetic_nav

    if nav is None:
        return synthetic_nav(start_gps, duration_s=duration_s, seed=seed)
    if isinstance(nav, NavData):
        return nav
    return read_nav(nav)


def _usable_svs(nav):
    """RINEX names ("G05", "J02") of the healthy satellites, sorted: the simulator's internal ids."""
    from gisvis.gnss.signals import rinex_sv

    rec = nav.records
    rec = rec[(rec["health"] == 0) & rec["constellation"].isin(list(_CTYPE))]
    return sorted(set(rinex_sv(rec["sv"].unique()).tolist()))


def simulate_session(dsm, truth_xy=None, *, start_gps_s=None, start=DEFAULT_START, duration_s=300.0,
                     rate_hz=1.0, nav=None, phone="pixel-like", seed=0, observer_height_m=1.5, track=None,
                     reflections=True, mask_deg=0.0, max_reflection_dist_m=80.0, progress=False) -> Session:
    """Simulate a smartphone GNSS raw-measurement session at a point (or along a track) on a DSM.

    Parameters
    ----------
    dsm : path-like or (ndarray, Grid)
        Surface model with a projected CRS (metres).
    truth_xy : (float, float), optional
        Static antenna position (DSM CRS); not needed with ``track``.
    start_gps_s : float, optional
        Session start in GPS seconds; overrides ``start``.
    start : str, default "2023-03-14T02:00:00"
        Session start, ISO date-time in UTC.
    duration_s : float, default 300
    rate_hz : float, default 1
    nav : path-like, NavData or None
        Broadcast ephemeris; None generates the synthetic five-constellation
        one (:func:`gisvis.simulate.constellation.synthetic_nav`, same seed).
    phone : str or PhoneProfile, default "pixel-like"
        See :mod:`gisvis.simulate.phone`.
    seed : int, default 0
        Every random draw derives from it (the same seed gives a
        byte-identical log).
    observer_height_m : float, default 1.5
        Antenna height above the DSM surface.
    track : sequence of (t_s, x, y), optional
        Walked track, seconds from the start; linearly interpolated.
        CLI: none (``gisvis simulate`` takes a static antenna, ``--x/--y``).
    reflections : bool, default True
        Blocked signals may arrive by a wall reflection; False drops them.
        Also off for the ``"ideal"`` phone.
    mask_deg : float, default 0
        Elevation mask (satellites below are not tracked).
    max_reflection_dist_m : float, default 80
    progress : bool, default False
        tqdm bar over the simulation stages.

    Returns
    -------
    Session

    Raises
    ------
    ParameterError
        Zero-length session, bad rate / mask / height / track.
    CoverageError, NodataError
        The truth point lies outside the DSM or on nodata.
    CRSError
        The DSM has no CRS.
    InsufficientSatellitesError
        No satellite is above the mask with a valid healthy ephemeris.
    """
    prof = get_phone(phone)
    positive("duration_s", duration_s)
    positive("rate_hz", rate_hz)
    n_ep = int(round(float(duration_s) * float(rate_hz)))
    if n_ep < 1:
        raise ParameterError(f"duration_s * rate_hz gives no epoch ({duration_s} s at {rate_hz} Hz)")
    in_range("mask_deg", mask_deg, 0.0, 90.0)
    finite("observer_height_m", observer_height_m)
    positive_int("seed", seed, minimum=0)
    t0 = _start_gps(start, start_gps_s)
    bar = _bar(progress, 5)
    arr, grid = _load_dsm(dsm)
    dt_ep = 1.0 / float(rate_hz)
    t_rel = np.arange(n_ep) * dt_ep
    x, y, z = _positions(arr, grid, truth_xy, track, t_rel, observer_height_m)
    nav = _get_nav(nav, t0, float(duration_s), int(seed))
    bar.update()

    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xC10C]))
    # Truth antenna in ECEF (DSM height taken as ellipsoidal).
    rx = np.column_stack(crs_to_ecef(x, y, z, grid.crs))
    lat, lon, h = ecef_to_geodetic(rx[:, 0], rx[:, 1], rx[:, 2])
    vel = np.zeros_like(rx)
    if n_ep > 1 and track is not None:
        vel = np.gradient(rx, t_rel, axis=0)
    conv = meridian_convergence(grid.crs, x, y)

    svs = np.array(_usable_svs(nav), dtype=object)
    if len(svs) == 0:
        raise InsufficientSatellitesError("the navigation data holds no healthy GPS/GLONASS/Galileo/"
                                          "BeiDou/QZSS satellite")
    S = len(svs)
    ek = np.repeat(np.arange(n_ep), S)
    sv_row = np.tile(svs, n_ep)
    t_ref = float(math.floor(t0))
    dt_rx = (t0 - t_ref) + t_rel[ek]
    P_rx = rx[ek]
    tau = np.full(len(ek), 0.075)
    try:
        for _ in range(4):
            st, ok, _a = orbits.sv_states_rel(nav, sv_row, t_ref, dt_rx - tau)
            pos = sagnac_rotate(np.nan_to_num(st[:, :3]), tau)
            tau = np.linalg.norm(pos - P_rx, axis=1) / C_MPS
    except EphemerisError as e:
        raise InsufficientSatellitesError(f"no satellite has a valid ephemeris during the session: {e}") from e
    good = ok & np.isfinite(st[:, :3]).all(axis=1)
    el = np.full(len(ek), -90.0)
    az = np.zeros(len(ek))
    if good.any():
        e_, a_ = el_az(P_rx[good], pos[good])
        el[good], az[good] = e_, a_
    vis = good & (el > max(float(mask_deg), 0.0))
    if not vis.any():
        raise InsufficientSatellitesError(
            f"no satellite above the {mask_deg} deg mask with a healthy ephemeris during the session")
    bar.update()

    # ---- propagation on the DSM (one row per epoch x visible satellite)
    idx = np.flatnonzero(vis)
    ek_v, sv_v = ek[idx], sv_row[idx]
    azg = (az[idx] - conv[ek_v]) % 360.0
    use_refl = bool(reflections) and prof.name != "ideal"
    facets = P.facets_near(P.wall_facets(arr, grid), x, y, max_reflection_dist_m)
    tr = P.trace_paths(arr, grid, x[ek_v], y[ek_v], z[ek_v], el[idx], azg, facets=facets,
                       reflections=use_refl or prof.multipath_ratio > 0, max_dist_m=max_reflection_dist_m)
    los = tr["los"]
    refl_ok = np.isfinite(tr["extra_m"])
    if not use_refl:
        refl_ok &= los  # keep only the multipath of direct signals
    path = np.where(los, "LOS", np.where(refl_ok, "NLOS-reflected", "blocked")).astype(object)
    wall_d = P.wall_distance_m(facets, x, y)[ek_v] if len(facets) else np.full(len(idx), np.inf)
    bar.update()

    # ---- signals
    sig_rows = []
    cons_v = np.array([s[0] for s in sv_v])
    prn_v = np.array([int(s[1:]) for s in sv_v])
    for sec in (False, True):
        for j in range(len(idx)):
            c = cons_v[j]
            if not sec:
                sig_rows.append((j, _PRIMARY[c], False))
            elif prof.dual_frequency and c in _SECONDARY and (
                    (c == "G" and prn_v[j] in _GPS_L5) or c in ("E", "J") or (c == "C" and prn_v[j] >= 19)):
                sig_rows.append((j, _SECONDARY[c], True))
    jj = np.array([r[0] for r in sig_rows], dtype=np.int64)
    signal = np.array([r[1] for r in sig_rows], dtype=object)
    is_sec = np.array([r[2] for r in sig_rows], dtype=bool)
    order = np.lexsort((is_sec, prn_v[jj], np.array([_CTYPE[c] for c in cons_v[jj]]), ek_v[jj]))
    jj, signal, is_sec = jj[order], signal[order], is_sec[order]
    n = len(jj)
    cons = cons_v[jj]
    prn = prn_v[jj]
    glo_k = _glonass_channels(nav)
    carrier = np.array([(1602e6 + glo_k.get(f"R{p:02d}", 0) * 0.5625e6) if c == "R" else _F[(c, s)]
                        for c, s, p in zip(cons, signal, prn)])
    rows_all = idx[jj]  # into the epoch x sv grid
    e_row = ek[rows_all]
    el_r, az_r = el[rows_all], az[rows_all]
    path_r = path[jj]
    los_r = los[jj]
    extra_r = np.where(path_r == "NLOS-reflected", tr["extra_m"][jj], np.nan)
    mp_extra = np.where(los_r, tr["extra_m"][jj], np.nan)  # a coexisting reflection of a direct signal

    # Satellite states for each signal (group delay depends on the carrier).
    st_s, _, _ = orbits.sv_states_rel(nav, sv_row[rows_all], t_ref, dt_rx[rows_all] - tau[rows_all], carrier)
    sat = sagnac_rotate(st_s[:, :3], tau[rows_all])
    satv = sagnac_rotate(st_s[:, 3:6], tau[rows_all])
    rxp = rx[e_row]
    rho_vec = sat - rxp
    rho = np.linalg.norm(rho_vec, axis=1)
    u = rho_vec / rho[:, None]
    rho_dot = np.einsum("ij,ij->i", satv - vel[e_row], u)

    # ---- random processes (series = satellite x signal, along epochs)
    series_key = pd.Series([f"{a}|{b}" for a, b in zip(sv_row[rows_all], signal)])
    skeys, sidx = np.unique(series_key.to_numpy(), return_inverse=True)
    n_ser = len(skeys)
    ns = prof.noise_scale
    g_cn0 = P.ar1(rng, n_ep, (n_ser,), sigma=prof.cn0_sigma_db, tau_s=prof.cn0_tau_s, dt_s=dt_ep)
    g_nlos = P.ar1(rng, n_ep, (n_ser,), sigma=prof.nlos_cn0_sigma_db, tau_s=3.0, dt_s=dt_ep)
    g_mp = P.ar1(rng, n_ep, (n_ser,), sigma=1.0, tau_s=prof.multipath_tau_s, dt_s=dt_ep)
    w_pr = rng.standard_normal(n)
    w_prr = rng.standard_normal(n)
    atten = rng.uniform(*prof.nlos_atten_db, size=n_ser)
    u_inv = rng.uniform(size=n)
    rng.standard_normal((n_ep, 3))  # formerly the fix noise; drawn so later draws keep their values

    wavelength = C_MPS / carrier
    cn0 = P.cn0_los_dbhz(el_r, base_dbhz=prof.cn0_base_dbhz, slope_dbhz=prof.cn0_slope_dbhz)
    cn0 = cn0 + np.where(is_sec, prof.l5_cn0_offset_db, 0.0) + g_cn0[e_row, sidx]
    nlos = path_r == "NLOS-reflected"
    cn0 = np.where(nlos, cn0 - atten[sidx] + g_nlos[e_row, sidx], cn0)
    has_mp = np.isfinite(mp_extra) & (prof.multipath_ratio > 0)
    phase = 2.0 * np.pi * np.nan_to_num(mp_extra) / wavelength
    fade = 20.0 * np.log10(np.abs(1.0 + prof.multipath_ratio * np.exp(1j * phase)))
    cn0 = np.where(has_mp, cn0 + fade, cn0)
    cn0 = np.round(cn0, 1)
    received = (path_r != "blocked") & (cn0 >= prof.cn0_threshold_dbhz)

    sigma = P.pr_sigma_m(cn0, sigma_at_30_m=prof.sigma_at_30_m)
    sigma = np.round(sigma / C_MPS * 1e9, 1) * C_MPS * 1e-9  # as logged (0.1 ns)
    mp_sigma = prof.multipath_sigma_m * np.exp(-wall_d[jj] / prof.multipath_scale_m)
    mp = np.where(los_r, mp_sigma * g_mp[e_row, sidx], 0.0)
    mp = mp + np.where(has_mp, prof.multipath_ratio * np.minimum(np.nan_to_num(mp_extra), 15.0) * np.cos(phase),
                       0.0)
    err = ns * (sigma * w_pr + mp) + np.nan_to_num(extra_r)

    # Receiver clock: bias (ns) and drift (ns/s) random walk.
    drift0 = rng.uniform(-prof.clock_drift_nsps, prof.clock_drift_nsps)
    bias0 = rng.uniform(-prof.clock_bias_ns, prof.clock_bias_ns)
    drift = drift0 + np.concatenate([[0.0], np.cumsum(
        rng.standard_normal(n_ep - 1) * prof.clock_drift_walk_nsps * math.sqrt(dt_ep))])
    bias_ns = bias0 + np.concatenate([[0.0], np.cumsum(0.5 * (drift[1:] + drift[:-1]) * dt_ep)])

    isb = np.array([0.0 if (c == "G" and s == "L1") else prof.isb_m.get(f"{c}:{s}", prof.isb_m.get(c, 0.0))
                    for c, s in zip(cons, signal)])  # GPS L1 is the reference
    tropo = tropo_m(lat[e_row], h[e_row], el_r)
    if nav.iono_alpha is not None and nav.iono_beta is not None:
        t_abs = (t_ref % ts.SECONDS_PER_WEEK) + dt_rx[rows_all] + bias_ns[e_row] * 1e-9
        iono = klobuchar_m(nav.iono_alpha, nav.iono_beta, lat[e_row], lon[e_row], np.clip(el_r, 0, 90), az_r,
                           t_abs, carrier_hz=carrier)
    else:
        iono = np.zeros(n)
    clk_m = st_s[:, 6]
    pr = rho + bias_ns[e_row] * 1e-9 * C_MPS + isb - clk_m + iono + tropo + err

    # Rates: geometry + clock drift - satellite clock drift (+ extra-path rate for NLOS).
    ex_grid = np.full((n_ep, n_ser), np.nan)
    ex_grid[e_row, sidx] = extra_r
    with np.errstate(invalid="ignore"):
        ex_rate = np.gradient(ex_grid, dt_ep, axis=0) if n_ep > 1 else np.zeros_like(ex_grid)
    ex_rate = np.nan_to_num(ex_rate[e_row, sidx])
    prr_sigma = np.where(nlos, prof.nlos_prr_sigma_mps, prof.prr_sigma_mps)
    prr = rho_dot + drift[e_row] * 1e-9 * C_MPS - st_s[:, 7] + ex_rate + ns * prr_sigma * w_prr
    prr = np.round(prr, 2)

    # State words (a few GLONASS without TOD / BeiDou without TOW, rejected by the reader).
    state = np.array([_STATE_OK[c] for c in cons])
    state[(cons == "C") & (prn <= 5)] = _STATE_BDS_GEO
    bad = (u_inv < prof.invalid_fraction) & np.isin(cons, ["R", "C"])
    state[bad & (cons == "R")] = _STATE_GLO_NO_TOD
    state[bad & (cons == "C")] = _STATE_NO_TOW
    valid = ~bad
    bar.update()

    # ---- encode the epochs and measurements
    leap = int(round(float(ts.leap_seconds(ts.gps_to_utc_s(t0)))))
    t_true_ns = np.int64(round(t0 * 1e9)) + np.round(t_rel * 1e9).astype(np.int64)
    b_floor = np.floor(bias_ns)
    tag_int = t_true_ns + b_floor.astype(np.int64)
    tag_frac = bias_ns - b_floor
    boot_ns = np.int64(3_600_000_000_000 + int(rng.integers(0, 10**12)))
    time_nanos = boot_ns + (t_true_ns - t_true_ns[0])
    full_bias = time_nanos - tag_int - 1
    bias_field = 1.0 - tag_frac
    gps_tag_ns = (time_nanos - full_bias) - np.rint(bias_field).astype(np.int64)
    utc_ms = (tag_int + 315_964_800 * 1_000_000_000 - leap * 1_000_000_000) // 1_000_000
    rec = received
    rsv, toff = encode_received_sv_time(tag_int[e_row], tag_frac[e_row], pr, cons, leap)
    # TimeOffsetNanos is logged to 1e-3 ns (0.3 mm); the simulated range is the logged one.
    toff_q = np.round(toff, 3)
    pr = pr + (toff_q - toff) * 1e-9 * C_MPS
    err = err + (toff_q - toff) * 1e-9 * C_MPS
    toff = toff_q
    period_amb = np.where(cons == "R", 2_000_000_000, 6_000_000_000)
    rsv = np.where(bad, np.mod(rsv, period_amb), rsv)
    svid = np.where(cons == "J", prn + 192, prn)
    sv_and = np.array([f"{c}{s}" for c, s in zip(cons, svid)], dtype=object)
    isb_ns = np.round(isb / C_MPS * 1e9, 3)
    epochs = {"utc_ms": utc_ms, "time_nanos": time_nanos, "full_bias_ns": full_bias, "bias_ns": bias_field,
              "bias_sigma_ns": np.full(n_ep, 10.0), "drift_nsps": drift + ns * rng.normal(0, 0.5, n_ep),
              "drift_sigma_nsps": np.full(n_ep, 1.0), "leap_s": leap, "chipset_ns": time_nanos + 12_345}
    m = np.flatnonzero(rec)
    raw_d = {"epoch": e_row[m], "svid": svid[m], "ctype": np.array([_CTYPE[c] for c in cons[m]]),
             "toff_ns": toff[m], "state": state[m], "rsv_ns": rsv[m], "rsv_sigma_ns": (sigma / C_MPS * 1e9)[m],
             "cn0_dbhz": cn0[m], "prr_mps": prr[m], "prr_sigma_mps": prr_sigma[m], "carrier_hz": carrier[m],
             "multipath": np.where(has_mp | nlos, 1, 2)[m], "baseband_cn0_dbhz": cn0[m] - 3.0,
             "isb_ns": isb_ns[m], "isb_sigma_ns": np.full(len(m), 2.0),
             "code_type": np.array([_CODE[s] for s in signal[m]], dtype=object)}
    prim = m[~is_sec[m]]
    status = {"epoch": e_row[prim], "ctype": raw_d["ctype"][~is_sec[m]], "svid": svid[prim],
              "carrier_hz": carrier[prim], "cn0_dbhz": cn0[prim], "az_deg": az_r[prim], "el_deg": el_r[prim],
              "used": np.ones(len(prim), int)}
    # Phone's own fix: a filtered all-satellite WLS of the logged measurements
    # (gisvis.simulate.fix), so it carries the NLOS bias a real phone's fix has.
    raw0 = _parse_text(format_gnss_log(epochs, raw_d, None, status, model=prof.model)).raw
    pf = _phone_fix_table(raw0, nav, prof, gps_tag_ns)
    fixes = {"lat_deg": pf["lat_deg"].to_numpy(), "lon_deg": pf["lon_deg"].to_numpy(),
             "alt_m": pf["alt_m"].to_numpy(), "accuracy_m": pf["accuracy_m"].to_numpy(),
             "vaccuracy_m": pf["vaccuracy_m"].to_numpy(), "n_used": pf["n_used"].to_numpy()}
    text = format_gnss_log(epochs, raw_d, fixes, status, model=prof.model)
    log = _parse_text(text)
    raw = log.raw
    bar.update()
    bar.close()

    labels = pd.DataFrame({
        "gps_time_ns": gps_tag_ns[e_row], "truth_gps_time_ns": t_true_ns[e_row], "sv": sv_and,
        "rinex_sv": sv_row[rows_all], "signal": signal, "los": los_r, "path": path_r, "received": received,
        "valid": valid & received, "extra_delay_m": extra_r, "el_deg": el_r, "az_deg": az_r, "cn0_dbhz": np.where(path_r == "blocked", np.nan, cn0),
        "pr_error_m": np.where(received, err, np.nan), "wall_dist_m": wall_d[jj],
        "reflector_x_m": tr["refl_x"][jj], "reflector_y_m": tr["refl_y"][jj], "reflector_z_m": tr["refl_z"][jj]})
    labels.loc[~nlos, ["reflector_x_m", "reflector_y_m", "reflector_z_m"]] = np.nan
    # Satellites dropped for lack of a secondary signal are not labelled twice: one row per signal.
    truth = pd.DataFrame({"t_s": t_rel, "gps_time_ns": t_true_ns, "x_m": x, "y_m": y, "z_m": z,
                          "lat_deg": lat, "lon_deg": lon, "h_m": h, "x_ecef_m": rx[:, 0], "y_ecef_m": rx[:, 1],
                          "z_ecef_m": rx[:, 2], "clock_bias_ns": bias_ns, "clock_drift_nsps": drift})
    meas = pd.DataFrame({"epoch": e_row[m], "gps_time_ns": gps_tag_ns[e_row[m]], "sv": sv_and[m],
                         "signal": signal[m], "pseudorange_m": pr[m], "prr_mps": prr[m], "valid": valid[m],
                         "path": path_r[m], "carrier_hz": carrier[m]})
    counts = {k: int(v) for k, v in pd.Series(path_r[~is_sec]).value_counts().items()}
    params = {
        "truth_xy": None if track is not None else [float(x[0]), float(y[0])],
        "track": None if track is None else [[float(a) for a in r] for r in np.asarray(track, float)],
        "start_gps_s": t0, "start_utc": str(np.datetime64("1980-01-06T00:00:00", "ms")
                                            + np.timedelta64(int(round((t0 - leap) * 1000)), "ms")),
        "duration_s": float(duration_s), "rate_hz": float(rate_hz), "n_epochs": n_ep,
        "nav": "synthetic" if nav.files and str(nav.files[0]).startswith("<synthetic") else list(nav.files),
        "phone": dataclasses.asdict(prof), "seed": int(seed), "observer_height_m": float(observer_height_m),
        "reflections": bool(use_refl), "mask_deg": float(mask_deg),
        "max_reflection_dist_m": float(max_reflection_dist_m), "dsm": str(dsm) if not isinstance(dsm, tuple)
        else "<array>", "crs": grid.crs.to_string(), "dsm_heights": "taken as ellipsoidal",
        "counts_per_satellite_epoch": counts, "n_raw_rows": int(len(m)), "n_valid_rows": int(len(raw)),
    }
    return Session(raw=raw, labels=labels, truth=truth, nav=nav, log_text=text, params=params, measurements=meas,
                   fixes=log.fix, phone_fix=pf)


def _phone_fix_table(raw, nav, prof, gps_tag_ns):
    """:func:`gisvis.simulate.fix.phone_fixes` on every epoch of the log (NaN where none)."""
    from gisvis.simulate.fix import phone_fixes

    n_ep = len(gps_tag_ns)
    cols = ("x_ecef_m", "y_ecef_m", "z_ecef_m", "lat_deg", "lon_deg", "alt_m", "accuracy_m", "vaccuracy_m",
            "wls_x_ecef_m", "wls_y_ecef_m", "wls_z_ecef_m")
    out = pd.DataFrame({"gps_time_ns": np.asarray(gps_tag_ns, np.int64), **{c: np.full(n_ep, np.nan) for c in cols},
                        "n_used": np.zeros(n_ep, np.int64)})
    if len(raw) == 0:
        return out
    try:
        pf = phone_fixes(raw, nav, q_h_m2ps=prof.fix_q_h_m2ps, q_v_m2ps=prof.fix_q_v_m2ps,
                         floor_m=prof.fix_floor_m)
    except (InsufficientSatellitesError, EphemerisError):
        return out  # a phone without a position reports no fix
    k = np.searchsorted(out["gps_time_ns"].to_numpy(), pf["gps_time_ns"].to_numpy())
    for c in (*cols, "n_used"):
        out.loc[k, c] = pf[c].to_numpy()
    return out


def _glonass_channels(nav):
    rec = nav.records
    if "freq_num" not in rec:
        return {}
    from gisvis.gnss.signals import rinex_sv

    g = rec[rec["constellation"] == "R"]
    return {sv: int(k) for sv, k in zip(rinex_sv(g["sv"].to_numpy()), g["freq_num"]) if np.isfinite(k)}


def _parse_text(text):
    from gisvis.gnss.readers.android import read_android

    fd, tmp = tempfile.mkstemp(suffix=".txt")
    try:
        with os.fdopen(fd, "w", newline="\n") as f:
            f.write(text)
        return read_android(tmp)
    finally:
        os.unlink(tmp)


class _NoBar:
    def update(self, n=1):
        pass

    def close(self):
        pass


def _bar(progress, total):
    if not progress:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc="simulate", unit="stage")


def session_files(out_dir, *, compress=False) -> dict:
    """Output paths of :func:`write_session`: the names of :data:`gisvis.sample.SESSION_FILES`
    (the shipped, compressed sessions), without ``.gz`` unless ``compress``."""
    out = Path(out_dir)
    return {k: out / (v if compress else v.removesuffix(".gz")) for k, v in SESSION_FILES.items()}


def write_session(session: Session, out_dir, *, overwrite: bool = False, compress: bool = False) -> dict:
    """Write a session folder: ``gnss_log.txt``, ``nav.rnx``, ``truth.csv``, ``labels.csv``, ``session.json``.

    Parameters
    ----------
    session : Session
    out_dir : path-like
        Created if missing.
    overwrite : bool, default False
    compress : bool, default False
        gzip the log, the navigation file and the labels (``.gz`` names,
        deterministic: no time stamp in the gzip header).

    Returns
    -------
    dict
        ``log, nav, truth, labels, json`` -> path.

    Raises
    ------
    OutputExistsError
        An output exists and ``overwrite`` is False (checked before writing anything).
    """
    from gisvis.io.table import write_csv, write_text
    from gisvis.provenance import provenance
    from gisvis.simulate.constellation import write_rinex3_nav

    out = Path(out_dir)
    paths = session_files(out, compress=compress)
    if not overwrite:
        existing = [str(p) for p in paths.values() if p.exists()]
        if existing:
            raise OutputExistsError(f"session outputs exist ({', '.join(existing)}); pass overwrite=True "
                                    "(--overwrite) to replace them")
    out.mkdir(parents=True, exist_ok=True)

    write_text(paths["log"], session.log_text, overwrite=overwrite)
    write_rinex3_nav(session.nav, paths["nav"], overwrite=overwrite)
    write_csv(session.truth, paths["truth"], overwrite=overwrite, float_format="%.4f")  # numeric columns: no "\r" in the text
    lab = session.labels.drop(columns=["truth_gps_time_ns", "rinex_sv", "wall_dist_m"])
    # Written to 0.01 deg / mm (compressed: 0.1 deg / cm, which gzips ~2x better).
    nd = (1, 2) if compress else (2, 3)
    lab = lab.round({"el_deg": nd[0], "az_deg": nd[0], "extra_delay_m": nd[1], "pr_error_m": nd[1],
                     "reflector_x_m": 2, "reflector_y_m": 2, "reflector_z_m": 2})
    write_csv(lab, paths["labels"], overwrite=overwrite, float_format="%.10g")
    dsm = session.params.get("dsm")
    inputs = [dsm] if dsm and Path(dsm).is_file() else []
    meta = {**provenance(session.params, inputs), "files": {k: p.name for k, p in paths.items()}}
    write_text(paths["json"], json.dumps(meta, indent=1, sort_keys=True) + "\n", overwrite=overwrite)
    return paths


def read_session(session_dir):
    """Read a written session folder (plain or gzip) into a dict.

    Returns
    -------
    dict
        ``log`` (:class:`gisvis.gnss.readers.android.AndroidLog`), ``nav``
        (NavData), ``truth``, ``labels`` (DataFrames), ``meta`` (dict).
    """
    from gisvis.errors import InputNotFoundError
    from gisvis.gnss.readers.android import read_android

    d = Path(session_dir)
    pick = {}
    for key, stem in (("log", "gnss_log.txt"), ("nav", "nav.rnx"), ("labels", "labels.csv")):
        for name in (stem, stem + ".gz"):
            if (d / name).is_file():
                pick[key] = d / name
                break
        else:
            raise InputNotFoundError(f"{d}: no {stem}[.gz]")
    return {"log": read_android(pick["log"]), "nav": read_nav(pick["nav"]),
            "truth": pd.read_csv(d / "truth.csv"), "labels": pd.read_csv(pick["labels"]),
            "meta": json.loads((d / "session.json").read_text())}


def scenario_session(environment: str, **kwargs) -> Session:
    """Simulate at the sample-scene station of an environment (``SCENARIOS`` key).

    ``kwargs`` go to :func:`simulate_session` (the DSM is the bundled
    ``sample_dem/campus_dsm.tif``).
    """
    from gisvis.sample import campus_stations, sample_paths

    if environment not in SCENARIOS:
        raise ParameterError(f"unknown environment {environment!r}; choose one of {sorted(SCENARIOS)}")
    st = {s["station_id"]: s for s in campus_stations()}[SCENARIOS[environment]]
    kwargs.setdefault("observer_height_m", st["height_m"])
    return simulate_session(sample_paths()["dsm"], (st["x_m"], st["y_m"]), **kwargs)
