"""predict_visibility against analytic sky masks: exact margins, wrap-around, NA rows, rules, north."""

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import ParameterError
from gisvis.method.predict import predict_visibility, true_north_grid_bearing_deg, write_visibility
from gisvis.skymask import SkyMask

RD = "EPSG:28992"
T0 = 1_303_770_944_000_000_000


def mask(el, *, crs=None, north=None, observer=(85000.0, 447500.0, 1.5), sid="S1"):
    el = np.asarray(el, float)
    n = len(el)
    az = np.arange(n) * 360.0 / n
    params = {} if north is None else {"north": north}
    return SkyMask(az, el, np.full(n, 10.0), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n, bool),
                   observer, crs, params, sid)


def table(rows):
    """rows: (epoch, sv, el, az) -> a measurement-like table (time in whole seconds)."""
    e, sv, el, az = zip(*rows)
    return pd.DataFrame({"gps_time_ns": T0 + np.array(e, np.int64) * 1_000_000_000, "sv": list(sv),
                         "constellation": [s[0] for s in sv], "el_deg": np.array(el, float),
                         "az_deg": np.array(az, float)})


def test_uniform_mask_margin_exact_and_na_counted():
    m = mask(np.full(360, 30.0))
    rows = [(0, "G1", 10.0, 0.0), (0, "G2", 29.9, 359.99), (0, "G3", 30.1, 0.01), (0, "E5", 60.0, 123.4),
            (0, "C7", np.nan, np.nan), (1, "C7", np.nan, np.nan), (0, "R3", 30.0, 200.0)]
    pe, ps = predict_visibility(table(rows), m)
    pe = pe.set_index("sv")
    el = np.array([10.0, 29.9, 30.1, 60.0, 30.0])
    svs = ["G1", "G2", "G3", "E5", "R3"]
    np.testing.assert_array_equal(pe.loc[svs, "margin_deg"].to_numpy(), el - 30.0)  # exact
    np.testing.assert_array_equal(pe.loc[svs, "mask_el_deg"].to_numpy(), 30.0)
    # On the mask is not above it (margin 0 -> invisible).
    assert pe.loc[svs, "pred_visible"].tolist() == [False, False, True, True, False]
    assert pe.loc["C7", "pred_visible"].isna().all() and pe.loc["C7", "margin_deg"].isna().all()
    assert pe["pred_visible"].dtype == "boolean"
    assert pe.attrs["n_no_geometry"] == 2 and pe.attrs["n_mask_unknown"] == 0
    s = ps.set_index("sv")
    assert s.loc["C7", "pred_class"] == "unknown" and s.loc["C7", "n_no_geometry"] == 2
    assert s.loc["C7", "n_epochs"] == 2 and s.loc["C7", "n_predicted"] == 0
    assert s.loc["G3", "pred_class"] == "visible" and s.loc["G1", "pred_class"] == "invisible"
    assert ps["sv"].tolist() == ["G1", "G2", "G3", "R3", "C7", "E5"]  # paper order G R J C E
    assert (ps["station_id"] == "S1").all()


def test_wrap_around_interpolation():
    el = np.zeros(360)
    el[359], el[0], el[1] = 50.0, 50.0, 20.0
    m = mask(el)
    rows = [(0, "G1", 40.0, 359.5),   # between 359 (50) and 0 (50): mask 50 -> hidden
            (0, "G2", 40.0, 358.5),   # between 358 (0) and 359 (50): mask 25 -> margin 15
            (0, "G3", 40.0, -0.5),    # -0.5 == 359.5
            (0, "G4", 40.0, 720.5),   # 0.5: mask 35 -> margin 5
            (0, "G5", 40.0, 359.9)]
    pe, _ = predict_visibility(table(rows), m)
    pe = pe.set_index("sv")
    np.testing.assert_allclose(pe["margin_deg"], [-10.0, 15.0, -10.0, 5.0, -10.0], atol=1e-9)
    assert pe["pred_visible"].tolist() == [False, True, False, True, False]
    # "max": the higher bracketing sample -> 358.5 sees 50.
    pe_max, _ = predict_visibility(table(rows), m, interp="max")
    assert pe_max.set_index("sv").loc["G2", "margin_deg"] == pytest.approx(-10.0)


def test_session_rules_and_summary_values():
    m = mask(np.full(72, 30.0))  # 5 deg samples
    rows = [(0, "G1", 31.0, 350.0), (1, "G1", 31.0, 355.0), (2, "G1", 20.0, 5.0),  # 2/3 visible, mean < 0
            (0, "G2", 31.0, 90.0), (1, "G2", 29.0, 90.0),                           # tie
            (0, "G3", 40.0, 10.0), (1, "G3", np.nan, np.nan), (2, "G3", 20.0, 12.0)]
    t = table(rows)
    _, maj = predict_visibility(t, m)
    _, mean = predict_visibility(t, m, rule="mean")
    maj, mean = maj.set_index("sv"), mean.set_index("sv")
    assert maj.loc["G1", "pred_class"] == "visible" and mean.loc["G1", "pred_class"] == "invisible"
    assert maj.loc["G2", "pred_class"] == "visible"  # tie counts as visible (min_fraction 0.5)
    _, strict = predict_visibility(t, m, min_fraction=0.6)
    assert strict.set_index("sv").loc["G2", "pred_class"] == "invisible"
    g1 = maj.loc["G1"]
    assert g1.visible_fraction == pytest.approx(2 / 3)
    assert (g1.margin_min_deg, g1.margin_max_deg) == (-10.0, 1.0)
    assert g1.margin_mean_deg == pytest.approx(-8.0 / 3) and g1.margin_median_deg == 1.0
    assert (g1.el_start_deg, g1.el_end_deg, g1.az_start_deg, g1.az_end_deg) == (31.0, 20.0, 350.0, 5.0)
    a = np.radians([350.0, 355.0, 5.0])  # circular mean across north (arithmetic: 236.7)
    assert g1.az_mean_deg == pytest.approx(np.degrees(np.arctan2(np.sin(a).sum(), np.cos(a).sum())) % 360)
    assert abs(g1.az_mean_deg - 356.67) < 0.01
    g3 = maj.loc["G3"]  # the NaN epoch is counted, not guessed
    assert (g3.n_epochs, g3.n_predicted, g3.n_no_geometry) == (3, 2, 0 + 1)
    assert g3.visible_fraction == 0.5 and g3.t_end_gps_ns - g3.t_start_gps_ns == 2_000_000_000


def test_one_prediction_per_epoch_and_satellite():
    m = mask(np.full(360, 10.0))
    # Two signals of G1 (same direction) and a row without geometry that must not win.
    t = table([(0, "G1", np.nan, np.nan), (0, "G1", 45.0, 10.0), (0, "G1", 45.0, 10.0), (0, "E1", 5.0, 3.0)])
    pe, ps = predict_visibility(t, m)
    assert len(pe) == 2 and pe.set_index("sv").loc["G1", "margin_deg"] == 35.0
    assert ps.set_index("sv").loc["G1", "n_epochs"] == 1


def test_mask_unknown_is_na():
    el = np.full(360, 10.0)
    el[90:100] = np.nan
    pe, ps = predict_visibility(table([(0, "G1", 45.0, 95.0), (0, "G2", 45.0, 10.0)]), mask(el))
    pe = pe.set_index("sv")
    assert pd.isna(pe.loc["G1", "pred_visible"]) and pe.loc["G2", "pred_visible"]
    assert pe.attrs["n_mask_unknown"] == 1 and ps.set_index("sv").loc["G1", "pred_class"] == "unknown"


def test_grid_north_correction_matches_pyproj_convergence():
    pyproj = pytest.importorskip("pyproj")
    obs = (85000.0, 447500.0, 1.5)  # Delft, RD New
    grid = mask(np.full(360, 10.0), crs=RD, observer=obs)
    lon, lat = pyproj.Transformer.from_crs(RD, "EPSG:4326", always_xy=True).transform(*obs[:2])
    conv = pyproj.Proj(RD).get_factors(lon, lat).meridian_convergence
    off = true_north_grid_bearing_deg(grid)
    assert off == pytest.approx(-conv, abs=1e-3) and abs(off) > 0.5
    assert true_north_grid_bearing_deg(mask(np.full(360, 10.0), crs=RD, north="true")) == 0.0
    # A wall on grid azimuths [0, 180): a satellite at true az 359.2 is at grid az ~0.0 -> hidden.
    el = np.where(np.arange(360) < 180, 60.0, 0.0)
    el[179] = 0.0
    wall = mask(el, crs=RD, observer=obs, north="grid")
    t = table([(0, "G1", 30.0, 359.2)])
    pe, _ = predict_visibility(t, wall, interp="nearest")
    assert pe.mask_az_deg.iloc[0] == pytest.approx((359.2 + off) % 360)
    assert not pe.pred_visible.iloc[0]
    pe_raw, _ = predict_visibility(t, wall, interp="nearest", correct_north=False)
    assert pe_raw.pred_visible.iloc[0]


def test_bad_input():
    m = mask(np.full(360, 30.0))
    t = table([(0, "G1", 40.0, 10.0)])
    with pytest.raises(ParameterError, match="el_deg"):
        predict_visibility(t.drop(columns="el_deg"), m)
    with pytest.raises(ParameterError):
        predict_visibility(t, m, rule="vote")
    with pytest.raises(ParameterError):
        predict_visibility(t, m, min_fraction=0)
    with pytest.raises(ParameterError):
        predict_visibility(t, m, interp="cubic")
    with pytest.raises(ParameterError):
        predict_visibility(t, "mask.gpkg")


def test_write_visibility_csv(tmp_path):
    m = mask(np.full(360, 30.0))
    pe, ps = predict_visibility(table([(0, "G1", 40.0, 10.0), (0, "C7", np.nan, np.nan)]), m)
    out = write_visibility(pe, tmp_path / "p.csv", per_sv=ps)
    assert [p.name for p in out] == ["p.csv", "p_sv.csv"]
    back = pd.read_csv(tmp_path / "p.csv", dtype={"pred_visible": "boolean"})
    b = back.set_index("sv")
    assert b.loc["G1", "pred_visible"] is True or bool(b.loc["G1", "pred_visible"])
    assert pd.isna(b.loc["C7", "pred_visible"])
    np.testing.assert_allclose(back.margin_deg.to_numpy(), pe.margin_deg.to_numpy(), equal_nan=True)
    assert (tmp_path / "p.csv.json").is_file() and (tmp_path / "p_sv.csv.json").is_file()
    from gisvis.errors import OutputExistsError
    with pytest.raises(OutputExistsError):
        write_visibility(pe, tmp_path / "p.csv", per_sv=ps)
