"""Grid shadow matching: analytic canyon scene, brute-force reference scorer, bad input."""

import math

import numpy as np
import pandas as pd
import pytest

from gisvis.shadow import match as S
from gisvis.horizon.candidates import candidate_horizons, horizon_azimuth
from gisvis.errors import (ClippedWarning, CoverageError, InsufficientSatellitesError,
                           ParameterError)
from gisvis.horizon import compute_horizon
from gisvis.horizon.candidates import HorizonGrid

from canyon_scene import (BOXES, EYE_M, RES, SIZE, X0, Y0, analytic_horizon, canyon_dsm,  # noqa: F401
                          flat_dsm, in_box, synthetic_session)


@pytest.fixture(scope="module")
def dsm():
    return canyon_dsm()


# A node-aligned truth in the street: cell centres are at .25/.75 local.
TRUTH = (X0 + 85.25, Y0 + 102.25)


def test_analytic_scene_horizon_matches_engine(dsm):
    # The engine and the slab formula agree on this scene, so the slab formula
    # is a valid independent truth for the observations below.
    m = compute_horizon(dsm, *TRUTH)
    ana = analytic_horizon(*TRUTH, m.az_deg)
    hit = np.isfinite(ana)
    assert hit.sum() > 200
    np.testing.assert_allclose(m.el_deg[hit], ana[hit], atol=1e-9)


def test_noise_free_canyon_finds_truth_within_one_spacing(dsm):
    obs = synthetic_session(*TRUTH)
    res = S.shadow_match(obs, dsm, (TRUTH[0] + 7.0, TRUTH[1] - 4.0), mask_deg=10.0,
                         obs_north="grid")
    assert math.hypot(res.x - TRUTH[0], res.y - TRUTH[1]) <= 1.0
    c = int(np.argmin(np.abs(res.xs - TRUTH[0])))
    r = int(np.argmin(np.abs(res.ys - TRUTH[1])))
    assert abs(res.xs[c] - TRUTH[0]) < 1e-9 and abs(res.ys[r] - TRUTH[1]) < 1e-9
    assert res.best[r, c]  # the truth node holds the maximum score
    assert res.score[r, c] == pytest.approx(np.nanmax(res.score))
    assert res.params["n_candidates"] == int(res.valid.sum())
    # A canyon carries position information: no flat-surface fallback.
    assert not res.fallback and res.fallback_reason == "" and not res.params["fallback"]
    assert res.flatness["contrast_per_epoch"] >= 1.0 and res.flatness["share_best"] < 0.5


def test_noise_free_binary_probabilities_give_perfect_score_at_truth(dsm):
    obs = synthetic_session(*TRUTH, n_epochs=5)
    hg, cand = candidate_horizons(dsm, TRUTH[0], TRUTH[1], half_width_m=5.0)
    se = S.score_grid(hg, obs["az_deg"], obs["el_deg"], p_los=obs["los"].astype(float),
                      epoch_index=obs["gps_time_ns"] // 1_000_000_000, nodes=cand, mask_deg=10)
    tot = se.sum(axis=0)
    assert tot[5, 5] == len(obs) == np.nanmax(tot)  # every satellite agrees at the truth
    assert (tot < len(obs)).sum() > 0.8 * np.isfinite(tot).sum()


def _random_hgrid(rng, ny=7, nx=9, n_az=72):
    el = rng.uniform(-5, 70, (ny, nx, n_az))
    el[rng.uniform(size=el.shape) < 0.03] = np.nan
    valid = rng.uniform(size=(ny, nx)) > 0.2
    return HorizonGrid(xs=np.arange(nx) * 1.0, ys=-np.arange(ny) * 1.0,
                       az_deg=np.arange(n_az) * 360.0 / n_az, el_deg=el,
                       dist_m=np.ones_like(el), edge=np.zeros(el.shape, bool),
                       z_m=np.zeros((ny, nx)), valid=valid, params={})


@pytest.mark.parametrize("soft_deg", [0.0, 1.5])
def test_numba_scorer_equals_numpy_reference(soft_deg):
    rng = np.random.default_rng(7)
    hg = _random_hgrid(rng)
    m, ne = 400, 13
    az = rng.uniform(-360, 720, m)
    az[:5] = [0.0, 355.0, 360.0, 5.0, 72.5]  # samples, wrap-around
    el = rng.uniform(0, 90, m)
    p = rng.uniform(0, 1, m)
    ep = rng.integers(0, ne, m)
    got = S.score_grid(hg, az, el, p_los=p, epoch_index=ep, n_epochs=ne, mask_deg=-90,
                       soft_deg=soft_deg)
    ref = S.score_reference(hg, az, el, p, ep, ne, soft_deg=soft_deg)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-9, equal_nan=True)
    assert np.isnan(got[:, ~hg.valid]).all()


def test_p_los_logistic_values():
    p = S.p_los_from_cn0([35.0, 38.0, 32.0], cn0_mid_dbhz=35, cn0_scale_db=3)
    np.testing.assert_allclose(p, [0.5, 1 / (1 + math.exp(-1)), 1 / (1 + math.exp(1))])


def test_building_nodes_are_not_candidates(dsm):
    hg, cand = candidate_horizons(dsm, *TRUTH, half_width_m=30.0)
    xx, yy = np.meshgrid(hg.xs, hg.ys)
    inside = in_box(xx, yy, margin=-1.0)     # clearly inside a box
    outside = ~in_box(xx, yy, margin=1.0)    # clearly on open ground
    assert inside.any() and outside.any()
    assert not cand[inside].any()
    assert cand[outside].all()
    # A DTM (flat ground at 0) gives the same decision.
    z, g = dsm
    _, cand2 = candidate_horizons(dsm, *TRUTH, half_width_m=30.0, dtm=(np.zeros_like(z), g))
    assert not cand2[inside].any() and cand2[outside].all()


def test_grid_partly_outside_is_clipped_with_warning(dsm):
    x, y = X0 + 10.25, Y0 + 190.25  # 10 m from the west and north edges
    with pytest.warns(ClippedWarning):
        hg, cand = candidate_horizons(dsm, x, y, half_width_m=20.0)
    # Expected: the requested nodes x + k, y + k (|k| <= 20) that fall inside the DSM.
    ks = np.arange(-20, 21)
    np.testing.assert_allclose(hg.xs, (x + ks)[(x + ks > X0) & (x + ks < X0 + SIZE)])
    np.testing.assert_allclose(hg.ys, (y - ks)[(y - ks > Y0) & (y - ks < Y0 + SIZE)])
    # Horizons equal the single-station engine at a node.
    r, c = 3, 4
    m = compute_horizon(dsm, hg.xs[c], hg.ys[r])
    np.testing.assert_allclose(hg.el_deg[r, c], m.el_deg, atol=1e-9)


def test_centre_outside_dsm_but_grid_overlapping_is_clipped(dsm):
    x, y = X0 - 5.25, Y0 + 50.25
    with pytest.warns(ClippedWarning):
        hg, _ = candidate_horizons(dsm, x, y, half_width_m=10.0)
    ks = np.arange(-10, 11)
    np.testing.assert_allclose(hg.xs, (x + ks)[x + ks > X0])
    np.testing.assert_allclose(hg.ys, y - ks)


def test_grid_entirely_outside_raises_coverage_error(dsm):
    obs = synthetic_session(*TRUTH, n_epochs=2)
    with pytest.raises(CoverageError):
        S.shadow_match(obs, dsm, (X0 - 100.0, Y0 + 50.0), half_width_m=30.0)


def test_no_satellite_above_mask_raises(dsm):
    obs = synthetic_session(*TRUTH, n_epochs=2)
    with pytest.raises(InsufficientSatellitesError):
        S.shadow_match(obs, dsm, TRUTH, mask_deg=85.0)


def test_zero_length_session_raises_parameter_error(dsm):
    obs = synthetic_session(*TRUTH, n_epochs=2).iloc[:0]
    with pytest.raises(ParameterError, match="zero-length"):
        S.shadow_match(obs, dsm, TRUTH)


def test_bad_options_raise_parameter_error(dsm):
    obs = synthetic_session(*TRUTH, n_epochs=2)
    with pytest.raises(ParameterError):
        S.shadow_match(obs, dsm, TRUTH, estimator="median")
    with pytest.raises(ParameterError):
        S.shadow_match(obs, dsm, TRUTH, spacing_m=0.7)
    with pytest.raises(ParameterError):
        S.shadow_match(obs, dsm, TRUTH, covariance=[[1, 2], [2, 1]])
    with pytest.raises(ParameterError):
        S.shadow_match(obs.drop(columns="cn0_dbhz"), dsm, TRUTH)


def test_geotiff_score_surface_georeferenced(dsm, tmp_path):
    import rasterio

    obs = synthetic_session(*TRUTH, n_epochs=4)
    res = S.shadow_match(obs, dsm, TRUTH, half_width_m=10.0, spacing_m=1.0, mask_deg=10,
                         per_epoch=True, obs_north="grid")
    p = res.write_geotiff(tmp_path / "score.tif")
    with rasterio.open(p) as src:
        assert src.crs.to_epsg() == 28992
        a = src.read(1, masked=True)
        rows, cols = np.meshgrid(np.arange(src.height), np.arange(src.width), indexing="ij")
        xc, yc = rasterio.transform.xy(src.transform, rows.ravel(), cols.ravel(), offset="center")
        xc = np.asarray(xc).reshape(rows.shape)
        yc = np.asarray(yc).reshape(rows.shape)
    np.testing.assert_allclose(xc[0], res.xs)
    np.testing.assert_allclose(yc[:, 0], res.ys)
    np.testing.assert_array_equal(a.mask, ~res.valid)
    np.testing.assert_allclose(a.filled(np.nan)[res.valid], res.score[res.valid], rtol=1e-6)
    with pytest.raises(Exception):  # never overwritten silently
        res.write_geotiff(tmp_path / "score.tif")
    pe = res.write_geotiff(tmp_path / "epochs.tif", per_epoch=True)
    with rasterio.open(pe) as src:
        bands = src.read(masked=True).filled(np.nan)
    assert bands.shape[0] == len(res.epochs)
    np.testing.assert_allclose(np.nansum(bands, axis=0)[res.valid], res.score[res.valid],
                               rtol=1e-5)


def test_to_geodataframe_nodes_and_best(dsm):
    obs = synthetic_session(*TRUTH, n_epochs=3)
    res = S.shadow_match(obs, dsm, TRUTH, half_width_m=5.0, mask_deg=10, obs_north="grid")
    gdf = res.to_geodataframe()
    assert len(gdf) == res.valid.sum()
    assert gdf["best"].sum() == res.n_best
    b = gdf[gdf["best"]]
    assert b["x_m"].mean() == pytest.approx(res.x) and b["y_m"].mean() == pytest.approx(res.y)


def test_max_mean_and_weighted_estimators_by_hand():
    xs, ys = np.array([0.0, 1.0, 2.0]), np.array([1.0, 0.0])
    score = np.array([[5.0, 7.0, 7.0], [1.0, 2.0, 6.0]])
    cand = np.ones((2, 3), bool)
    x, y, cov, best, w = S._estimate(score, xs, ys, cand, "max-mean", None, None, 1)
    assert (x, y) == (1.5, 1.0) and best.sum() == 2
    np.testing.assert_allclose(cov, [[0.25, 0], [0, 0]])
    x, y, cov, best, w = S._estimate(score, xs, ys, cand, "weighted", None, 2.0, 1)
    ww = np.exp((score - 7.0) / 2.0)
    ww /= ww.sum()
    xx, yy = np.meshgrid(xs, ys)
    assert x == pytest.approx((ww * xx).sum()) and y == pytest.approx((ww * yy).sum())
    x, y, *_ = S._estimate(score, xs, ys, cand, "weighted", 3, 1e-6, 1)
    assert (x, y) == (pytest.approx(1.5), pytest.approx(1.0))


def test_covariance_restricts_candidates_to_ellipse(dsm):
    obs = synthetic_session(*TRUTH, n_epochs=2)
    C = np.array([[9.0, 3.0], [3.0, 4.0]])
    res = S.shadow_match(obs, dsm, TRUTH, half_width_m=15.0, covariance=C, sigma_k=2.0,
                         mask_deg=10)
    xx, yy = np.meshgrid(res.xs, res.ys)
    d = np.stack([xx - TRUTH[0], yy - TRUTH[1]], -1)
    m2 = np.einsum("...i,ij,...j->...", d, np.linalg.inv(C), d)
    assert not res.valid[m2 > 4.0 + 1e-9].any()
    assert res.valid.sum() > 10


def test_measurements_not_received_and_duplicate_signals():
    obs = pd.DataFrame({"gps_time_ns": [0, 0, 0, 1], "sv": ["G01", "G01", "G02", "G01"],
                        "az_deg": [10.0, 10.0, 20.0, 11.0], "el_deg": [40.0, 40.0, 50.0, 41.0],
                        "cn0_dbhz": [30.0, 41.0, np.nan, 35.0]})
    expected = pd.DataFrame({"gps_time_ns": [0, 1, 1, 5], "sv": ["G03", "G03", "G01", "G04"],
                             "az_deg": [30.0, 31.0, 11.0, 1.0], "el_deg": [60.0, 5.0, 41.0, 50]})
    m = S.measurement_arrays(obs, mask_deg=10.0, p_not_received=0.1, expected=expected)
    got = sorted(zip(m["epoch_index"], m["sv"], np.round(m["p_los"], 6)))
    p41 = round(1 / (1 + math.exp(-2.0)), 6)
    # G01 at epoch 0 keeps its strongest signal; G02 (NaN) and G03 are not received;
    # G03 at epoch 1 is below the mask; G04 lies outside the session's epochs.
    assert got == [(0, "G01", p41), (0, "G02", 0.1), (0, "G03", 0.1), (1, "G01", 0.5)]


def test_cli_missing_input_is_a_one_line_error(tmp_path):
    from click.testing import CliRunner

    from gisvis.cli.main import cli

    r = CliRunner().invoke(cli, ["shadow-match", str(tmp_path / "nolog.txt"), "--nav",
                                 str(tmp_path / "n.rnx"), "--dsm", str(tmp_path / "d.tif"),
                                 "-o", str(tmp_path / "o.tif")])
    assert r.exit_code == 1
    assert "Error:" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "o.tif").exists()


def test_true_azimuths_converted_with_meridian_convergence():
    from pyproj import CRS, Proj, Transformer

    crs = CRS("EPSG:5186")
    x, y = 358850.0, 177750.0
    lon, lat = Transformer.from_crs(crs, "EPSG:4326", always_xy=True).transform(x, y)
    conv = Proj(crs).get_factors(lon, lat).meridian_convergence
    got = horizon_azimuth([10.0, 200.0], "true", "grid", crs, x, y)
    np.testing.assert_allclose(got, np.array([10.0, 200.0]) - conv, atol=1e-9)
    assert abs(conv) > 0.5  # the campus is ~160 km east of the central meridian
    np.testing.assert_allclose(horizon_azimuth([10.0], "grid", "grid", crs, x, y), [10.0])
    with pytest.raises(ParameterError):
        horizon_azimuth([10.0], "magnetic", "grid", crs, x, y)


def test_true_azimuth_session_matches_grid_session(dsm):
    # The same sky given in true azimuths (grid + convergence) gives the same result.
    from gisvis.geo import meridian_convergence

    obs = synthetic_session(*TRUTH, n_epochs=6)
    conv = float(meridian_convergence(dsm[1].crs, [TRUTH[0]], [TRUTH[1]])[0])
    a = S.shadow_match(obs, dsm, TRUTH, half_width_m=6.0, mask_deg=10, obs_north="grid")
    b = S.shadow_match(obs.assign(az_deg=obs["az_deg"] + conv), dsm, TRUTH, half_width_m=6.0,
                       mask_deg=10, obs_north="true")
    np.testing.assert_allclose(a.score, b.score, atol=1e-6, equal_nan=True)


@pytest.fixture(scope="module")
def sim_session_dir(tmp_path_factory):
    sim = pytest.importorskip("gisvis.simulate")
    from gisvis.sample import campus_stations, sample_paths

    st = {s["station_id"]: s for s in campus_stations()}["HR1"]
    ses = sim.simulate_session(str(sample_paths()["dsm"]), (st["x_m"], st["y_m"]), seed=3,
                               duration_s=20.0)
    d = tmp_path_factory.mktemp("ses")
    paths = sim.write_session(ses, d)
    return paths, st


def test_cli_shadow_match_on_simulated_log(sim_session_dir, tmp_path):
    import rasterio
    from click.testing import CliRunner

    from gisvis.cli.main import cli
    from gisvis.sample import sample_paths

    paths, st = sim_session_dir
    out = tmp_path / "score.tif"
    x0, y0 = st["x_m"] + 3.0, st["y_m"] - 2.0
    args = ["shadow-match", str(paths["log"]), "--nav", str(paths["nav"]), "--dsm",
            str(sample_paths()["dsm"]), "--initial", f"{x0},{y0}", "--half-width-m", "8",
            "-o", str(out), "--quiet"]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output
    words = r.output.split()
    x, y = float(words[words.index("position") + 1]), float(words[words.index("position") + 2])
    # Independent check: the printed position is the mean of the max-score pixels of the file.
    with rasterio.open(out) as src:
        a = src.read(1, masked=True)
        rr, cc = np.nonzero(a.filled(-np.inf) >= a.max() - 1e-3)
        xs, ys = rasterio.transform.xy(src.transform, rr, cc, offset="center")
        assert src.crs.to_epsg() == 5186
    assert x == pytest.approx(np.mean(xs), abs=1e-3) and y == pytest.approx(np.mean(ys), abs=1e-3)
    assert abs(x - x0) <= 8 + 1e-6 and abs(y - y0) <= 8 + 1e-6
    r2 = CliRunner().invoke(cli, args)  # refuses to overwrite
    assert r2.exit_code == 1 and "exist" in r2.output.lower()
    bad = args[:args.index("--initial") + 1] + ["north"] + args[args.index("--initial") + 2:]
    bad[bad.index("-o") + 1] = str(tmp_path / "other.tif")
    r3 = CliRunner().invoke(cli, bad)
    assert r3.exit_code == 1 and "--initial" in r3.output


def test_hybrid_recomputes_mask_at_matched_position_and_selects(sim_session_dir):
    pytest.importorskip("gisvis.method.classify")
    from gisvis.gnss.geometry import add_el_az, add_sv_states, crs_to_ecef
    from gisvis.geo import meridian_convergence
    from gisvis.sample import sample_paths
    from gisvis.simulate import read_session

    paths, st = sim_session_dir
    ses = read_session(paths["log"].parent)
    dsm = str(sample_paths()["dsm"])
    x0, y0 = st["x_m"] + 2.0, st["y_m"] + 3.0
    rx = np.asarray(crs_to_ecef(x0, y0, 63.0, "EPSG:5186"), float).ravel()
    obs = add_el_az(add_sv_states(ses["log"].raw, ses["nav"], receiver_ecef=rx), rx)
    hy = S.hybrid_match(obs, dsm, (x0, y0), half_width_m=6.0)
    assert hy.skymask.observer[:2] == pytest.approx((hy.shadow.x, hy.shadow.y))
    assert hy.selected == hy.combined.loc[hy.combined["final"] == "selected", "sv"].tolist()
    # Prediction: true azimuths turned to grid ones, then the mask at the SM position.
    conv = float(meridian_convergence("EPSG:5186", [hy.shadow.x], [hy.shadow.y])[0])
    vis, _ = hy.skymask.is_visible(obs["az_deg"] - conv, obs["el_deg"])
    frac = pd.Series(vis, index=obs["sv"].astype(str)).groupby(level=0).mean()
    got = hy.predicted.set_index("sv")["sky_visible_frac"]
    np.testing.assert_allclose(got.loc[frac.index], frac.to_numpy())
    if hy.fixes is not None:
        assert hy.fixes["n_sats"].max() <= len(hy.selected)


def test_elevation_dependent_cn0_middle():
    obs = pd.DataFrame({"gps_time_ns": [0, 0], "sv": ["G01", "G02"], "az_deg": [0.0, 90.0],
                        "el_deg": [30.0, 90.0], "cn0_dbhz": [33.0, 43.0]})
    m = S.measurement_arrays(obs, mask_deg=10, cn0_mid_dbhz=33.0, cn0_scale_db=3.0,
                             cn0_mid_slope_db=20.0)
    # middle 33 dB-Hz at 30 deg and 33 + 20 * 0.5 = 43 dB-Hz at the zenith
    np.testing.assert_allclose(m["p_los"], [0.5, 0.5])


def test_epoch_positions_by_hand():
    xs, ys = np.array([0.0, 1.0]), np.array([1.0, 0.0])
    se = np.array([[[1.0, 3.0], [3.0, 0.0]], [[0.0, 0.0], [0.0, 2.0]]])
    valid = np.ones((2, 2), bool)
    r = S.ShadowMatchResult(xs=xs, ys=ys, score=se.sum(0), valid=valid, score_epochs=se,
                            epochs=np.arange(2), x=0.0, y=0.0, cov=np.zeros((2, 2)), n_best=1,
                            best=valid, weights=valid / 4.0, params={"spacing_m": 1.0})
    x, y, n = r.epoch_positions()
    np.testing.assert_allclose(x, [0.5, 1.0])
    np.testing.assert_allclose(y, [0.5, 0.0])
    np.testing.assert_array_equal(n, [2, 1])


# ---------------------------------------------------------------- flat surface (open sky)
def open_sky_session(*, n_epochs=10, n_sats=12, seed=5):
    """Every satellite received strongly (open sky, all LOS), elevations 20-85 deg."""
    rng = np.random.default_rng(seed)
    az = rng.uniform(0, 360, (n_epochs, n_sats))
    el = rng.uniform(20, 85, (n_epochs, n_sats))
    ep = np.repeat(np.arange(n_epochs)[:, None], n_sats, 1)
    sv = np.tile(np.array([f"G{i + 1:02d}" for i in range(n_sats)]), (n_epochs, 1))
    return pd.DataFrame({"gps_time_ns": ep.ravel() * 1_000_000_000, "sv": sv.ravel(),
                         "az_deg": az.ravel(), "el_deg": el.ravel(), "cn0_dbhz": 45.0})


# An initial position off the node lattice, so "exactly the initial position" is not a node.
OPEN_XY = (X0 + 100.1, Y0 + 99.6)


def test_open_field_flags_fallback_and_returns_initial_position_exactly():
    dsm = flat_dsm()
    obs = open_sky_session()
    res = S.shadow_match(obs, dsm, OPEN_XY, half_width_m=10.0, obs_north="grid")
    # Analytic: the horizon of flat ground lies below 0 deg everywhere, so every node
    # predicts every satellite (>= 20 deg) visible and all share one score.
    np.testing.assert_allclose(res.score[res.valid], len(obs) * S.p_los_from_cn0(45.0),
                               rtol=1e-12)
    assert res.flatness["share_best"] == 1.0 and res.flatness["contrast_per_epoch"] == 0.0
    assert res.fallback and "100 % of the candidates" in res.fallback_reason
    assert (res.x, res.y) == OPEN_XY  # exactly, not the nearest node
    assert res.params["fallback"] and res.params["fallback_reason"] == res.fallback_reason
    # The spread is that of the (indistinguishable) nodes about the initial position.
    xx, yy = np.meshgrid(res.xs, res.ys)
    dx, dy = xx[res.valid] - OPEN_XY[0], yy[res.valid] - OPEN_XY[1]
    np.testing.assert_allclose(np.diag(res.cov), [np.mean(dx * dx), np.mean(dy * dy)])
    # Without the fallback: the classic estimate, the mean of all (tied) nodes.
    raw = S.shadow_match(obs, dsm, OPEN_XY, half_width_m=10.0, obs_north="grid",
                         flat_fallback=False)
    assert not raw.fallback and raw.n_best == raw.valid.sum()
    assert raw.x == pytest.approx(xx[raw.valid].mean())
    assert raw.y == pytest.approx(yy[raw.valid].mean())
    assert (raw.x, raw.y) != OPEN_XY


def test_open_field_with_edge_building_drifts_without_fallback():
    # One low wall-like box just east of the +-15 m grid: nodes within a few metres
    # of it see low satellites blocked, which the open-sky observations
    # contradict, so the max-score nodes are the rest of the grid and their mean
    # drifts west although nothing locates the phone.
    box = (116.0, 140.0, 50.0, 150.0, 3.5)
    dsm = flat_dsm([box])
    obs = open_sky_session(n_epochs=10, n_sats=20)
    raw = S.shadow_match(obs, dsm, OPEN_XY, half_width_m=15.0, obs_north="grid",
                         flat_fallback=False)
    assert raw.x < OPEN_XY[0] - 1.0  # the drift the fallback exists for
    res = S.shadow_match(obs, dsm, OPEN_XY, half_width_m=15.0, obs_north="grid")
    assert res.fallback and (res.x, res.y) == OPEN_XY
    # Contrast criterion alone (share threshold out of reach): the median node is
    # one of the max-score ones, so the contrast is exactly 0.
    assert res.flatness["contrast_per_epoch"] == 0.0
    alone = S.shadow_match(obs, dsm, OPEN_XY, half_width_m=15.0, obs_north="grid",
                           flat_share=1.0)
    assert alone.fallback and "satellite/epoch" in alone.fallback_reason
    assert 0.5 <= alone.flatness["share_best"] < 1.0


def test_fallback_recorded_in_geotiff_tags(tmp_path):
    import json

    import rasterio

    res = S.shadow_match(open_sky_session(n_epochs=3), flat_dsm(), OPEN_XY, half_width_m=4.0,
                         obs_north="grid")
    with rasterio.open(res.write_geotiff(tmp_path / "flat.tif")) as src:
        tags = src.tags()
    assert json.loads(tags["fallback"]) == 1 and tags["fallback_reason"] == res.fallback_reason
    assert json.loads(tags["x_m"]) == OPEN_XY[0]


def test_hybrid_after_fallback_is_the_paper_selection_at_the_initial_position():
    sim = pytest.importorskip("gisvis.simulate")
    pytest.importorskip("gisvis.method.classify")
    from gisvis.method import classify as C
    from gisvis.gnss.geometry import add_el_az, add_sv_states, crs_to_ecef
    from gisvis.sample import campus_stations, sample_paths

    dsm = str(sample_paths()["dsm"])
    st = {s["station_id"]: s for s in campus_stations()}["OF1"]  # open field
    ses = sim.simulate_session(dsm, (st["x_m"], st["y_m"]), seed=2, duration_s=20.0)
    x0, y0 = st["x_m"] + 1.3, st["y_m"] - 0.7
    rx = np.asarray(crs_to_ecef(x0, y0, 63.0, "EPSG:5186"), float).ravel()
    obs = add_el_az(add_sv_states(ses.raw, ses.nav, receiver_ecef=rx), rx)
    hy = S.hybrid_match(obs, dsm, (x0, y0), half_width_m=6.0)
    assert hy.fallback and (hy.shadow.x, hy.shadow.y) == (x0, y0)
    assert hy.skymask.observer[:2] == pytest.approx((x0, y0), abs=1e-9)
    # Independent: the paper's method run by hand at the initial position (the settings of
    # gisvis position: lines of sight from the WLS-all fixes, sector sky mask).
    from gisvis.gnss.wls import solve_wls
    from gisvis.method.combine import combine_with_skymask
    from gisvis.method.predict import predict_from_skymask

    chars, series = C.signal_characteristics(obs, return_series=True, receiver=solve_wls(obs))
    mask = compute_horizon(dsm, x0, y0, mode="sector")
    az = horizon_azimuth(obs["az_deg"].to_numpy(float), "true", "grid", mask.crs, x0, y0)
    comb = combine_with_skymask(C.classify_signals(chars), predict_from_skymask(obs.assign(az_deg=az), mask),
                                prc_series=series)
    assert hy.selected == comb.loc[comb["final"] == "selected", "sv"].tolist()


@pytest.mark.parametrize("kw", [dict(flat_share=0.0), dict(flat_share=1.5),
                                dict(flat_share=float("nan")), dict(flat_contrast=-1.0),
                                dict(flat_fallback="yes"), dict(flat_contrast="x")])
def test_bad_flat_options_raise_parameter_error(kw):
    with pytest.raises(ParameterError):
        S.shadow_match(open_sky_session(n_epochs=2), flat_dsm(), OPEN_XY, half_width_m=2.0,
                       obs_north="grid", **kw)


def test_non_finite_initial_position_raises():
    with pytest.raises(ParameterError):
        S.shadow_match(open_sky_session(n_epochs=2), flat_dsm(), (float("nan"), Y0 + 100.0),
                       half_width_m=2.0, obs_north="grid")


def test_cli_flat_fallback_on_the_open_field_session(tmp_path):
    """Open sky: the CLI returns the initial position and says so; --no-flat-fallback gives the
    classic mean of the max-score pixels of the written surface instead."""
    import rasterio
    from click.testing import CliRunner

    from gisvis.cli.main import cli
    from gisvis.sample import campus_stations, sample_paths

    ses = sample_paths()["dsm"].parent / "sessions" / "open_field"
    if not (ses / "gnss_log.txt.gz").exists():
        pytest.skip("sample sessions not built")
    st = {s["station_id"]: s for s in campus_stations()}["OF1"]
    x0, y0 = st["x_m"] + 0.4, st["y_m"] - 0.3  # off the candidate lattice
    base = ["shadow-match", str(ses / "gnss_log.txt.gz"), "--nav", str(ses / "nav.rnx.gz"),
            "--dsm", str(sample_paths()["dsm"]), "--initial", f"{x0},{y0}", "--half-width-m", "10"]

    def pos(out):
        words = out.split()
        return float(words[words.index("position") + 1]), float(words[words.index("position") + 2])

    r = CliRunner().invoke(cli, base + ["-o", str(tmp_path / "a.tif")])
    assert r.exit_code == 0, r.output
    assert "fallback: flat score surface" in r.output
    assert pos(r.output) == pytest.approx((x0, y0), abs=1e-3)
    r = CliRunner().invoke(cli, base + ["--no-flat-fallback", "-o", str(tmp_path / "b.tif")])
    assert r.exit_code == 0, r.output
    assert "fallback" not in r.output
    with rasterio.open(tmp_path / "b.tif") as src:
        a = src.read(1, masked=True)
        rr, cc = np.nonzero(a.filled(-np.inf) >= a.max() - 1e-3)
        xs, ys = rasterio.transform.xy(src.transform, rr, cc, offset="center")
    assert pos(r.output) == pytest.approx((np.mean(xs), np.mean(ys)), abs=1e-3)
