"""Receiver geometry: light-time round trip, Google's iono/el/az, model properties."""

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import EphemerisError, ParameterError
from gisvis.gnss import orbits
from gisvis.gnss.geometry import (
    OMEGA_E, add_el_az, add_sv_states, crs_to_ecef, ecef_to_crs, ecef_to_geodetic, el_az, geodetic_to_ecef,
    klobuchar_m, sagnac_rotate, tropo_m,
)
from gisvis.gnss.readers.nav import read_nav
from gisvis.gnss.timesys import C_MPS

RX_MTV = np.array([-2696236.766, -4297680.734, 3852385.341])  # Google's WLS fix, Mountain View
ALPHA = np.array([0.9313e-08, 0.1490e-07, -0.5960e-07, -0.1192e-06])
BETA = np.array([0.8806e05, 0.4915e05, -0.1311e06, -0.3277e06])


@pytest.fixture(scope="module")
def gnss_dir(shared_data):
    d = shared_data / "gnss"
    if not (d / "rinex" / "nav").is_dir():
        pytest.skip(f"{d} missing")
    return d


@pytest.fixture(scope="module")
def nav(gnss_dir):
    return read_nav(gnss_dir / "rinex" / "nav" / "brdc1190.21n")


def test_light_time_round_trip_recovers_truth(nav):
    """Noise-free pseudoranges from a known receiver and clock are inverted exactly.

    Truth: a plain fixed-point light-time solution (20 iterations) on the
    orbit evaluated at relative times (sub-ns resolution).
    """
    t_ref = float(np.floor(nav.records.toe_gps_s.median()))
    svs = np.array(nav.svs)
    t_rx_true = 1234.25  # GPS receive time, relative to t_ref
    b_rx = 3.1e-4  # receiver clock error, s
    tau = np.full(len(svs), 0.07)
    for _ in range(20):
        st, ok, _ = orbits.sv_states_rel(nav, svs, t_ref, t_rx_true - tau)
        p = sagnac_rotate(st[:, :3], tau)
        tau = np.linalg.norm(p - RX_MTV, axis=1) / C_MPS
    pr = C_MPS * tau + C_MPS * b_rx - st[:, 6]
    t_rx_ns = np.int64(t_ref) * 1_000_000_000 + np.int64(round((t_rx_true + b_rx) * 1e9))
    obs = pd.DataFrame({"gps_time_ns": np.full(len(svs), t_rx_ns), "sv": svs, "pseudorange_m": pr,
                        "carrier_hz": 1575.42e6})
    before = obs.copy()
    out = add_sv_states(obs, nav=nav, receiver_ecef=RX_MTV)
    pd.testing.assert_frame_equal(obs, before)  # input untouched
    assert out.eph_ok.all()
    got = out[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()
    assert np.abs(got - p).max() <= 1e-3
    rng = np.linalg.norm(got - RX_MTV, axis=1)
    assert np.abs(rng + C_MPS * b_rx - out.sv_clock_m.to_numpy() - pr).max() <= 1e-3
    assert np.abs(out.tx_time_gps_s.to_numpy() - (t_ref + t_rx_true - tau)).max() < 1e-8
    # Without a receiver position tau comes from the pseudorange: the 93 km clock
    # error turns the Earth by omega*3.1e-4 s -> up to ~0.6 m, and no iono/tropo.
    rough = add_sv_states(obs, nav=nav)
    dev = np.linalg.norm(rough[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy() - p, axis=1)
    assert dev.max() < OMEGA_E * b_rx * 3e7 and rough.iono_m.isna().all()


def test_gsdc2022_iono_el_az_and_frames_match_google(gnss_dir, nav):
    """Google's device_gnss.csv: Klobuchar from the same broadcast alpha/beta, el/az, and
    satellite positions in the transmit-time frame (we return the receive-time frame).

    Measured: iono max diff 0.1 mm, el 3e-4 deg, az 2e-3 deg, positions 1 mm after
    undoing the Sagnac rotation.  Google's troposphere is 4.4 % larger at every
    elevation (a different zenith delay), bounded here to 6 %.
    """
    d = pd.read_csv(gnss_dir / "google_decimeter_2022" / "device_gnss.csv")
    g = d[(d.ConstellationType == 1) & d.SvPositionXEcefMeters.notna()].reset_index(drop=True)
    obs = pd.DataFrame({"gps_time_ns": g.ArrivalTimeNanosSinceGpsEpoch.astype("int64"),
                        "sv": [f"G{s:02d}" for s in g.Svid], "pseudorange_m": g.RawPseudorangeMeters,
                        "carrier_hz": g.CarrierFrequencyHz})
    rx = g[["WlsPositionXEcefMeters", "WlsPositionYEcefMeters", "WlsPositionZEcefMeters"]].to_numpy()
    out = add_el_az(add_sv_states(obs, nav=nav, receiver_ecef=rx), rx)
    assert np.abs(out.iono_m - g.IonosphericDelayMeters).max() < 0.005
    assert np.abs(out.el_deg - g.SvElevationDegrees).max() < 0.01
    assert np.abs((out.az_deg - g.SvAzimuthDegrees + 180) % 360 - 180).max() < 0.01
    ratio = g.TroposphericDelayMeters / out.tropo_m
    assert np.all(np.abs(ratio - 1) < 0.06)
    pos = out[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()
    tau = np.linalg.norm(pos - rx, axis=1) / C_MPS
    back = sagnac_rotate(pos, -tau)
    google = g[["SvPositionXEcefMeters", "SvPositionYEcefMeters", "SvPositionZEcefMeters"]].to_numpy()
    assert np.linalg.norm(back - google, axis=1).max() < 1.0
    assert np.abs(out.sv_clock_m - g.SvClockBiasMeters).max() < 1.0


def test_add_sv_states_bad_input(nav):
    t0 = int(nav.records.toe_gps_s.iloc[0]) * 1_000_000_000
    obs = pd.DataFrame({"gps_time_ns": [t0, t0], "sv": ["G01", "E05"], "pseudorange_m": [2.2e7, 2.3e7]})
    out = add_sv_states(obs, nav=nav)
    assert out.eph_ok.tolist() == [True, False] and out.attrs["n_missing"] == 1
    with pytest.raises(EphemerisError):
        add_sv_states(obs.iloc[[1]], nav=nav)
    with pytest.raises(ParameterError):
        add_sv_states(obs)
    with pytest.raises(ParameterError):
        add_sv_states(obs.drop(columns="sv"), nav=nav)
    with pytest.raises(ParameterError):
        add_el_az(obs, RX_MTV)


def test_klobuchar_night_floor_and_diurnal_shape():
    lat, lon = 37.4, -122.1
    local = np.arange(0, 86400, 60.0)
    t = (local - lon / 360 * 86400) % 86400  # GPS time of day giving that local time
    z = klobuchar_m(ALPHA, BETA, lat, lon, 90.0, 0.0, t)
    f_zenith = 1.0 + 16.0 * (0.53 - 0.5) ** 3
    night = (local < 4 * 3600) | (local > 23 * 3600)
    np.testing.assert_allclose(z[night], f_zenith * 5e-9 * C_MPS, rtol=1e-12)  # 1.5 m floor
    assert z.min() >= 5e-9 * C_MPS
    assert abs(local[np.argmax(z)] - 50400) <= 60  # peak at 14:00 local
    # Symmetric about 14:00 local time.
    k = np.searchsorted(local, 50400)
    np.testing.assert_allclose(z[k - 60 : k][::-1], z[k + 1 : k + 61], rtol=1e-3)
    # Lower elevation -> longer slant path; L5 delay scaled by (f1/f5)^2.
    low = klobuchar_m(ALPHA, BETA, lat, lon, 10.0, 0.0, t[k])
    # Obliquity F(10 deg) = 2.71; the pierce point moves ~9 deg north (smaller vertical delay).
    assert 1.5 < low / z[k] < 1.0 + 16.0 * (0.53 - 10 / 180) ** 3
    l5 = klobuchar_m(ALPHA, BETA, lat, lon, 90.0, 0.0, t[k], carrier_hz=1176.45e6)
    assert l5 / z[k] == pytest.approx((1575.42 / 1176.45) ** 2)


def test_troposphere_zenith_and_mapping():
    zen = tropo_m(45.0, 0.0, 90.0)
    assert 2.3 <= zen <= 2.4
    assert tropo_m(45.0, 2000.0, 90.0) < 0.8 * zen  # thinner air on a mountain
    for el in (15.0, 30.0, 60.0):
        assert tropo_m(45.0, 0.0, el) * np.sin(np.radians(el)) / zen == pytest.approx(1.0, rel=0.02)  # curvature
    assert np.isfinite(tropo_m(45.0, 0.0, 0.0)) and np.isnan(tropo_m(45.0, 0.0, -1.0))


def test_frames_round_trip_and_known_points():
    x, y, z = geodetic_to_ecef(0.0, 0.0, 0.0)
    assert (x, y, z) == pytest.approx((6378137.0, 0.0, 0.0), abs=1e-6)
    lat, lon, h = ecef_to_geodetic(*RX_MTV)
    back = geodetic_to_ecef(lat, lon, h)
    np.testing.assert_allclose(back, RX_MTV, atol=1e-6)
    ex, ey, eh = ecef_to_crs(*geodetic_to_ecef(52.0, 4.36, 40.0), "EPSG:28992")  # Delft
    assert 80_000 < ex < 90_000 and 440_000 < ey < 450_000 and eh == pytest.approx(40.0, abs=1e-6)
    np.testing.assert_allclose(crs_to_ecef(ex, ey, eh, "EPSG:28992"), geodetic_to_ecef(52.0, 4.36, 40.0), atol=1e-5)


def test_el_az_analytic_directions():
    lat, lon = 52.0, 4.36
    rx = np.array(geodetic_to_ecef(lat, lon, 0.0))
    la, lo = np.radians(lat), np.radians(lon)
    up = np.array([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)])
    east = np.array([-np.sin(lo), np.cos(lo), 0.0])
    north = np.cross(up, east)
    sats = rx + 2e7 * np.array([up, north, east, (north + up) / np.sqrt(2), -east])
    el, az = el_az(rx, sats)
    np.testing.assert_allclose(el, [90, 0, 0, 45, 0], atol=1e-9)
    np.testing.assert_allclose(az[1:], [0, 90, 0, 270], atol=1e-9)
