"""GSDC tables as observables: Google's corrections reproduce Google's own WLS; el/az of 2021 tables."""

import numpy as np
import pandas as pd
import pytest
from pyproj import Transformer

from gisvis.errors import EphemerisError
from gisvis.gnss.gsdc import NO_STATE_REASON, gsdc_observables, is_gsdc_table
from gisvis.gnss.readers.gsdc import read_gsdc
from gisvis.gnss.wls import solve_wls

D2023 = "gnss/google_decimeter_2023/2023-09-07-18-59-us-ca/pixel7pro/device_gnss.csv"
D2022 = "gnss/google_decimeter_2022/device_gnss.csv"
DERIVED = "gnss/google_decimeter_2021/Pixel4_derived.csv"
TRUTH_2021 = "gnss/google_decimeter_2021/Pixel4_ground_truth.csv"


def _need(shared_data, rel):
    p = shared_data / rel
    if not p.is_file():
        pytest.skip(f"{p} missing")
    return p


def test_google_weighting_reproduces_google_wls_2023(shared_data):
    """Google's WLS (all signals, 1/sigma^2 weights, one clock after IsrbMeters) from the same
    corrected pseudoranges: the sign of the clock, the ISB, Sagnac and the epochs all right."""
    obs = gsdc_observables(_need(shared_data, D2023))
    t = obs.table[obs.table["eph_ok"]]
    fx = solve_wls(t, weights="sigma", signals="all", clocks="single")
    g = read_gsdc(shared_data / D2023).google_wls
    assert fx["gps_time_ns"].tolist() == g["gps_time_ns"].tolist()
    d = np.linalg.norm(fx[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy()
                       - g[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy(), axis=1)
    assert d.max() < 0.25  # measured 0.05-0.18 m; a wrong sign of Isrb moves it by metres
    # without the ISB in sv_clock_m the same solve is metres away
    t2 = t.assign(sv_clock_m=t["sv_clock_bias_m"])
    d2 = np.linalg.norm(solve_wls(t2, weights="sigma", signals="all", clocks="single")[
        ["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy() - g[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy(), axis=1)
    assert d2.min() > 1.0


def test_observables_report_and_receiver(shared_data):
    p = _need(shared_data, D2022)
    obs = gsdc_observables(p)
    raw = pd.read_csv(p)
    has_pr = raw["RawPseudorangeMeters"].notna()
    s = obs.ephemeris_summary()
    assert s["n_rows"] == int(has_pr.sum())
    assert s["n_rows_missing"] == int((has_pr & raw["SvPositionXEcefMeters"].isna()).sum())
    assert s["n_epochs"] == raw["utcTimeMillis"].nunique()
    assert obs.fix is None and obs.source == str(p) and obs.inputs == [str(p)]
    med = np.median(raw.groupby("utcTimeMillis")[["WlsPositionXEcefMeters", "WlsPositionYEcefMeters",
                                                  "WlsPositionZEcefMeters"]].first().to_numpy(), axis=0)
    np.testing.assert_allclose(obs.receiver_ecef, med, atol=1e-6)


def test_rows_without_state_are_counted_and_none_is_an_error(shared_data, tmp_path):
    p = _need(shared_data, D2023)
    lines = p.read_text().splitlines()
    hdr = lines[0].split(",")
    j = hdr.index("SvPositionXEcefMeters")
    sat = None
    out = [lines[0]]
    for ln in lines[1:]:
        f = ln.split(",")
        if f[hdr.index("RawPseudorangeMeters")] and sat in (None, f[hdr.index("Svid")]):
            sat = f[hdr.index("Svid")]
            f[j] = ""
        out.append(",".join(f))
    q = tmp_path / "device_gnss.csv"
    q.write_text("\n".join(out) + "\n")
    obs = gsdc_observables(q)
    rep = obs.ephemeris_report
    missing = rep[rep["n_rows_missing"] > 0]
    assert len(missing) >= 1 and set(missing["reason"]) == {NO_STATE_REASON}
    assert obs.ephemeris_summary()["n_rows_missing"] == int((~obs.table["eph_ok"]
                                                            & obs.table["pseudorange_m"].notna()).sum())
    none = tmp_path / "none.csv"
    none.write_text("\n".join([lines[0]] + [",".join(
        "" if k == j else v for k, v in enumerate(ln.split(","))) for ln in lines[1:]]) + "\n")
    with pytest.raises(EphemerisError, match="no row has a satellite state"):
        gsdc_observables(none)


def test_2021_elevations_match_the_ones_seen_from_the_truth(shared_data):
    """No el/az in the 2021 layout: computed from a first WLS pass; against the same geometry
    seen from Google's surveyed truth (pyproj ENU), metres of receiver error are < 0.001 deg."""
    obs = gsdc_observables(_need(shared_data, DERIVED))
    gt = pd.read_csv(_need(shared_data, TRUTH_2021))
    lat, lon, h = gt["latDeg"].iloc[0], gt["lngDeg"].iloc[0], gt["heightAboveWgs84EllipsoidM"].iloc[0]
    rx = np.array(Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True).transform(lon, lat, h))
    t = obs.table
    d = t[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy() - rx
    la, lo = np.radians(lat), np.radians(lon)
    e = -np.sin(lo) * d[:, 0] + np.cos(lo) * d[:, 1]
    n = -np.sin(la) * np.cos(lo) * d[:, 0] - np.sin(la) * np.sin(lo) * d[:, 1] + np.cos(la) * d[:, 2]
    u = np.cos(la) * np.cos(lo) * d[:, 0] + np.cos(la) * np.sin(lo) * d[:, 1] + np.sin(la) * d[:, 2]
    el = np.degrees(np.arctan2(u, np.hypot(e, n)))
    az = np.degrees(np.arctan2(e, n)) % 360
    assert np.abs(t["el_deg"].to_numpy() - el).max() < 0.01
    assert np.abs((t["az_deg"].to_numpy() - az + 180) % 360 - 180).max() < 0.01
    assert obs.receiver_source.startswith("wls median")


def test_is_gsdc_table(shared_data):
    p = _need(shared_data, D2023)
    assert is_gsdc_table(p) and is_gsdc_table(str(p)) and is_gsdc_table(read_gsdc(p))
    assert not is_gsdc_table(p.parent / "gnss_log.txt")
    assert not is_gsdc_table(pd.DataFrame({"a": [1]})) and not is_gsdc_table(None)
