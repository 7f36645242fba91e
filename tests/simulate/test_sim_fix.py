"""The simulated phone's Fix: an independent recomputation, the filter's analytic limits,
open-field accuracy and the canyon bias shared with WLS-all."""

import os
import tempfile

import numpy as np
import pytest

from gisvis.errors import ParameterError
from gisvis.gnss.readers.android import read_android
from gisvis.gnss.geometry import add_sv_states, ecef_to_geodetic, geodetic_to_ecef
from gisvis.gnss.wls import primary_signals, session_mean, solve_wls, wls_epoch
from gisvis.simulate.fix import enu_rotation, filter_positions
from gisvis.simulate.phone import get_phone
from gisvis.simulate.scenario import scenario_session


def _read_text(text):
    fd, p = tempfile.mkstemp(suffix=".txt")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    try:
        return read_android(p)
    finally:
        os.unlink(p)


def _numpy_wls(obs):
    """Per-epoch plain-numpy WLS (wls_epoch): primary signals, 1/sigma^2, one clock per
    constellation; usable = converged, GDOP <= 50, <= 1 km from the median (solve_wls' rule)."""
    obs = obs.reset_index(drop=True)
    keep = primary_signals(obs) & np.isfinite(obs[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()).all(axis=1)
    obs = obs[keep]
    t_all = np.unique(obs["gps_time_ns"])
    xyz = np.full((len(t_all), 3), np.nan)
    rms, hd, vd, gd, conv = (np.full(len(t_all), np.nan) for _ in range(5))
    for i, (_, g) in enumerate(obs.groupby("gps_time_ns", sort=True)):
        pr = (g.pseudorange_m + g.sv_clock_m - g.iono_m.fillna(0) - g.tropo_m.fillna(0)).to_numpy()
        grp = np.unique(g.constellation.to_numpy().astype(str), return_inverse=True)[1]
        try:
            r = wls_epoch(g[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy(), pr, 1 / g.pseudorange_sigma_m.to_numpy() ** 2,
                          grp, sagnac=False)
        except Exception:  # noqa: BLE001 - too few satellites: no fix this epoch
            continue
        xyz[i] = r["x_ecef_m"]
        rms[i] = np.sqrt(np.mean(r["residuals_m"] ** 2))
        gd[i], _, hd[i], vd[i] = r["dop"]
        conv[i] = r["converged"]
    good = (conv == 1) & np.isfinite(xyz).all(axis=1)
    med = np.median(xyz[good], axis=0)
    ok = good & (gd <= 50) & (np.linalg.norm(xyz - med, axis=1) <= 1000)
    return t_all, xyz, rms, hd, vd, ok


def _recompute_fix(log, nav, phone="pixel-like"):
    """The documented Fix model rebuilt from the log: three WLS passes, then the filter."""
    prof = get_phone(phone)
    raw = log.raw
    t, xyz, rms, hd, vd, ok = _numpy_wls(add_sv_states(raw, nav))
    for _ in range(2):  # atmosphere at the previous pass's positions
        xyz[~ok] = np.median(xyz[ok], axis=0)
        rx = xyz[np.searchsorted(t, raw["gps_time_ns"].to_numpy())]
        t, xyz, rms, hd, vd, ok = _numpy_wls(add_sv_states(raw, nav, receiver_ecef=rx))
    ref = xyz[np.argmax(ok)]
    lat0, lon0, _ = ecef_to_geodetic(*ref)
    rot = enu_rotation(lat0, lon0)
    s = np.maximum(rms, prof.fix_floor_m)
    r = np.column_stack([(s * hd) ** 2 / 2, (s * hd) ** 2 / 2, (s * vd) ** 2])
    x, p = filter_positions((t - t[0]) / 1e9, (xyz - ref) @ rot.T, r, ok,
                            q_m2ps=[prof.fix_q_h_m2ps, prof.fix_q_h_m2ps, prof.fix_q_v_m2ps])
    return t, ref + x @ rot, np.maximum(np.sqrt(p[:, 0] + p[:, 1]), prof.fix_floor_m), xyz, ok


def _enu_error(xyz, truth):
    t0 = truth[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy()[0]
    return (xyz - t0) @ enu_rotation(truth.lat_deg[0], truth.lon_deg[0]).T


@pytest.fixture(scope="module")
def hr1():
    return scenario_session("high_rise", duration_s=120, seed=3)


def test_fix_equals_independent_recomputation(hr1):
    log = _read_text(hr1.log_text)
    t, xyz, acc, _, _ = _recompute_fix(log, hr1.nav)
    fix = log.fix
    assert len(fix) == np.isfinite(xyz[:, 0]).sum() > 100
    # logged to 1e-9 deg (0.1 mm), 0.01 m height, 0.1 m accuracy
    have = np.isfinite(xyz[:, 0])
    lat, lon, h = ecef_to_geodetic(xyz[have, 0], xyz[have, 1], xyz[have, 2])
    logged = np.column_stack(geodetic_to_ecef(fix.lat_deg.to_numpy(float), fix.lon_deg.to_numpy(float), h))
    d = (logged - xyz[have]) @ enu_rotation(lat[0], lon[0]).T
    assert np.abs(d[:, :2]).max() < 1e-3
    assert np.abs(fix.alt_m.to_numpy(float) - h).max() < 0.006
    assert np.abs(fix.accuracy_m.to_numpy(float) - acc[have]).max() < 0.051
    # the unrounded table agrees in 3-D
    pf = hr1.phone_fix[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy()
    assert np.nanmax(np.linalg.norm(pf - xyz, axis=1)) < 1e-3


def test_canyon_fix_is_biased_like_wls_all(hr1):
    """HR1: the fix mean sits where the all-satellite WLS mean sits, metres off the truth."""
    log = _read_text(hr1.log_text)
    o0 = add_sv_states(log.raw, hr1.nav)
    m0 = session_mean(solve_wls(o0))
    rx = np.array([m0["x_ecef_m"], m0["y_ecef_m"], m0["z_ecef_m"]])
    m = session_mean(solve_wls(add_sv_states(log.raw, hr1.nav, receiver_ecef=rx)))
    wls_e = _enu_error(np.array([[m["x_ecef_m"], m["y_ecef_m"], m["z_ecef_m"]]]), hr1.truth)[0, :2]
    fx = log.fix
    f = np.column_stack(geodetic_to_ecef(fx.lat_deg.to_numpy(float), fx.lon_deg.to_numpy(float),
                                         fx.alt_m.to_numpy(float)))
    fix_e = _enu_error(f, hr1.truth)[:, :2].mean(axis=0)
    bias = np.hypot(*wls_e)
    assert bias > 2.0  # the canyon's NLOS bias is there at all ...
    # ... and the phone's fix shares it (the filter weights epochs by their residual
    # scatter, hence not exactly the plain mean)
    assert np.dot(fix_e, wls_e) / bias ** 2 > 0.6
    assert np.hypot(*(fix_e - wls_e)) < max(1.0, 0.25 * bias)


def test_open_field_fix_within_2m():
    s = scenario_session("open_field", duration_s=120, seed=1)
    fx = s.fixes
    f = np.column_stack(geodetic_to_ecef(fx.lat_deg.to_numpy(float), fx.lon_deg.to_numpy(float),
                                         fx.alt_m.to_numpy(float)))
    e = np.hypot(*_enu_error(f, s.truth)[:, :2].T)
    assert len(e) == 120
    assert np.percentile(e, 95) < 2.0
    assert np.hypot(*_enu_error(f, s.truth)[:, :2].mean(axis=0)) < 1.0


def test_ideal_phone_fix_is_the_truth():
    s = scenario_session("low_rise", duration_s=6, phone="ideal")
    pf = s.phone_fix[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy()
    truth = s.truth[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy()
    assert np.linalg.norm(pf - truth, axis=1).max() < 2e-3


def test_filter_analytic_limits():
    rng = np.random.default_rng(0)
    t = np.arange(50.0)
    z = rng.normal(0, 3, (50, 2))
    r = np.full((50, 2), 4.0)
    ok = np.ones(50, bool)
    ok[:3] = False  # no fix before the first measurement
    # q = 0: the running mean of the measurements, variance R / n
    x, p = filter_positions(t, z, r, ok, q_m2ps=[0.0, 0.0])
    n = np.arange(1, 48)
    np.testing.assert_allclose(x[3:], np.cumsum(z[3:], axis=0) / n[:, None], atol=1e-12)
    np.testing.assert_allclose(p[3:, 0], 4.0 / n, rtol=1e-12)
    assert np.isnan(x[:3]).all()
    # steady state of the random-walk filter: P = (-q + sqrt(q^2 + 4 q R)) / 2
    q = 0.5
    x, p = filter_positions(t, z, r, np.ones(50, bool), q_m2ps=[q, q])
    np.testing.assert_allclose(p[-1], (-q + np.sqrt(q * q + 4 * q * 4.0)) / 2, rtol=1e-9)
    # a missing epoch keeps the position and grows the variance by q dt
    ok2 = np.ones(50, bool)
    ok2[20] = False
    x2, p2 = filter_positions(t, z, r, ok2, q_m2ps=[q, q])
    np.testing.assert_array_equal(x2[20], x2[19])
    np.testing.assert_allclose(p2[20], p2[19] + q)
    with pytest.raises(ParameterError):
        filter_positions(t, z, r[:10], ok, q_m2ps=[q, q])
    with pytest.raises(ParameterError):
        filter_positions(t[::-1], z, r, ok, q_m2ps=[q, q])
