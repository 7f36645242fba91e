"""gisvis.pipelines.position: the end-to-end chain, against independent truth.

* a shipped simulated low-rise session on the sample DSM: the accuracy
  numbers equal a plain numpy/pyproj recomputation from the fixes, and the
  selection follows Table 1;
* a zero-noise, LOS-only simulated session: the all-satellite WLS error is ~0;
* GSDC 2023 Pixel 7 Pro (real phone, surveyed truth) with Google's satellite
  states: horizontal errors within the range of Google's own WLS;
* bad input: no truth, station outside the DSM, < 4 satellites, one epoch,
  existing output.  (Batches of sessions: tests/batch/test_positions.py.)
"""

import json
import warnings

import numpy as np
import pandas as pd
import pytest
from pyproj import Transformer

from gisvis.errors import CoverageError, CRSError, InsufficientSatellitesError, OutputExistsError, ParameterError
from gisvis.pipelines.position import run_position, run_position_table

CRS = "EPSG:5186"


def _session(sample_dir, env):
    d = sample_dir / "sessions" / env
    tr = pd.read_csv(d / "truth.csv")
    return d, (tr["x_m"].mean(), tr["y_m"].mean(), tr["h_m"].mean())


@pytest.fixture(scope="module")
def low_rise(sample_dir, tmp_path_factory):
    d, truth = _session(sample_dir, "low_rise")
    out = tmp_path_factory.mktemp("pos") / "lr.gpkg"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = run_position(d / "gnss_log.txt.gz", nav=d / "nav.rnx.gz", dsm=sample_dir / "campus_dsm.tif",
                         truth=truth, truth_crs=CRS, output=out, quiet=True)
    return r, truth, out


def _numpy_accuracy(fixes, truth):
    """Session mean (ECEF mean) and per-epoch 2D errors, straight from pyproj + numpy."""
    ok = np.isfinite(fixes["x_ecef_m"].to_numpy())
    P = fixes.loc[ok, ["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy()
    to_map = Transformer.from_crs("EPSG:4978", CRS, always_xy=True)
    mx, my, _ = to_map.transform(*P.mean(axis=0))
    ex, ey, _ = to_map.transform(P[:, 0], P[:, 1], P[:, 2])
    e2d = np.hypot(ex - truth[0], ey - truth[1])
    return mx - truth[0], my - truth[1], e2d


def test_accuracy_equals_independent_recomputation(low_rise):
    r, truth, _ = low_rise
    for name in ("wls_all", "selected"):
        dx, dy, e2d = _numpy_accuracy(r.fixes[name], truth)
        row = r.accuracy.loc[name]
        assert row["dx_m"] == pytest.approx(dx, abs=1e-6)
        assert row["dy_m"] == pytest.approx(dy, abs=1e-6)
        assert row["dd_m"] == pytest.approx(np.hypot(dx, dy), abs=1e-6)
        assert row["median_m"] == pytest.approx(np.median(e2d), abs=1e-6)
        assert row["rms_m"] == pytest.approx(np.sqrt(np.mean(e2d ** 2)), abs=1e-6)
        assert row["p95_m"] == pytest.approx(np.percentile(e2d, 95), abs=1e-6)
    w, s = r.accuracy.loc["wls_all", "dd_m"], r.accuracy.loc["selected", "dd_m"]
    assert r.accuracy.loc["selected", "rate_of_improvement_pct"] == pytest.approx((w - s) / s * 100)


def test_summary_json_matches_result(low_rise):
    r, truth, out = low_rise
    js = json.loads(out.with_suffix(".json").read_text())
    assert js["format"] == "gisvis-position"
    for name in ("wls_all", "selected"):
        s, m = js["solutions"][name], r.means[name]
        dx, dy, e2d = _numpy_accuracy(r.fixes[name], truth)
        assert s["mean_x_m"] == pytest.approx(m["x_m"]) and s["mean_lat_deg"] == pytest.approx(m["lat_deg"])
        assert s["dx_m"] == pytest.approx(dx, abs=1e-6) and s["dy_m"] == pytest.approx(dy, abs=1e-6)
        assert s["err_2d_rms_m"] == pytest.approx(np.sqrt(np.mean(e2d ** 2)), abs=1e-6)
        assert s["n_epochs"] == int(np.isfinite(r.fixes[name]["x_ecef_m"]).sum())
        assert s["n_sats_median"] == np.median(r.fixes[name]["n_sats"])
    w, sm = js["solutions"]["wls_all"]["dd_m"], js["solutions"]["selected"]["dd_m"]
    assert js["rate_of_improvement_pct"] == pytest.approx((w - sm) / sm * 100)
    prov = js["provenance"]
    assert prov["software"].startswith("gisvis") and prov["params"]["mask_deg"] == 15.0
    assert {i["name"] for i in prov["inputs"]} >= {"gnss_log.txt.gz", "nav.rnx.gz", "campus_dsm.tif"}


def test_selection_follows_table_1(low_rise):
    r, _, _ = low_rise
    c = r.combined
    common = (c["observed"] & c["signal_visible"] & c["sky_visible"].astype(bool))
    cand = c["observed"] & c["signal_visible"] & ~c["sky_visible"].astype(bool)
    expect = set(c.loc[common, "sv"]) | set(c.loc[cand & (c["candidate_corr"] >= 0.4), "sv"])
    assert set(c.loc[c["final"] == "selected", "sv"]) == expect
    # the selected solution used only those satellites (primary signal each)
    assert (r.fixes["selected"]["n_sats"] <= len(expect)).all()
    assert (r.fixes["selected"]["n_sats"] < r.fixes["wls_all"]["n_sats"]).all()
    # every signal-invisible satellite is excluded, whatever the sky mask says
    assert (c.loc[~c["signal_visible"], "final"] == "excluded").all()
    # the sky mask is at the initial (phone Fix) position, eye 1.5 m above the DSM
    from gisvis.horizon.sweep import load_dsm, observer_z
    arr, grid = load_dsm(str(r.params["dsm"]))
    ox, oy, oz = r.skymask.observer
    assert (ox, oy) == pytest.approx((r.initial["x_m"], r.initial["y_m"]))
    assert oz == pytest.approx(float(np.asarray(observer_z(arr, grid, ox, oy)).ravel()[0]) + 1.5, abs=1e-6)
    assert r.initial["source"].startswith("fix mean")


@pytest.fixture(scope="module")
def ideal_session(sample_dir, tmp_path_factory):
    """A 6 s zero-noise, LOS-only simulated session at OF1 (the open field)."""
    from gisvis.simulate import simulate_session, write_session

    s = simulate_session(sample_dir / "campus_dsm.tif", (358770.0, 177665.0), phone="ideal", reflections=False,
                         duration_s=6, seed=3)
    d = tmp_path_factory.mktemp("sessions") / "of1"
    return s, write_session(s, d)


def test_zero_noise_los_only_session_has_zero_error(ideal_session):
    s, p = ideal_session
    t = s.truth
    r = run_position(p["log"], nav=p["nav"], truth=(t["x_m"].mean(), t["y_m"].mean(), t["h_m"].mean()),
                     truth_crs=CRS, output_crs=CRS, quiet=True)
    e = r.errors["wls_all"]
    assert np.abs(e["dd_m"]).max() < 0.01 and np.abs(e["dh_m"]).max() < 0.01  # measured ~1e-4 m
    assert r.fixes["selected"] is None  # no DSM: no shadow-matching selection


def test_no_dsm_reports_wls_all_and_classification_in_utm(low_rise):
    r, truth, _ = low_rise
    r2 = run_position_table(r.obs, initial="wls", truth=truth, truth_crs=CRS)
    assert r2.crs.to_epsg() == 32652                      # WGS 84 / UTM 52N at lon 128.7
    assert r2.fixes["selected"] is None and r2.combined is None
    assert list(r2.accuracy.index) == ["wls_all", "selected"] and np.isnan(r2.accuracy.loc["selected", "dd_m"])
    # the same WLS as with a DSM; UTM vs Korea Belt distances differ by the scale factors only
    assert r2.accuracy.loc["wls_all", "dd_m"] == pytest.approx(r.accuracy.loc["wls_all", "dd_m"], rel=2e-3)
    assert set(r2.sv_table["sig_class"]) <= {"visible", "invisible"}
    assert (r2.sv_table["final_class"] == "").all()


def test_without_truth_everything_else_works(low_rise):
    r, _, _ = low_rise
    r2 = run_position_table(r.obs, dsm=r.params["dsm"], phone_fix=np.array(
        [r.initial["x_ecef_m"], r.initial["y_ecef_m"], r.initial["z_ecef_m"]]))
    assert r2.accuracy is None and r2.truth is None and r2.errors["wls_all"] is None
    assert r2.means["selected"]["x_m"] == pytest.approx(r.means["selected"]["x_m"], abs=1e-6)
    assert r2.summary()["solutions"]["selected"].get("dx_m") is None


def test_station_outside_dsm_raises_coverage_error(low_rise):
    r, _, _ = low_rise
    with pytest.raises(CoverageError, match="initial position"):
        run_position_table(r.obs, dsm=r.params["dsm"], initial=(350000.0, 170000.0))


def test_output_crs_other_than_the_dsms_is_refused_by_name(low_rise):
    # The sky mask is computed on the DSM: a report CRS that is not the DSM's used to end in a
    # misleading "outside the DSM"; now the error names both CRSs and the option.
    r, _, _ = low_rise
    with pytest.raises(CRSError, match=r"output_crs EPSG:32652 is not the DSM's CRS .*EPSG:5186"):
        run_position_table(r.obs, dsm=r.params["dsm"], initial="wls", output_crs="EPSG:32652")
    same = run_position_table(r.obs, dsm=r.params["dsm"], initial="wls", output_crs="EPSG:5186")
    assert same.crs.to_epsg() == 5186


def test_fewer_than_four_satellites_raise(low_rise):
    r, _, _ = low_rise
    few = r.obs[r.obs["sv"].isin(r.obs["sv"].unique()[:3])]
    with pytest.raises(InsufficientSatellitesError, match="3 satellite"):
        run_position_table(few, initial="wls")


def test_single_epoch_raises_parameter_error(low_rise):
    r, _, _ = low_rise
    one = r.obs[r.obs["gps_time_ns"] == r.obs["gps_time_ns"].iloc[0]]
    with pytest.raises(ParameterError, match="epoch"):
        run_position_table(one, initial="wls")


def test_bad_options_and_existing_output(low_rise):
    r, _, out = low_rise
    with pytest.raises(ParameterError):
        run_position_table(r.obs, initial="gps")
    with pytest.raises(ParameterError, match="initial_crs"):
        run_position_table(r.obs, initial=(358900.0, 177650.0))
    with pytest.raises(OutputExistsError):
        run_position_table(r.obs, initial="wls", output=out)
    with pytest.raises(ParameterError, match=".gpkg"):
        run_position_table(r.obs, initial="wls", output=out.with_suffix(".shp"))


@pytest.mark.parametrize("kw", [dict(mode="disc"), dict(selected_clocks="one"), dict(mask_deg=float("nan")),
                                dict(uncertainty_radius_m=5.0)])
def test_method_options_fail_before_the_wls(low_rise, monkeypatch, kw):
    # run_method's own checks (gisvis.method.run.check_options), run before any work:
    # the all-satellite WLS is never reached
    import gisvis.gnss.wls as W

    def no_wls(*a, **k):
        raise AssertionError("the WLS ran before the option check")

    monkeypatch.setattr(W, "solve_wls", no_wls)
    r, _, _ = low_rise
    with pytest.raises(ParameterError, match=next(iter(kw))):
        run_position_table(r.obs, initial="wls", **kw)  # no dsm: uncertainty_radius_m needs one


@pytest.mark.parametrize("kw", [dict(mode="disc"), dict(corr_min="high")])
def test_run_position_checks_the_method_options_before_reading_the_log(tmp_path, kw):
    # the log does not exist: a bad option is named first, not InputNotFoundError
    with pytest.raises(ParameterError, match=next(iter(kw))):
        run_position(tmp_path / "no_log.txt", nav=tmp_path / "no_nav.rnx", quiet=True, **kw)


# --------------------------------------------------------------------------- GSDC 2023 (real phone)

GSDC = "gnss/google_decimeter_2023/2023-09-07-18-59-us-ca/pixel7pro"
_CONST = {1: "G", 3: "R", 4: "J", 5: "C", 6: "E"}


def gsdc_table(d):
    """Google's per-satellite states of device_gnss.csv as a measurement table."""
    d = d[d["RawPseudorangeMeters"].notna()].reset_index(drop=True)
    return pd.DataFrame({
        "gps_time_ns": d["utcTimeMillis"].astype("int64") * 1_000_000,
        "sv": [_CONST[c] + str(s) for c, s in zip(d["ConstellationType"], d["Svid"])],
        "constellation": d["ConstellationType"].map(_CONST), "signal": d["SignalType"],
        "carrier_hz": d["CarrierFrequencyHz"], "pseudorange_m": d["RawPseudorangeMeters"],
        "pseudorange_sigma_m": d["RawPseudorangeUncertaintyMeters"],
        "prr_mps": d["PseudorangeRateMetersPerSecond"],
        "prr_sigma_mps": d["PseudorangeRateUncertaintyMetersPerSecond"],
        "sv_x_m": d["SvPositionXEcefMeters"], "sv_y_m": d["SvPositionYEcefMeters"],
        "sv_z_m": d["SvPositionZEcefMeters"], "sv_vx_mps": d["SvVelocityXEcefMetersPerSecond"],
        "sv_vy_mps": d["SvVelocityYEcefMetersPerSecond"], "sv_vz_mps": d["SvVelocityZEcefMetersPerSecond"],
        # Google: pr_corr = raw + SvClockBias - Isrb - iono - tropo (ISB removed: one clock)
        "sv_clock_m": d["SvClockBiasMeters"] - d["IsrbMeters"],
        "sv_clock_drift_mps": d["SvClockDriftMetersPerSecond"],
        "iono_m": d["IonosphericDelayMeters"], "tropo_m": d["TroposphericDelayMeters"],
        "el_deg": d["SvElevationDegrees"], "az_deg": d["SvAzimuthDegrees"], "cn0_dbhz": d["Cn0DbHz"]})


def test_gsdc_pixel7pro_within_google_wls_range(shared_data):
    d = pd.read_csv(shared_data / GSDC / "device_gnss.csv")
    gt = pd.read_csv(shared_data / GSDC / "ground_truth.csv")
    truth = (gt["LongitudeDegrees"].mean(), gt["LatitudeDegrees"].mean(), gt["AltitudeMeters"].mean())
    r = run_position_table(gsdc_table(d), initial="wls", truth=truth, truth_crs="EPSG:4979", clocks="single")
    assert r.crs.to_epsg() == 32610
    ours = r.errors["wls_all"]["dd_m"].to_numpy()
    g = d.groupby("utcTimeMillis")[["WlsPositionXEcefMeters", "WlsPositionYEcefMeters",
                                    "WlsPositionZEcefMeters"]].first().to_numpy()
    x, y, _ = Transformer.from_crs("EPSG:4978", "EPSG:32610", always_xy=True).transform(*g.T)
    google = np.hypot(x - r.truth[0], y - r.truth[1])
    assert 2.4 < google.min() and google.max() < 4.85          # Google's own WLS: 2.46-4.80 m
    # Ours uses one (L1/E1) signal per satellite where Google also uses L5/E5a:
    # the fixes differ by up to ~2 m (measured 1.5-3.0 m errors vs Google's 2.5-4.8 m),
    # so "within the range" = never worse than Google's worst epoch (+0.1 m).
    assert len(ours) == len(google) == 5 and ours.max() <= google.max() + 0.1
    assert np.median(ours) <= np.median(google) + 0.5
    assert r.accuracy.loc["wls_all", "dd_m"] <= google.max()
    # the classification runs on the real data: EA below 15 deg -> invisible
    low = r.sv_table["el_deg"] < 15
    assert (r.sv_table.loc[low, "sig_reason"] == "EA").all() and low.any()


def test_gzip_log_read_directly_and_initial_is_the_fix_mean(sample_dir, monkeypatch):
    import gzip

    import gisvis.simulate.logger as logger

    def no_read_log(*a, **k):
        raise AssertionError("run_position must hand the log to compute_observables")

    monkeypatch.setattr(logger, "read_log", no_read_log)
    d = sample_dir / "sessions" / "tall_buildings"
    r = run_position(d / "gnss_log.txt.gz", nav=d / "nav.rnx.gz", output_crs=CRS, quiet=True)
    # independent: the log's GPS Fix lines, parsed by hand, averaged in ECEF with pyproj
    rows = [ln.split(",") for ln in gzip.open(d / "gnss_log.txt.gz", "rt") if ln.startswith("Fix,")]
    head = next(ln[2:].strip().split(",") for ln in gzip.open(d / "gnss_log.txt.gz", "rt")
                if ln.startswith("# Fix,"))
    col = {n: i for i, n in enumerate(head)}
    gps = [x for x in rows if x[col["Provider"]].upper() == "GPS"]
    assert len(gps) > 0
    lat, lon, alt = (np.array([float(x[col[n]]) for x in gps]) for n in
                     ("LatitudeDegrees", "LongitudeDegrees", "AltitudeMeters"))
    X, Y, Z = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True).transform(lon, lat, alt)
    lo, la, h = Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True).transform(X.mean(), Y.mean(),
                                                                                           Z.mean())
    assert r.initial["source"] == "fix mean"
    assert (r.initial["lat_deg"], r.initial["lon_deg"]) == pytest.approx((la, lo), abs=1e-9)
    assert r.initial["h_m"] == pytest.approx(h, abs=1e-3)
    assert str(d / "gnss_log.txt.gz") in r.inputs and r.params["log"] == str(d / "gnss_log.txt.gz")


def test_selected_holds_isbs_of_wls_all(low_rise):
    """The selected solution holds the ISBs of wls_all (recomputed here with numpy) and estimates one
    clock; the summary JSON records them; selected_clocks="constellation" restores per-constellation clocks."""
    from gisvis.gnss.wls import solve_wls

    r, _, out = low_rise
    f_all = r.fixes["wls_all"]
    ok = (f_all["status"] == "ok").to_numpy() & ~f_all["outlier"].to_numpy(bool)
    assert r.isb_m["ref"] == "G"
    for g, v in r.isb_m["isb_m"].items():
        d = (f_all[f"clock_{g}_m"] - f_all["clock_G_m"]).to_numpy()[ok]
        d = d[np.isfinite(d)]
        assert v == pytest.approx(np.median(d), abs=1e-9) and r.isb_m["n_epochs"][g] == len(d)
    js = json.loads(out.with_suffix(".json").read_text())
    assert js["isb_m"]["isb_m"] == pytest.approx(r.isb_m["isb_m"])
    assert js["counts"]["selected_outliers"] == r.fixes["selected"].attrs["n_outliers"]
    assert js["counts"]["selected_sats_no_isb"] == 0
    f_sel = r.fixes["selected"]
    assert f_sel.attrs["clock_model"] == "held-isb"
    sel = r.combined.loc[r.combined["final"] == "selected", "sv"].astype(str).tolist()
    ini = np.array([r.initial[k] for k in ("x_ecef_m", "y_ecef_m", "z_ecef_m")])
    # independent: subtract the ISBs from the pseudoranges and solve with one clock
    o = r.obs.copy()
    o["pseudorange_m"] = o["pseudorange_m"] - o["constellation"].astype(str).map(r.isb_m["isb_m"]).fillna(np.nan)
    ref = solve_wls(o, sats=sel, clocks="single", initial_ecef=ini, reference_ecef=ini)
    P = ["x_ecef_m", "y_ecef_m", "z_ecef_m"]
    fin = np.isfinite(f_sel["x_ecef_m"].to_numpy())
    assert np.abs(f_sel[P].to_numpy()[fin] - ref[P].to_numpy()[fin]).max() < 1e-6
    r3 = run_position_table(r.obs, dsm=r.params["dsm"], phone_fix=ini, selected_clocks="constellation")
    assert r3.fixes["selected"].attrs["clock_model"] == "estimated"
    with pytest.raises(ParameterError):
        run_position_table(r.obs, dsm=r.params["dsm"], phone_fix=ini, selected_clocks="held")


# -- issue #17: filters as parameters, the drop report, coordinates at the door ----------------
@pytest.fixture(scope="module")
def raised_log(sample_dir, tmp_path_factory):
    """The low-rise session with BiasUncertaintyNanos 500 ns in every 4th epoch (75 of 300)."""
    from android_edit import edit_raw, raw_records, read_lines, write_lines

    d = sample_dir / "sessions" / "low_rise"
    lines = read_lines(d / "gnss_log.txt.gz")
    raised = {ep for _, ep, _ in raw_records(lines) if ep % 4 == 0}
    out = edit_raw(lines, "BiasUncertaintyNanos", lambda ep, f: 500.0 if ep in raised else None)
    tmp = tmp_path_factory.mktemp("raised")
    return d, write_lines(tmp / "gnss_log.txt", out), raised, lines, tmp


def test_bias_filter_loses_exactly_the_raised_epochs(raised_log):
    from gisvis.errors import MeasurementsDroppedWarning

    d, log, raised, lines, _ = raised_log
    nav = d / "nav.rnx.gz"
    base = run_position(d / "gnss_log.txt.gz", nav=nav, quiet=True)
    # default (1e7 ns): the raised uncertainty changes nothing at all
    same = run_position(log, nav=nav, quiet=True)
    np.testing.assert_array_equal(same.fixes["wls_all"]["x_ecef_m"], base.fixes["wls_all"]["x_ecef_m"])
    assert same.drop_report["n_epochs_kept"] == 300
    # 40 ns: 75 of 300 epochs (25 %) go, a warning names the filter and its flag
    with pytest.warns(MeasurementsDroppedWarning, match="--max-bias-sigma-ns"):
        strict = run_position(log, nav=nav, quiet=True, max_bias_sigma_ns=40.0)
    rep = strict.drop_report
    bias = next(f for f in rep["filters"] if f["filter"] == "BiasUncertaintyNanos too large")
    assert bias["epochs"] == len(raised) == 75
    assert rep["n_epochs_kept"] == 300 - 75 == strict.counts["n_epochs"]
    # the epochs kept are the full log's rows of those epochs, solved by the same WLS
    from gisvis.gnss.wls import solve_wls

    f1 = strict.fixes["wls_all"].set_index("gps_time_ns")
    t0 = base.obs[base.obs["gps_time_ns"].isin(f1.index)]
    assert len(f1) == 225 and len(t0) == len(strict.obs)
    f0 = solve_wls(t0).set_index("gps_time_ns")
    np.testing.assert_allclose(f1["x_ecef_m"], f0.loc[f1.index, "x_ecef_m"], atol=1e-3)
    assert strict.params["max_bias_sigma_ns"] == 40.0


def test_no_epoch_left_fails_with_the_filter_and_its_flag(raised_log):
    from android_edit import edit_raw, write_lines

    from gisvis.errors import MeasurementsFilteredError

    d, _, _, lines, tmp = raised_log
    allr = write_lines(tmp / "all_raised.txt", edit_raw(lines, "BiasUncertaintyNanos", lambda ep, f: 500.0))
    with pytest.raises(MeasurementsFilteredError, match=r"all 300 epochs.*--max-bias-sigma-ns") as e:
        run_position(allr, nav=d / "nav.rnx.gz", quiet=True, max_bias_sigma_ns=40.0)
    assert "not enough satellites" not in str(e.value) and "BiasUncertaintyNanos" in str(e.value)
    # the WLS elevation mask can empty a run too: the same error, naming --wls-mask-deg
    with pytest.raises(MeasurementsFilteredError, match="--wls-mask-deg"):
        run_position(d / "gnss_log.txt.gz", nav=d / "nav.rnx.gz", quiet=True, wls_mask_deg=89.0)


def test_wls_mask_and_the_json_drop_report(sample_dir, tmp_path):
    d, truth = _session(sample_dir, "low_rise")
    out = tmp_path / "m.gpkg"
    r = run_position(d / "gnss_log.txt.gz", nav=d / "nav.rnx.gz", quiet=True, wls_mask_deg=20.0,
                     output=out)
    el = r.obs["el_deg"].to_numpy(float)
    masked = next(f for f in r.drop_report["filters"] if f["filter"] == "elevation below the WLS mask")
    assert masked["rows"] == int((el < 20.0).sum()) > 0 and masked["flag"] == "--wls-mask-deg"
    js = json.loads(out.with_suffix(".json").read_text())
    assert js["drop_report"] == json.loads(json.dumps(r.drop_report))
    assert js["provenance"]["params"]["wls_mask_deg"] == 20.0


def test_truth_lat_lon_for_a_geographic_crs_fails_at_the_door(sample_dir):
    from gisvis.geo import transform_xy

    d, truth = _session(sample_dir, "low_rise")
    lon, lat = transform_xy(truth[0], truth[1], CRS, "EPSG:4326")
    with pytest.raises(CoverageError, match=r"X,Y = lon,lat.*is inside: were the coordinates given as lat,lon"):
        run_position(d / "gnss_log.txt.gz", nav=d / "nav.rnx.gz", quiet=True, truth=(lat, lon),
                     truth_crs="EPSG:4326")
    # the right order runs, and its accuracy is that of the projected truth
    r = run_position(d / "gnss_log.txt.gz", nav=d / "nav.rnx.gz", quiet=True, truth=(lon, lat),
                     truth_crs="EPSG:4326", output_crs=CRS)
    assert r.truth[0] == pytest.approx(truth[0], abs=1e-3) and r.truth[1] == pytest.approx(truth[1], abs=1e-3)


def test_non_finite_never_reaches_the_json():
    from gisvis.errors import NonFiniteResultError
    from gisvis.pipelines.position_layers import check_finite_json

    good = {"a": 1.0, "b": [None, 2, {"c": "x"}]}
    check_finite_json(good)
    json.dumps(good, allow_nan=False)
    for bad, where in (({"a": {"b": [1.0, float("inf")]}}, r"a\.b\[1\]"), ({"x": np.nan}, "x")):
        with pytest.raises(ValueError):
            json.dumps(bad, allow_nan=False)  # what the writer would have raised, as a traceback
        with pytest.raises(NonFiniteResultError, match=where):
            check_finite_json(bad)
