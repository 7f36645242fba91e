"""Synthetic ephemeris: RINEX 3 round trip, orbits vs the generating orbits, sky plausibility."""

import numpy as np
import pandas as pd
import pytest

from gisvis.gnss import timesys as ts
from gisvis.gnss.geometry import ecef_to_geodetic, el_az, geodetic_to_ecef
from gisvis.gnss.readers.nav import read_nav
from gisvis.gnss.orbits import sv_states
from gisvis.simulate.constellation import (
    BDS_GEO_SLOTS_DEG, glonass_truth_ecef, synthetic_constellation, synthetic_nav, truth_ecef, write_rinex3_nav,
)

START = float(ts.utc_to_gps_s(ts.civil_to_seconds(2023, 3, 14, 2, 0, 0)))
SITE = (35.8, 128.7, 60.0)  # the sample scene, Korea


@pytest.fixture(scope="module")
def nav():
    return synthetic_nav(START, duration_s=3600.0, seed=3)


def _same_records(a, b):
    cols = [c for c in a.records.columns if c not in ("file", "line")]
    pd.testing.assert_frame_equal(a.records[cols].reset_index(drop=True), b.records[cols].reset_index(drop=True))


def test_counts_per_constellation(nav):
    svs = pd.Series(nav.svs)
    counts = svs.str[0].value_counts().to_dict()
    assert counts == {"G": 31, "R": 24, "E": 24, "C": 34, "J": 4}
    assert {"C1", "C2", "C3", "C4", "C5"} <= set(svs)  # canonical names
    assert (nav.records.health == 0).all()


def test_rinex3_round_trip_is_exact(nav, tmp_path):
    p = write_rinex3_nav(nav, tmp_path / "nav.rnx")
    back = read_nav(p)
    _same_records(nav, back)
    np.testing.assert_array_equal(back.iono_alpha, nav.iono_alpha)
    assert back.leap_seconds == 18
    # gzip variant reads the same
    _same_records(nav, read_nav(write_rinex3_nav(nav, tmp_path / "nav.rnx.gz")))


def test_real_nav_round_trip(shared_data, tmp_path):
    files = sorted((shared_data / "gnss").rglob("*.rnx")) + sorted((shared_data / "gnss").rglob("*.2?n"))
    files = [f for f in files if f.stat().st_size < 3_000_000]
    if not files:
        pytest.skip("no RINEX navigation file in the shared data")
    real = read_nav(files[0])
    back = read_nav(write_rinex3_nav(real, tmp_path / "real.rnx"))
    cols = [c for c in ("sv", "toe_gps_s", "toc_gps_s", "af0_s", "m0_rad", "sqrt_a_sqrtm", "x_m")
            if c in real.records]
    pd.testing.assert_frame_equal(real.records[cols].reset_index(drop=True),
                                  back.records[cols].reset_index(drop=True))


def test_keplerian_orbits_match_generating_orbits(nav):
    """sv_states on the broadcast records == independent two-body propagation (< 1 mm)."""
    els = synthetic_constellation(seed=3)
    t_ref = np.floor(START / 86400) * 86400
    t = START + np.array([-1500.0, 0.0, 1234.5, 3600.0, 5300.0])
    worst = 0.0
    for _, el in els[els.constellation != "R"].iterrows():
        st = sv_states(nav, [el.sv] * len(t), t)
        assert st.eph_ok.all()
        got = st[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()
        worst = max(worst, np.abs(got - truth_ecef(el, t_ref, t)).max())
    assert worst < 1e-3


def test_glonass_orbits_match_integration(nav):
    """GLONASS RK4 (60 s steps, from the nearest record) vs a DOP853 integration (< 1 mm)."""
    els = synthetic_constellation(seed=3)
    glo = els[els.constellation == "R"].reset_index(drop=True)
    t_ref = np.floor(START / 86400) * 86400
    t = START + np.array([0.0, 451.0, 899.0, 2000.0])
    truth = glonass_truth_ecef(glo, t_ref, t)
    st = sv_states(nav, np.repeat(glo.sv.to_numpy(), len(t)), np.tile(t, len(glo)))
    got = st[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy().reshape(len(glo), len(t), 3)
    assert np.abs(got - truth[:, :, :3].transpose(1, 0, 2)).max() < 1e-3


def test_orbit_radii_and_inclinations():
    els = synthetic_constellation()
    a = els.groupby("constellation").a_m.median()
    assert a["G"] == pytest.approx(26_559_700, rel=1e-3)
    assert a["R"] == pytest.approx(25_508_000, rel=1e-3)
    assert a["E"] == pytest.approx(29_600_000, rel=1e-3)
    assert a["J"] == pytest.approx(42_164_000, rel=1e-3)
    qzo = els[els.kind == "QZO"]
    assert np.allclose(np.degrees(qzo.i_rad), 41.0) and np.allclose(qzo.e, 0.075)


def test_bds_geo_stay_at_their_slots(nav):
    t = START + np.arange(0, 3600, 300.0)
    for prn, lon_slot in BDS_GEO_SLOTS_DEG.items():
        st = sv_states(nav, [f"C{prn:02d}"] * len(t), t)
        lat, lon, h = ecef_to_geodetic(st.sv_x_m, st.sv_y_m, st.sv_z_m)
        assert np.all(np.abs(((lon - lon_slot) + 180) % 360 - 180) < 0.5)
        assert np.all(np.abs(lat) < 2.0)
        assert np.allclose(h, 35_786_000, rtol=2e-3)


def test_sky_at_sample_site_is_plausible(nav):
    rx = np.array(geodetic_to_ecef(*SITE))
    for dt in (0.0, 1800.0, 3600.0):
        t = np.full(len(nav.svs), START + dt)
        st = sv_states(nav, nav.svs, t)
        el, az = el_az(rx, st[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy())
        n10 = int((el > 10).sum())
        assert 20 <= n10 <= 50, n10
        geo = np.isin(nav.svs, ["C1", "C3", "C4"])  # east of 80 E: high in the south
        assert np.all((az[geo] > 120) & (az[geo] < 240) & (el[geo] > 25))


def test_bad_duration():
    from gisvis.errors import ParameterError

    with pytest.raises(ParameterError):
        synthetic_nav(START, duration_s=0)
