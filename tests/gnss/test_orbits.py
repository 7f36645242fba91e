"""Broadcast orbits and clocks against Google's GSDC 2022 values and physical checks."""

import copy

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import EphemerisError, ParameterError
from gisvis.gnss import _kernels as K
from gisvis.gnss.readers.nav import read_nav
from gisvis.gnss.orbits import _glonass_params, _kepler_params, sv_states
from gisvis.gnss.timesys import C_MPS

F_L1, F_L5 = 1575.42e6, 1176.45e6


@pytest.fixture(scope="module")
def gnss_dir(shared_data):
    d = shared_data / "gnss"
    if not (d / "rinex" / "nav").is_dir():
        pytest.skip(f"{d} missing")
    return d


@pytest.fixture(scope="module")
def gsdc2022(gnss_dir):
    nav = read_nav(gnss_dir / "rinex" / "nav" / "brdc1190.21n")
    d = pd.read_csv(gnss_dir / "google_decimeter_2022" / "device_gnss.csv")
    g = d[(d.ConstellationType == 1) & d.SvPositionXEcefMeters.notna()].reset_index(drop=True)
    return nav, g


def test_gsdc2022_gps_states_match_google(gsdc2022):
    """Google's SvPosition* are at the GPS transmit time, ECEF frame of that time.

    ReceivedSvTimeNanosSinceGpsEpoch is the transmit time on the satellite clock;
    GPS time = that - dt_sv (two fixed-point steps).  Google's SvClockBiasMeters
    includes TGD scaled by (f_L1/f)^2 (the L1 and L5 rows differ by 0.79 * c*TGD).
    Measured: position max 1.1 mm, clock max 0.8 um, velocity max 0.9 mm/s.
    """
    nav, g = gsdc2022
    sv = np.array([f"G{s:02d}" for s in g.Svid])
    t_sv = g.ReceivedSvTimeNanosSinceGpsEpoch.to_numpy() / 1e9
    f = g.CarrierFrequencyHz.to_numpy()
    t = t_sv.copy()
    for _ in range(2):
        st = sv_states(nav, sv, t, carrier_hz=f)
        t = t_sv - st.sv_clock_m.to_numpy() / C_MPS
    assert st.eph_ok.all()
    dp = st[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy() - g[
        ["SvPositionXEcefMeters", "SvPositionYEcefMeters", "SvPositionZEcefMeters"]].to_numpy()
    err = np.linalg.norm(dp, axis=1)
    assert err.max() <= 1.0 and np.sqrt(np.mean(err**2)) <= 0.05
    dv = st[["sv_vx_mps", "sv_vy_mps", "sv_vz_mps"]].to_numpy() - g[
        ["SvVelocityXEcefMetersPerSecond", "SvVelocityYEcefMetersPerSecond", "SvVelocityZEcefMetersPerSecond"]
    ].to_numpy()
    assert np.abs(dv).max() <= 0.01
    dc = st.sv_clock_m.to_numpy() - g.SvClockBiasMeters.to_numpy()
    assert np.abs(dc).max() <= 1.0
    assert np.abs(st.sv_clock_drift_mps.to_numpy() - g.SvClockDriftMetersPerSecond.to_numpy()).max() < 1e-4


def test_group_delay_scales_with_frequency(gsdc2022):
    nav, _ = gsdc2022
    t = np.full(2, nav.records.toe_gps_s.iloc[0] + 100.0)
    sv = np.array(["G06", "G06"])
    st = sv_states(nav, sv, t, carrier_hz=[F_L1, F_L5])
    tgd = nav.records.loc[nav.records.sv == "G6", "tgd_s"].iloc[0]
    diff = st.sv_clock_m[1] - st.sv_clock_m[0]
    assert diff == pytest.approx(-C_MPS * tgd * ((F_L1 / F_L5) ** 2 - 1.0), rel=1e-9)


def _pair_states(rec, idx, t):
    sub = rec.loc[idx]
    args = (np.array([0, 1]), np.array([t, t]))
    if sub.constellation.iloc[0] == "R":
        return K.glonass_states(_glonass_params(sub, 0.0), *args)
    return K.kepler_states(_kepler_params(sub, 0.0), *args)


@pytest.mark.parametrize("name", ["BRDM00DLR_S_20230730000_01D_MN.rnx", "BRDC00WRD_S_20230730000_01D_MN.rnx",
                                  "WTZS00DEU_R_20230800000_01D_MN.rnx", "brdc1190.21n"])
def test_consecutive_records_agree_at_midpoint(gnss_dir, name):
    """Two independent fits (records k, k+1) of the same orbit agree between their toes.

    Covers every system incl. BeiDou GEO (C01, C02, C05) and GLONASS RK4.
    G11 of brdc1190 is left out: its two records describe different orbits
    (e 0.0066 vs 0.0049, i 0.9687 vs 0.9570 rad; a PRN reassignment).
    """
    rec = read_nav(gnss_dir / "rinex" / "nav" / name).records
    n = 0
    for sv, grp in rec.groupby("sv"):
        toe = grp.toe_gps_s.to_numpy()
        k = np.flatnonzero(np.diff(toe) > 60)
        if len(k) == 0 or sv == "G11":
            continue
        k = k[0]
        res = _pair_states(rec, grp.index[[k, k + 1]], 0.5 * (toe[k] + toe[k + 1]))
        assert np.linalg.norm(res[0, :3] - res[1, :3]) < 3.0, sv
        assert abs(res[0, 6] - res[1, 6]) * C_MPS < 1.5, sv
        n += 1
    assert n >= 1


def test_beidou_geo_is_geostationary(gnss_dir):
    nav = read_nav(gnss_dir / "rinex" / "nav" / "BRDM00DLR_S_20230730000_01D_MN.rnx")
    t = nav.records.loc[nav.records.sv == "C1", "toe_gps_s"].iloc[0] + np.array([0.0, 1800.0])
    st = sv_states(nav, ["C01", "C01"], t)
    p = st[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()
    r = np.linalg.norm(p, axis=1)
    assert np.all(np.abs(r - 42_164e3) < 100e3)
    lat = np.degrees(np.arcsin(p[:, 2] / r))
    lon = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
    # C01 occupies the 140-144.5 E GEO slot (BDS-2 G8 at 144.5 E since 2019).
    assert np.all(np.abs(lat) < 2.0) and np.all((lon > 139.0) & (lon < 146.0))
    assert np.all(np.linalg.norm(st[["sv_vx_mps", "sv_vy_mps", "sv_vz_mps"]].to_numpy(), axis=1) < 100.0)
    # Without the GEO rotation the same record lands far away.
    sub = nav.records[nav.records.sv == "C1"].iloc[[0]]
    par = _kepler_params(sub, 0.0)
    par[:, K.K_GEO] = 0.0
    wrong = K.kepler_states(par, np.array([0]), np.array([t[0]]))
    assert np.linalg.norm(wrong[0, :3] - p[0]) > 1000e3


@pytest.mark.parametrize("name", ["BRDM00DLR_S_20230730000_01D_MN.rnx", "brdc1370.20g"])
def test_velocity_and_drift_are_time_derivatives(gnss_dir, name):
    nav = read_nav(gnss_dir / "rinex" / "nav" / name)
    rec = nav.records.groupby("sv").head(1)
    sv = rec.sv.to_numpy()
    t = rec.toe_gps_s.to_numpy() + 437.0
    h = 0.5
    a = sv_states(nav, sv, t - h)
    b = sv_states(nav, sv, t + h)
    m = sv_states(nav, sv, t)
    cols = ["sv_x_m", "sv_y_m", "sv_z_m"]
    fd = (b[cols].to_numpy() - a[cols].to_numpy()) / (2 * h)
    np.testing.assert_allclose(m[["sv_vx_mps", "sv_vy_mps", "sv_vz_mps"]].to_numpy(), fd, atol=2e-3)
    fdc = (b.sv_clock_m.to_numpy() - a.sv_clock_m.to_numpy()) / (2 * h)
    np.testing.assert_allclose(m.sv_clock_drift_mps.to_numpy(), fdc, atol=1e-5)


def test_missing_ephemeris_flagged_and_counted(gsdc2022):
    nav, _ = gsdc2022
    t0 = nav.records.loc[nav.records.sv == "G6", "toe_gps_s"].iloc[0]
    st = sv_states(nav, ["G06", "E11", "G06", "G06"], [t0, t0, t0 + 86400 * 3, t0 + 60])
    assert st.eph_ok.tolist() == [True, False, False, True]
    assert st.attrs["n_missing"] == 2
    assert st.loc[~st.eph_ok, "sv_x_m"].isna().all()
    assert st.loc[st.eph_ok, "toe_age_s"].tolist() == [0.0, 60.0]
    with pytest.raises(EphemerisError, match="none of the 2 rows"):
        sv_states(nav, ["E11", "G06"], [t0, t0 - 86400 * 5])
    with pytest.raises(ParameterError):
        sv_states(nav, ["G06", "G06"], [t0])


def test_age_limit_and_health(gsdc2022):
    nav, _ = gsdc2022
    t0 = nav.records.loc[nav.records.sv == "G6", "toe_gps_s"].iloc[0]
    st = sv_states(nav, ["G06", "G06"], [t0 - 3 * 3600, t0])  # 3 h before the first G06 record
    assert st.eph_ok.tolist() == [False, True]
    st = sv_states(nav, ["G06"], [t0 - 3 * 3600], max_age_s={"G": 4 * 3600})
    assert st.eph_ok[0] and st.toe_age_s[0] == -3 * 3600
    sick = copy.copy(nav)
    sick.records = nav.records.copy()
    sick.records.loc[sick.records.sv == "G6", "health"] = 1
    st = sv_states(sick, ["G06", "G08"], [t0, t0])
    assert st.eph_ok.tolist() == [False, True]
    assert sv_states(sick, ["G06"], [t0], use_unhealthy=True).eph_ok[0]
    assert nav.records.loc[nav.records.sv == "G6", "health"].eq(0).all()  # copy untouched
