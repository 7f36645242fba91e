"""WLS position/velocity: truth round trips, numba vs numpy reference, real phone data."""

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import InsufficientSatellitesError, ParameterError
from gisvis.gnss.wls import (ecef_to_geodetic, estimate_isb, primary_signals, session_mean,
                             solve_velocity, solve_wls, wls_epoch)

from gnss_synth import make_session

POS = ["x_ecef_m", "y_ecef_m", "z_ecef_m"]


@pytest.fixture(scope="module")
def clean():
    return make_session(n_epochs=4, n_per_const=20, consts=("G", "R", "E", "C", "J"))


def test_noise_free_multiconstellation_truth_round_trip(clean):
    obs, truth = clean
    f = solve_wls(obs)
    assert (f["status"] == "ok").all() and f["converged"].all()
    err = np.linalg.norm(f[POS].to_numpy() - truth["rx"], axis=1)
    assert err.max() < 1e-3
    for c, b in truth["clocks"].items():
        assert np.allclose(f[f"clock_{c}_m"], b, atol=1e-3)
    assert f.attrs["clock_groups"] == sorted(truth["clocks"])
    assert np.allclose(f["lat_deg"], 37.69, atol=1e-9) and np.allclose(f["h_m"], 20.0, atol=1e-3)


def test_without_sagnac_the_fix_is_off_by_tens_of_metres(clean):
    obs, truth = clean
    f = solve_wls(obs, sagnac=False)
    err = np.linalg.norm(f[POS].to_numpy() - truth["rx"], axis=1)
    assert (err > 5).all()
    # add_sv_states output (tx_time_gps_s column) is already rotated: auto -> no Sagnac
    assert solve_wls(obs.assign(tx_time_gps_s=0.0)).attrs["sagnac"] is False


def test_numba_batch_equals_numpy_reference_with_noise():
    obs, truth = make_session(n_epochs=6, n_per_const=20, noise_m=5.0, seed=3)
    f, res = solve_wls(obs, residuals=True)
    for i, (t, o) in enumerate(obs.groupby("gps_time_ns")):
        g = pd.factorize(o["constellation"], sort=True)[0]
        r = wls_epoch(o[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy(), o["pseudorange_m"].to_numpy(),
                      1 / o["pseudorange_sigma_m"].to_numpy() ** 2, g)
        row = f[f["gps_time_ns"] == t].iloc[0]
        assert np.abs(r["x_ecef_m"] - row[POS].to_numpy(float)).max() < 1e-6
        assert np.allclose(r["dop"], row[["gdop", "pdop", "hdop", "vdop"]].to_numpy(float), rtol=1e-9)
        assert np.abs(r["residuals_m"] - res.loc[o.index].to_numpy()).max() < 1e-6
        assert r["n_iter"] == row["n_iter"]
    err = np.linalg.norm(f[POS].to_numpy() - truth["rx"], axis=1)
    assert 0.01 < err.max() < 30  # noisy but sane


def test_dop_matches_brute_force_geometry(clean):
    obs, truth = clean
    o = obs[obs["gps_time_ns"] == obs["gps_time_ns"].min()]
    f = solve_wls(o)
    # brute force: unit vectors from the true position (Sagnac-rotated sats), one clock column per system
    from gnss_synth import OMEGA_E, C
    S = o[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()
    tau = np.linalg.norm(S - truth["rx"], axis=1) / C
    th = OMEGA_E * tau
    Sr = np.column_stack([np.cos(th) * S[:, 0] + np.sin(th) * S[:, 1], -np.sin(th) * S[:, 0] + np.cos(th) * S[:, 1],
                          S[:, 2]])
    u = (Sr - truth["rx"]) / np.linalg.norm(Sr - truth["rx"], axis=1)[:, None]
    cols = pd.get_dummies(o["constellation"]).to_numpy(float)
    Q = np.linalg.inv(np.hstack([-u, cols]).T @ np.hstack([-u, cols]))
    assert f["gdop"].iloc[0] == pytest.approx(np.sqrt(np.trace(Q)), rel=1e-6)
    assert f["pdop"].iloc[0] == pytest.approx(np.sqrt(np.trace(Q[:3, :3])), rel=1e-6)
    up = truth["rx"] / np.linalg.norm(truth["rx"])  # geocentric up: VDOP within 1 %
    assert f["vdop"].iloc[0] == pytest.approx(np.sqrt(up @ Q[:3, :3] @ up), rel=1e-2)


def test_epoch_with_too_few_satellites_is_flagged_and_skipped(clean):
    obs, truth = clean
    t = np.sort(obs["gps_time_ns"].unique())
    first = obs[obs["gps_time_ns"] == t[0]]
    drop = first[first["constellation"] == "G"].index[1:]     # 1 GPS row left
    thin = obs.drop(first.index[first["constellation"] != "G"]).drop(drop)   # epoch 0: 1 row
    f = solve_wls(thin)
    assert f.loc[0, "status"] == "insufficient" and np.isnan(f.loc[0, "x_ecef_m"])
    assert f.attrs["n_skipped"] == 1 and f.attrs["n_solved"] == len(t) - 1
    assert np.linalg.norm(f.loc[1:, POS].to_numpy() - truth["rx"], axis=1).max() < 1e-3


def test_no_solvable_epoch_raises(clean):
    obs, _ = clean
    three = obs.groupby("gps_time_ns").head(3)
    with pytest.raises(InsufficientSatellitesError):
        solve_wls(three, clocks="single")
    with pytest.raises(InsufficientSatellitesError):
        solve_wls(obs.iloc[:0])
    with pytest.raises(InsufficientSatellitesError):
        solve_wls(obs, sats=["G1", "G2"])


def test_bad_options_raise(clean):
    obs, _ = clean
    with pytest.raises(ParameterError):
        solve_wls(obs, weights="magic")
    with pytest.raises(ParameterError):
        solve_wls(obs.drop(columns="sv_x_m"))
    with pytest.raises(ParameterError):
        solve_wls(obs, clocks="x")


def test_subset_initial_guess_and_weights(clean):
    obs, truth = clean
    sub = sorted(obs["sv"].unique())[::2]
    f = solve_wls(obs, sats=sub, initial_ecef=truth["rx"] + 100.0, weights="cn0_el")
    assert np.linalg.norm(f[POS].to_numpy() - truth["rx"], axis=1).max() < 1e-3
    assert (f["n_sats"] < obs.groupby("gps_time_ns").size().to_numpy()).all()
    assert f["n_iter"].max() <= 4          # close start converges fast
    m = session_mean(f)
    assert np.linalg.norm([m["x_ecef_m"] - truth["rx"][0], m["y_ecef_m"] - truth["rx"][1],
                           m["z_ecef_m"] - truth["rx"][2]]) < 1e-3


def test_primary_signal_keeps_l1_over_l5():
    obs, _ = make_session(n_epochs=2, n_per_const=20, consts=("G",))
    l5 = obs.assign(signal="L5", carrier_hz=1176.45e6, pseudorange_m=obs["pseudorange_m"] + 7.0)
    both = pd.concat([obs, l5], ignore_index=True)
    m = primary_signals(both)
    assert (both.loc[m, "signal"] == "L1").all() and m.sum() == len(obs)
    f = solve_wls(both, signals="all", clocks="signal")     # separate L1/L5 clocks absorb the 7 m
    assert np.allclose(f["clock_G_L5_m"] - f["clock_G_L1_m"], 7.0, atol=1e-3)


def test_velocity_and_clock_drift_round_trip(clean):
    obs, truth = clean
    rx = truth["rx"]
    v_true, d_true = np.array([0.3, -0.2, 0.1]), 123.4
    S, V = obs[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy(), obs[["sv_vx_mps", "sv_vy_mps", "sv_vz_mps"]].to_numpy()
    u = (S - rx) / np.linalg.norm(S - rx, axis=1)[:, None]
    o = obs.assign(prr_mps=np.einsum("ij,ij->i", V - v_true, u) + d_true - 0.5, sv_clock_drift_mps=0.5)
    vel = solve_velocity(o, rx)
    assert np.allclose(vel[["vx_mps", "vy_mps", "vz_mps"]].to_numpy(), v_true, atol=1e-6)
    assert np.allclose(vel["clock_drift_mps"], d_true, atol=1e-6)


# --------------------------------------------------------------------------- GSDC 2023 (real phone)

GSDC = "gnss/google_decimeter_2023/2023-09-07-18-59-us-ca/pixel7pro"
_CONST = {1: "G", 3: "R", 4: "J", 5: "C", 6: "E"}


@pytest.fixture(scope="module")
def gsdc(shared_data):
    d = pd.read_csv(shared_data / GSDC / "device_gnss.csv")
    d = d[d["RawPseudorangeMeters"].notna()].reset_index(drop=True)
    obs = pd.DataFrame({
        "gps_time_ns": d["utcTimeMillis"].astype("int64") * 1_000_000,
        "sv": [_CONST[c] + str(s) for c, s in zip(d["ConstellationType"], d["Svid"])],
        "constellation": d["ConstellationType"].map(_CONST), "signal": d["SignalType"],
        "carrier_hz": d["CarrierFrequencyHz"], "pseudorange_m": d["RawPseudorangeMeters"],
        "pseudorange_sigma_m": d["RawPseudorangeUncertaintyMeters"],
        "sv_x_m": d["SvPositionXEcefMeters"], "sv_y_m": d["SvPositionYEcefMeters"],
        "sv_z_m": d["SvPositionZEcefMeters"],
        # Google: pr_corr = raw + SvClockBias - Isrb - iono - tropo, one clock.
        "sv_clock_m": d["SvClockBiasMeters"] - d["IsrbMeters"],
        "iono_m": d["IonosphericDelayMeters"], "tropo_m": d["TroposphericDelayMeters"],
        "el_deg": d["SvElevationDegrees"], "cn0_dbhz": d["Cn0DbHz"]})
    gw = d.groupby("utcTimeMillis")[["WlsPositionXEcefMeters", "WlsPositionYEcefMeters",
                                     "WlsPositionZEcefMeters"]].first().to_numpy()
    gt = pd.read_csv(shared_data / GSDC / "ground_truth.csv")
    from pyproj import Transformer
    t = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    truth = np.array(t.transform(gt["LongitudeDegrees"].to_numpy(), gt["LatitudeDegrees"].to_numpy(),
                                 gt["AltitudeMeters"].to_numpy())).T
    return obs, gw, truth


def _h_err(p, truth):
    lat, lon, _ = ecef_to_geodetic(*truth[0])
    la, lo = np.radians(lat), np.radians(lon)
    e_ = np.array([-np.sin(lo), np.cos(lo), 0])
    n_ = np.array([-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)])
    d = p - truth
    return np.hypot(d @ e_, d @ n_)


def test_gsdc_matches_google_wls_with_same_inputs(gsdc):
    obs, google, truth = gsdc
    f = solve_wls(obs, signals="all", clocks="single", weights="sigma")
    p = f[POS].to_numpy()
    assert np.linalg.norm(p - google, axis=1).max() <= 1.0     # measured: <= 0.18 m
    g_err = _h_err(google, truth)
    assert 2.4 < g_err.min() and g_err.max() < 4.85
    ours = _h_err(p, truth)
    assert g_err.min() - 0.1 <= ours.min() and ours.max() <= g_err.max() + 0.1


def test_gsdc_default_per_constellation_clocks(gsdc):
    obs, google, truth = gsdc
    f = solve_wls(obs)                # primary signal, one clock per constellation
    assert (f["status"] == "ok").all()
    assert _h_err(f[POS].to_numpy(), truth).max() < 5.0      # measured 1.6-3.5 m
    assert {"clock_G_m", "clock_R_m", "clock_E_m"} <= set(f.columns)


# --------------------------------------------------------------------------- vectorised vs per-row references

def _primary_signals_per_row(obs):
    """The former per-row implementation of primary_signals (reference)."""
    if "signal" not in obs.columns:
        return np.ones(len(obs), bool)
    f = obs["carrier_hz"].to_numpy(np.float64) if "carrier_hz" in obs.columns else np.zeros(len(obs))
    key = pd.DataFrame({"sv": obs["sv"].to_numpy(), "signal": obs["signal"].astype(str).to_numpy(), "f": f})
    g = key.groupby(["sv", "signal"], sort=False).agg(n=("f", "size"), f=("f", "max")).reset_index()
    g = g.sort_values(["sv", "n", "f"], ascending=[True, False, False]).drop_duplicates("sv")
    keep = set(zip(g["sv"], g["signal"]))
    return np.fromiter(((s, t) in keep for s, t in zip(key["sv"], key["signal"])), bool, len(key))


def _velocity_per_epoch(obs, receiver):
    """The former per-epoch loop of solve_velocity (reference): (v (E, 4), residuals (N,))."""
    from gisvis.gnss.wls import line_of_sight

    obs = obs.reset_index(drop=True)
    u = line_of_sight(obs, receiver)
    vs = obs[["sv_vx_mps", "sv_vy_mps", "sv_vz_mps"]].to_numpy(np.float64)
    y = obs["prr_mps"].to_numpy(np.float64) + np.nan_to_num(obs["sv_clock_drift_mps"].to_numpy(np.float64)) \
        - np.einsum("ij,ij->i", vs, u)
    w = 1 / obs["prr_sigma_mps"].to_numpy(np.float64) ** 2
    use = np.isfinite(y) & np.isfinite(u).all(axis=1) & np.isfinite(w) & (w > 0) & primary_signals(obs)
    t = obs["gps_time_ns"].to_numpy(np.int64)
    epochs = np.unique(t)
    v = np.full((len(epochs), 4), np.nan)
    res = np.full(len(obs), np.nan)
    for e, te in enumerate(epochs):
        rows = np.flatnonzero(use & (t == te))
        if len(rows) < 4:
            continue
        H = np.column_stack([-u[rows], np.ones(len(rows))])
        Hw = H * w[rows, None]
        v[e] = np.linalg.solve(Hw.T @ H, Hw.T @ y[rows])
        res[rows] = y[rows] - H @ v[e]
    return v, res


@pytest.fixture(scope="module")
def simulated_table(sample_dir):
    """A simulator session (multi-signal phone log) through compute_observables."""
    from gisvis.gnss.observables import compute_observables

    d = sample_dir / "sessions" / "high_rise"
    t = compute_observables(d / "gnss_log.txt.gz", nav=d / "nav.rnx.gz").table
    return t[t["eph_ok"].to_numpy(bool)].reset_index(drop=True)


def test_primary_signals_equals_per_row_reference(simulated_table):
    obs = simulated_table
    assert obs.groupby("sv")["signal"].nunique().max() >= 2           # really multi-signal
    assert np.array_equal(primary_signals(obs), _primary_signals_per_row(obs))
    # ties (same row count): highest frequency first, then the first seen; NaN frequency last
    rng = np.random.default_rng(7)
    for _ in range(200):
        n = int(rng.integers(0, 40))
        d = pd.DataFrame({"sv": rng.choice(np.array(["G1", "G2", "E5", "R3", None], dtype=object), n),
                          "signal": rng.choice(np.array(["L1", "L5", "E1", None], dtype=object), n),
                          "carrier_hz": rng.choice([1575.42e6, 1176.45e6, np.nan], n)})
        for dd in (d, d.drop(columns="carrier_hz")):
            assert np.array_equal(primary_signals(dd), _primary_signals_per_row(dd))


def test_batched_velocity_equals_per_epoch_loop_bitwise(simulated_table):
    obs = simulated_table
    f = solve_wls(obs)
    vel, res = solve_velocity(obs, f, residuals=True)
    v_ref, r_ref = _velocity_per_epoch(obs, f)
    assert np.array_equal(vel[["vx_mps", "vy_mps", "vz_mps", "clock_drift_mps"]].to_numpy(), v_ref, equal_nan=True)
    assert np.array_equal(res.to_numpy(), r_ref, equal_nan=True)


def test_sparse_kernel_equals_per_epoch_numpy_on_the_simulated_session(simulated_table):
    obs = simulated_table
    f = solve_wls(obs, sagnac=False)
    use = primary_signals(obs)
    o = obs[use]
    for i, (t, e) in enumerate(o.groupby("gps_time_ns")):
        if i % 25:
            continue
        pr = e["pseudorange_m"] + e["sv_clock_m"] - e["iono_m"].fillna(0) - e["tropo_m"].fillna(0)
        g = pd.factorize(e["constellation"], sort=True)[0]
        r = wls_epoch(e[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy(), pr.to_numpy(),
                      1 / e["pseudorange_sigma_m"].to_numpy() ** 2, g, sagnac=False)
        row = f[f["gps_time_ns"] == t].iloc[0]
        assert np.abs(r["x_ecef_m"] - row[POS].to_numpy(float)).max() < 1e-6
        assert np.allclose(r["dop"], row[["gdop", "pdop", "hdop", "vdop"]].to_numpy(float), rtol=1e-9)
        assert row["status"] == "ok" and row["n_sats"] == len(e)


def test_serial_and_parallel_kernels_agree_bitwise(simulated_table):
    """solve_wls picks the one-thread kernel for short sessions: same numbers as the parallel one."""
    from gisvis.gnss import _wls_kernels as K
    from gisvis.gnss import wls as W

    obs = simulated_table
    pr = W.corrected_pseudorange(obs)
    S = obs[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()
    w = 1 / obs["pseudorange_sigma_m"].to_numpy() ** 2
    names, grp = W._groups(obs, "constellation")
    use = np.isfinite(pr) & np.isfinite(S).all(axis=1) & primary_signals(obs)
    order, epochs, offsets = W._pack(obs, use)
    args = (offsets, np.ascontiguousarray(S[order]), pr[order], w[order], grp[order], len(names),
            np.zeros((len(epochs), 3)), True, 20, 1e-4)
    for a, b in zip(K.wls_batch(*args), K.wls_batch_serial(*args)):
        assert np.array_equal(a, b, equal_nan=True)


# --------------------------------------------------------------------------- held inter-system biases

def _truth_isb(truth, ref="G"):
    return {c: b - truth["clocks"][ref] for c, b in truth["clocks"].items()}


def test_estimate_isb_recovers_truth(clean):
    obs, truth = clean
    f = solve_wls(obs)
    isb = estimate_isb(f)
    assert isb.ref == "G" and set(isb) == set(truth["clocks"])
    for c, v in _truth_isb(truth).items():
        assert abs(isb[c] - v) < 1e-3
        assert isb.n_epochs[c] == 4
    # explicit reference; without GPS the most common group is the reference
    assert abs(estimate_isb(f, ref="E")["G"] - (truth["clocks"]["G"] - truth["clocks"]["E"])) < 1e-3
    f_nog = solve_wls(obs, sats=[s for s in obs["sv"].unique() if not s.startswith("G")])
    assert estimate_isb(f_nog).ref in {"R", "E", "C", "J"}
    with pytest.raises(ParameterError):
        estimate_isb(f, ref="X")


def test_held_isb_five_satellites_three_constellations(clean):
    """5 satellites over 3 constellations: 3 + 3 clocks = 6 unknowns > 5 rows, so the
    per-constellation solution cannot solve; with the ISBs held (4 unknowns) it recovers
    the receiver to < 1 mm."""
    obs, truth = clean
    t0 = obs["gps_time_ns"].min()
    e0 = obs[obs["gps_time_ns"] == t0]
    sats = []
    for c, n in (("G", 2), ("E", 2), ("C", 1)):
        sats += e0.loc[e0["constellation"] == c].sort_values("el_deg", ascending=False)["sv"].head(n).tolist()
    assert len(sats) == 5
    with pytest.raises(InsufficientSatellitesError):
        solve_wls(obs, sats=sats)
    f = solve_wls(obs, sats=sats, isb_m=_truth_isb(truth))
    ok = f["status"] == "ok"
    assert ok.any() and (f.loc[ok, "n_sats"] == 5).all()
    err = np.linalg.norm(f.loc[ok, POS].to_numpy() - truth["rx"], axis=1)
    assert err.max() < 1e-3
    for c in ("G", "E", "C"):       # common clock + ISB = each constellation's clock
        assert np.allclose(f.loc[ok, f"clock_{c}_m"], truth["clocks"][c], atol=1e-3)
    assert f.attrs["clock_model"] == "held-isb" and f.attrs["n_sats_no_isb"] == 0


def test_held_isb_equals_full_solution(clean):
    obs, truth = clean
    full = solve_wls(obs, tol_m=1e-9, max_gdop=None)
    held = solve_wls(obs, isb_m=_truth_isb(truth), tol_m=1e-9)
    assert np.abs(held[POS].to_numpy() - full[POS].to_numpy()).max() < 1e-5  # float64 floor at 6e6 m
    for c in truth["clocks"]:
        assert np.allclose(held[f"clock_{c}_m"], full[f"clock_{c}_m"], atol=1e-5)
    # estimated ISBs held: the same solution as well
    held2 = solve_wls(obs, isb_m=estimate_isb(solve_wls(obs)), tol_m=1e-9)
    assert np.abs(held2[POS].to_numpy() - full[POS].to_numpy()).max() < 1e-5
    assert (held["gdop"] < full["gdop"]).all()  # fewer unknowns


def test_held_isb_drops_groups_without_bias(clean):
    obs, truth = clean
    isb = {k: v for k, v in _truth_isb(truth).items() if k != "J"}
    f = solve_wls(obs, isb_m=isb)
    n_j = obs.loc[obs["constellation"] == "J", "sv"].nunique()
    assert f.attrs["n_sats_no_isb"] == n_j and f.attrs["groups_no_isb"] == ["J"]
    assert "clock_J_m" not in f.columns
    full = solve_wls(obs)
    assert (f["n_sats"] == full["n_sats"] - obs[obs["constellation"] == "J"].groupby("gps_time_ns")["sv"]
            .nunique().reindex(full["gps_time_ns"]).fillna(0).to_numpy()).all()
    assert np.linalg.norm(f[POS].to_numpy() - truth["rx"], axis=1).max() < 1e-3
    with pytest.raises(ParameterError):
        solve_wls(obs, isb_m={"G": np.nan})
    with pytest.raises(ParameterError):
        solve_wls(obs, isb_m={"G": 0.0}, clocks="single")


def test_held_isb_signal_groups_fall_back_to_constellation(clean):
    obs, truth = clean
    f = solve_wls(obs, clocks="signal", isb_m=_truth_isb(truth))
    assert np.linalg.norm(f[POS].to_numpy() - truth["rx"], axis=1).max() < 1e-3
    assert "clock_G_L1_m" in f.columns


def test_outlier_flags_and_session_mean(clean):
    obs, truth = clean
    f = solve_wls(obs)
    assert not f["outlier"].any() and f.attrs["n_outliers"] == 0
    assert np.all(f["offset_m"] < 1e-3)
    # a reference 2 km away flags every epoch; GDOP threshold below the real GDOP too
    far = truth["rx"] + np.array([2000.0, 0, 0])
    g = solve_wls(obs, reference_ecef=far)
    assert g["outlier"].all() and np.allclose(g["offset_m"], 2000.0, atol=1e-2)
    with pytest.raises(InsufficientSatellitesError):
        session_mean(g)
    h = solve_wls(obs, max_gdop=float(f["gdop"].median()))
    n_bad = int((f["gdop"] > f["gdop"].median()).sum())
    assert h.attrs["n_outliers"] == n_bad
    # a corrupted epoch (1,000 km blunder) is left out of the session mean
    k = f.copy()
    k.loc[0, "x_ecef_m"] += 1e6
    k.loc[0, "outlier"] = True
    m = session_mean(k)
    assert m["n_epochs"] == 3 and m["n_outliers"] == 1
    assert abs(m["x_ecef_m"] - truth["rx"][0]) < 1e-3
    # not-converged epochs are flagged
    nc = solve_wls(obs, max_iter=1)
    assert nc["outlier"].to_numpy().tolist() == (nc["status"] != "ok").tolist()
    with pytest.raises(ParameterError):
        solve_wls(obs, max_gdop=-1)


def test_elevation_mask_equals_dropping_the_low_rows_first(simulated_table):
    # issue #17: the WLS-all elevation mask is the same as solving without the rows below it
    obs = simulated_table
    el = obs["el_deg"].to_numpy(float)
    assert (el < 25).any() and (el >= 25).any()
    masked = solve_wls(obs, mask_deg=25.0)
    pre = solve_wls(obs[el >= 25].reset_index(drop=True))
    m = masked.set_index("gps_time_ns")
    p = pre.set_index("gps_time_ns")
    common = p.index[np.isfinite(p["x_ecef_m"].to_numpy())]
    assert len(common) > 0.5 * len(m)
    cols = ["x_ecef_m", "y_ecef_m", "z_ecef_m", "n_sats"]
    np.testing.assert_allclose(m.loc[common, cols].to_numpy(float), p.loc[common, cols].to_numpy(float),
                               rtol=0, atol=1e-6)
    assert masked.attrs["n_rows_masked"] > 0 and masked.attrs["mask_deg"] == 25.0
    # no mask: every row above the horizon is used (as before the mask existed)
    assert solve_wls(obs).attrs["n_rows_masked"] == int((el < 0).sum())
    with pytest.raises(ParameterError):
        solve_wls(obs, mask_deg=float("nan"))
