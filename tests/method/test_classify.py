"""Signal characteristics, classification and the sky-mask combination.

Truth: synthetic sessions with injected multipath (known invisible
satellites), brute-force numpy re-computations, and the smartLoc Berlin
recording with per-measurement NLOS labels (real data).
"""

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import ParameterError
from gisvis.method.classify import classify_signals, classify_windows, prc_series, signal_characteristics
from gisvis.method.combine import candidate_correlation, combine_with_skymask, final_table
from gisvis.method.predict import predict_from_skymask
from gisvis.skymask import SkyMask

from gnss_synth import make_session

BAD = ("G6", "C4")


@pytest.fixture(scope="module")
def session():
    """20 epochs, a receiver clock drift that wanders (common to all), two multipath satellites."""
    obs, truth = make_session(n_epochs=20, n_per_const=20, consts=("G", "R", "E", "C"), prr_noise_mps=0.05,
                              seed=7)
    rng = np.random.default_rng(1)
    t = obs["gps_time_ns"].to_numpy()
    ep = pd.factorize(t, sort=True)[0]
    drift = 50.0 + np.cumsum(rng.normal(0, 0.5, ep.max() + 1))   # m/s, common to the epoch
    obs["prr_mps"] += drift[ep]
    bad = obs["sv"].isin(BAD).to_numpy()
    obs.loc[bad, "prr_mps"] += rng.normal(0, 1.0, bad.sum())
    obs.loc[bad, "cn0_dbhz"] += rng.normal(0, 6.0, bad.sum())
    obs["cn0_dbhz"] += rng.normal(0, 0.5, len(obs))
    return obs, truth, drift


def test_prc_median_equals_brute_force(session):
    obs, truth, _ = session
    s = prc_series(obs, receiver=truth["rx"])
    S, V = obs[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy(), obs[["sv_vx_mps", "sv_vy_mps", "sv_vz_mps"]].to_numpy()
    u = (S - truth["rx"]) / np.linalg.norm(S - truth["rx"], axis=1)[:, None]
    raw = obs["prr_mps"].to_numpy() + obs["sv_clock_drift_mps"].to_numpy() - np.einsum("ij,ij->i", V, u)
    ref = obs.assign(raw=raw)
    ref["prc"] = ref["raw"] - ref.groupby("gps_time_ns")["raw"].transform("median")
    m = s.merge(ref[["gps_time_ns", "sv", "raw", "prc"]], on=["gps_time_ns", "sv"])
    assert len(m) == len(obs)
    assert np.allclose(m["prc_raw_mps"], m["raw"], atol=1e-9)
    assert np.allclose(m["prc_mps"], m["prc"], atol=1e-9)


@pytest.mark.parametrize("drift", ["median", "velocity"])
def test_multipath_satellites_are_invisible(session, drift):
    obs, truth, _ = session
    ch = signal_characteristics(obs, drift=drift, receiver=truth["rx"], mask_deg=15)
    cl = classify_signals(ch)
    inv = set(cl.loc[cl["signal_reason"] == "Prc+C/N0", "sv"])
    assert inv == set(BAD)
    # clean satellites: Prc std ~ the injected 0.05 m/s noise once the drift is
    # gone; the LS velocity solution lets the multipath leak into every
    # residual (why "median" is the default).
    clean = cl[~cl["sv"].isin(BAD) & (cl["signal_reason"] == "")]
    assert clean["prc_std_mps"].median() < {"median": 0.07, "velocity": 0.2}[drift]
    low = set(cl.loc[cl["el_deg"] < 15, "sv"])
    assert set(cl.loc[cl["signal_reason"] == "EA", "sv"]) == low
    assert cl.attrs["prc_avg_mps"] == pytest.approx(cl.loc[cl["el_deg"] >= 15, "prc_std_mps"].mean())


def test_without_drift_removal_stds_share_the_clock(session):
    """drift='none' (the paper's apparent practice): every satellite carries
    the wandering clock drift, so clean stds are equal and ~ std(drift)."""
    obs, truth, drift = session
    ch = signal_characteristics(obs, drift="none", receiver=truth["rx"])
    clean = ch[~ch["sv"].isin(BAD)]["prc_std_mps"]
    assert clean.median() == pytest.approx(np.std(drift, ddof=1), rel=0.1)


def test_delta_pr_method_needs_no_states():
    rng = np.random.default_rng(0)
    rows = []
    for e in range(12):
        for k, rate in enumerate([-300.0, 120.0, 550.0, -40.0, 10.0]):
            jump = 3000.0 if e >= 6 else 0.0            # common clock jump: removed by the median
            pr = 2.2e7 + k * 1e5 + rate * e + jump + rng.normal(0, 0.02)
            rows.append(dict(gps_time_ns=e * 1_000_000_000, sv=f"G{k + 1}", pseudorange_m=pr,
                             prr_mps=rate + (2.0 * rng.standard_normal() if k == 2 else 0.0),
                             cn0_dbhz=40.0 + (rng.normal(0, 5) if k == 2 else rng.normal(0, 0.3)), el_deg=45.0))
    obs = pd.DataFrame(rows)
    cl = classify_signals(signal_characteristics(obs, method="delta_pr"))
    assert cl.loc[cl["signal_reason"] != "", "sv"].tolist() == ["G3"]
    assert cl.set_index("sv").loc["G1", "prc_std_mps"] < 0.1


def test_single_epoch_session_raises(session):
    obs, truth, _ = session
    one = obs[obs["gps_time_ns"] == obs["gps_time_ns"].min()]
    with pytest.raises(ParameterError, match="2 epochs"):
        signal_characteristics(one, receiver=truth["rx"])


def test_satellite_with_one_epoch_is_invisible_for_epochs(session):
    obs, truth, _ = session
    last = obs["gps_time_ns"].max()
    extra = obs[(obs["gps_time_ns"] == last) & (obs["sv"] == "G6")].assign(sv="G31")
    cl = classify_signals(signal_characteristics(pd.concat([obs, extra], ignore_index=True), receiver=truth["rx"]))
    assert cl.set_index("sv").loc["G31", "signal_reason"] in ("epochs", "EA")


def test_candidate_correlation_is_mean_pearson():
    rng = np.random.default_rng(2)
    t = np.arange(30) * 10 ** 9
    base = rng.normal(size=30)
    series = {"A": base + 0.1 * rng.normal(size=30), "B": base + 0.2 * rng.normal(size=30),
              "C": base + 0.1 * rng.normal(size=30), "D": rng.normal(size=30)}
    series["A"][:5] = np.nan
    long = pd.DataFrame([{"gps_time_ns": ti, "sv": s, "prc_raw_mps": v[i]} for s, v in series.items()
                         for i, ti in enumerate(t)])
    ref = []
    for s in ("A", "B"):
        m = np.isfinite(series[s])
        ref.append(np.corrcoef(series["C"][m], series[s][m])[0, 1])
    assert candidate_correlation(long, "C", ["A", "B"]) == pytest.approx(np.mean(ref), abs=1e-12)
    classes = pd.DataFrame({"sv": list("ABCD"), "signal_visible": True, "signal_reason": ""})
    comb = combine_with_skymask(classes, ["A", "B"], prc_series=long).set_index("sv")
    assert comb.loc["C", "final"] == "selected" and comb.loc["C", "candidate_corr"] > 0.9
    assert comb.loc["D", "final"] == "excluded" and abs(comb.loc["D", "candidate_corr"]) < 0.4


def _mask(el):
    az = np.arange(0, 360, 1.0)
    n = len(az)
    return SkyMask(az_deg=az, el_deg=np.where((az >= 90) & (az < 270), el, 5.0), dist_m=np.full(n, 10.0),
                   x_m=np.zeros(n), y_m=np.zeros(n), z_m=np.zeros(n), edge=np.zeros(n, bool),
                   observer=(0.0, 0.0, 0.0), crs="EPSG:32610")


def test_skymask_prediction_and_full_chain(session):
    obs, truth, _ = session
    obs = obs.copy()
    # give the satellites azimuths: even PRNs south (behind a 60 deg wall), odd north
    prn = obs["sv"].str[1:].astype(int)
    obs["az_deg"] = np.where(prn % 2 == 0, 180.0, 0.0)
    pred = predict_from_skymask(obs, _mask(60.0))
    p = pred.set_index("sv")
    el = obs.groupby("sv")["el_deg"].median()
    for s in p.index:
        south = int(s[1:]) % 2 == 0
        frac = (obs.loc[obs["sv"] == s, "el_deg"] > (60.0 if south else 5.0)).mean()
        assert p.loc[s, "sky_visible_frac"] == pytest.approx(frac)
        assert p.loc[s, "sky_margin_med_deg"] == pytest.approx(el[s] - (60.0 if south else 5.0), abs=0.5)
    ch, ser = signal_characteristics(obs, receiver=truth["rx"], return_series=True)
    cl = classify_signals(ch)
    comb = combine_with_skymask(cl, pred, prc_series=ser)
    c = comb.set_index("sv")
    for s in comb["sv"]:
        row = c.loc[s]
        if not row["signal_visible"]:
            assert row["final"] == "excluded"
        elif row["sky_visible"]:
            assert row["category"] == "common" and row["final"] == "selected"
        else:
            assert row["category"] == "candidate"
            assert (row["final"] == "selected") == (row["candidate_corr"] >= 0.4)
    # the raw series share the wandering receiver drift: clean candidates correlate
    cands = comb[(comb["category"] == "candidate")]
    assert (cands["candidate_corr"] > 0.4).mean() > 0.5
    tab = final_table(comb)
    assert sorted(s for col in tab for s in tab[col] if s) == sorted(comb.loc[comb["final"] == "selected", "sv"])


def test_predict_from_skymask_is_predict_visibility():
    """One implementation: the adapter's columns are predict_visibility's per-satellite
    summary; epochs with an unknown mask are left out (not invisible), one vote per
    epoch whatever the number of signals; an all-unknown satellite is NA -> candidate."""
    from gisvis.method.predict import predict_visibility

    az = np.arange(0, 360, 1.0)
    el = np.where((az >= 180) & (az < 200), np.nan, 30.0)   # a sector with an unknown mask
    n = len(az)
    m = SkyMask(az_deg=az, el_deg=el, dist_m=np.full(n, 10.0), x_m=np.zeros(n), y_m=np.zeros(n),
                z_m=np.zeros(n), edge=np.zeros(n, bool), observer=(0.0, 0.0, 0.0), crs=None)
    rows = [  # (epoch, sv, el, az)
        (0, "G1", 40.0, 10.0), (0, "G1", 40.0, 10.0), (1, "G1", 40.0, 10.0), (2, "G1", 40.0, 10.0),
        (3, "G1", 20.0, 10.0),
        (0, "G2", 50.0, 190.0), (1, "G2", 50.0, 190.0),
        (0, "G3", 50.0, 185.0), (1, "G3", 50.0, 185.0), (2, "G3", 40.0, 10.0), (3, "G3", 20.0, 10.0),
    ]
    e, sv, el_r, az_r = zip(*rows)
    obs = pd.DataFrame({"gps_time_ns": np.array(e, np.int64) * 10**9, "sv": list(sv),
                        "el_deg": np.array(el_r), "az_deg": np.array(az_r)})
    p = predict_from_skymask(obs, m).set_index("sv")
    # Brute force over the epochs with a known mask (30 deg there): G1 3 of 4, G3 1 of 2.
    assert p.loc["G1", "sky_visible_frac"] == 0.75 and bool(p.loc["G1", "sky_visible"])
    assert p.loc["G1", "sky_margin_med_deg"] == 10.0
    assert p.loc["G3", "sky_visible_frac"] == 0.5 and bool(p.loc["G3", "sky_visible"])  # tie: visible
    assert p.loc["G3", "n_predicted"] == 2 and p.loc["G3", "sky_margin_med_deg"] == 0.0
    assert pd.isna(p.loc["G2", "sky_visible"]) and p.loc["G2", "sky_class"] == "unknown"
    _, ps = predict_visibility(obs, m, correct_north=False)
    ps = ps.set_index("sv")
    np.testing.assert_array_equal(p["sky_visible_frac"], ps.loc[p.index, "visible_fraction"])
    np.testing.assert_array_equal(p["sky_margin_med_deg"], ps.loc[p.index, "margin_median_deg"])
    assert p["sky_class"].tolist() == ps.loc[p.index, "pred_class"].tolist()
    classes = pd.DataFrame({"sv": ["G1", "G2", "G3"], "signal_visible": True, "signal_reason": ""})
    comb = combine_with_skymask(classes, predict_from_skymask(obs, m)).set_index("sv")
    assert comb.loc["G2", "category"] == "candidate" and comb["sky_visible"].dtype == bool
    assert comb.loc["G1", "category"] == "common" and comb.loc["G3", "category"] == "common"
    # Without gps_time_ns every row is its own epoch (G1: 4 of 5 rows above).
    p2 = predict_from_skymask(obs.drop(columns="gps_time_ns"), m).set_index("sv")
    assert p2.loc["G1", "sky_visible_frac"] == 0.8


def test_predict_from_skymask_true_north_option():
    """correct_north=True turns true azimuths into the mask's grid azimuths by the meridian
    convergence (grid azimuth = true - convergence); independent value: pyproj's analytic
    convergence (the implementation projects a point north through WGS 84: < 1e-3 deg apart)."""
    import pyproj

    x0, y0 = 85000.0, 447500.0   # Delft, RD New: convergence about -0.8 deg
    crs = pyproj.CRS("EPSG:28992")
    lon, lat = pyproj.Transformer.from_crs(crs, "EPSG:4326", always_xy=True).transform(x0, y0)
    conv = float(pyproj.Proj(crs).get_factors(lon, lat).meridian_convergence)
    az = np.arange(0, 360, 1.0)
    el = np.clip(az - 90.0, 0.0, 60.0)   # a ramp: the margin shows the azimuth shift
    n = len(az)
    m = SkyMask(az_deg=az, el_deg=el, dist_m=np.full(n, 10.0), x_m=np.zeros(n), y_m=np.zeros(n),
                z_m=np.zeros(n), edge=np.zeros(n, bool), observer=(x0, y0, 1.5), crs="EPSG:28992")
    obs = pd.DataFrame({"gps_time_ns": [0, 0], "sv": ["G1", "G2"], "el_deg": [70.0, 70.0],
                        "az_deg": [120.0, 130.0]})
    true = predict_from_skymask(obs, m, correct_north=True).set_index("sv")
    grid = predict_from_skymask(obs.assign(az_deg=obs.az_deg - conv), m).set_index("sv")
    np.testing.assert_allclose(true["sky_margin_med_deg"], grid["sky_margin_med_deg"], atol=1e-3)
    # on the ramp (slope 1 deg/deg) the shift moves the margin by the convergence
    np.testing.assert_allclose(true["sky_margin_med_deg"] - (70.0 - (obs.az_deg.to_numpy() - 90.0)), conv,
                               atol=1e-3)
    assert abs(conv) > 0.5


def test_combine_excludes_unobserved_predicted():
    classes = pd.DataFrame({"sv": ["G1", "G2"], "signal_visible": [True, False], "signal_reason": ["", "EA"]})
    comb = combine_with_skymask(classes, ["G1", "G2", "G9"]).set_index("sv")
    assert comb.loc["G9", "final_reason"] == "not observed" and comb.loc["G9", "final"] == "excluded"
    assert comb.loc["G2", "final_reason"] == "signal invisible (EA)"
    assert comb.loc["G1", "final"] == "selected"
    with pytest.raises(ParameterError):
        combine_with_skymask(classes, ["G1"], corr_min=2)


# --------------------------------------------------------------------------- smartLoc (real NLOS labels)

def _smartloc(shared_data):
    p = shared_data / "gnss" / "smartloc" / "tu_chemnitz_berlin_1_raw.csv"
    if not p.exists():
        pytest.skip(f"{p} missing")
    d = pd.read_csv(p, sep=";")
    d.columns = [c.split(" (")[0].split(" [")[0] for c in d.columns]
    d = d[d["GNSS identifier"].isin(["GPS", "Glonass"]) & (d["NLOS"].astype(str) != "#")]
    gps = (d["GNSS identifier"] == "GPS").to_numpy()
    # u-blox freqId = GLONASS channel + 7
    f = np.where(gps, 1575.42e6, 1602e6 + (d["Frequency slot - only Glonass"].to_numpy() - 7) * 0.5625e6)
    return pd.DataFrame({
        "gps_time_ns": (d["GPSWeek"].astype("int64") * 604800 * 10 ** 9
                        + np.round(d["GPSSecondsOfWeek"] * 1e9)).astype("int64").to_numpy(),
        "sv": np.where(gps, "G", "R") + d["Satellite identifier"].astype(str).to_numpy(),
        "pseudorange_m": d["Pseudorange measurement"].to_numpy(),
        "prr_mps": -299792458.0 / f * d["Doppler measurement"].to_numpy(),   # Eq. 4
        "cn0_dbhz": d["Carrier-to-noise density ratio"].astype(float).to_numpy(),
        "el_deg": 45.0,                                   # no ephemeris for 2016: EA not used
        "nlos": d["NLOS"].astype(int).to_numpy()})


def _prec_rec(obs, rule):
    r = classify_windows(obs, 2.0, method="delta_pr", mask_deg=0.0, rule=rule)
    m = r["signal_visible"].notna().to_numpy()
    inv = ~r["signal_visible"][m].astype(bool).to_numpy()
    lab = obs["nlos"].to_numpy()[m] == 1
    return (inv & lab).sum() / inv.sum(), (inv & lab).sum() / lab.sum(), lab.mean()


def test_smartloc_nlos_precision_better_than_chance(shared_data):
    """Moving car, 5 Hz, 6.6 s: 2-s windows, Prc by Doppler vs differenced
    pseudorange.  Measured: paper rule precision 0.504 (recall 0.289) vs an
    NLOS base rate of 0.454; Prc std alone 0.659 / 0.599; C/N0 std alone
    0.403 (worse than chance -- the weak half of the paper's rule here)."""
    obs = _smartloc(shared_data)
    prec, rec, base = _prec_rec(obs, "both")
    assert prec > base and rec > 0.2
    prec_p, rec_p, _ = _prec_rec(obs, "prc")
    assert prec_p > base + 0.1 and rec_p > 0.5


# --------------------------------------------------------------------------- vectorised vs per-group references

def _prc_series_full_copy(obs, receiver):
    """The former prc_series selection (full-table copies, pandas sort) for drift='median'."""
    from gisvis.gnss import wls as W

    obs = obs.reset_index(drop=True)
    obs = obs[W.primary_signals(obs)].reset_index(drop=True)
    obs = obs.sort_values(["sv", "gps_time_ns"], kind="stable").reset_index(drop=True)
    u = W.line_of_sight(obs, receiver)
    vs = obs[["sv_vx_mps", "sv_vy_mps", "sv_vz_mps"]].to_numpy(np.float64)
    raw = obs["prr_mps"].to_numpy(np.float64) + np.nan_to_num(obs["sv_clock_drift_mps"].to_numpy(np.float64)) \
        - np.einsum("ij,ij->i", vs, u)
    out = pd.DataFrame({"gps_time_ns": obs["gps_time_ns"].to_numpy(np.int64), "sv": obs["sv"].astype(str).to_numpy(),
                        "prc_raw_mps": raw, "cn0_dbhz": obs["cn0_dbhz"].to_numpy(np.float64)})
    out["prc_mps"] = raw - out.groupby("gps_time_ns")["prc_raw_mps"].transform("median").to_numpy()
    return out.sort_values(["gps_time_ns", "sv"], kind="stable").reset_index(drop=True)


def test_prc_series_and_stds_equal_the_per_group_reference(sample_dir):
    from gisvis.gnss.observables import compute_observables
    from gisvis.gnss.wls import solve_wls

    d = sample_dir / "sessions" / "tall_buildings"
    obs = compute_observables(d / "gnss_log.txt.gz", nav=d / "nav.rnx.gz").table
    obs = obs[obs["eph_ok"].to_numpy(bool)].reset_index(drop=True)
    fx = solve_wls(obs)
    chars, ser = signal_characteristics(obs, receiver=fx, return_series=True)
    ref = _prc_series_full_copy(obs, fx)
    assert (ser["sv"].to_numpy() == ref["sv"].to_numpy()).all()
    for c in ("gps_time_ns", "prc_raw_mps", "prc_mps", "cn0_dbhz"):
        assert np.array_equal(ser[c].to_numpy(), ref[c].to_numpy(), equal_nan=True), c
    # stds: np.std(ddof=1) of each satellite's finite values, as a per-group apply
    for col, name in (("cn0_dbhz", "cn0_std_dbhz"), ("prc_mps", "prc_std_mps")):
        exp = ref.groupby("sv", sort=False)[col].apply(
            lambda s: np.std(s.to_numpy()[np.isfinite(s.to_numpy())], ddof=1)
            if np.isfinite(s.to_numpy()).sum() >= 2 else np.nan)
        got = chars.set_index("sv")[name]
        assert np.array_equal(got.loc[exp.index].to_numpy(), exp.to_numpy(), equal_nan=True), name
