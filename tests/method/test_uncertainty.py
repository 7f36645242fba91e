"""Uncertainty-aware sky masks on the analytic box scene (see test_shadow)."""

import math

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import CoverageError, ParameterError
from gisvis.horizon import compute_horizon
from gisvis.method.uncertainty import (combine_with_uncertainty, predict_with_uncertainty,
                                uncertain_skymask)
from canyon_scene import X0, Y0, canyon_dsm, in_box

CENTRE = (X0 + 85.0, Y0 + 102.5)  # mid-street


@pytest.fixture(scope="module")
def dsm():
    return canyon_dsm()


@pytest.fixture(scope="module")
def umask(dsm):
    return uncertain_skymask(dsm, *CENTRE, radius_m=5.0, spacing_m=0.5)


def _random_in_ellipse(rng, C, k, n):
    L = np.linalg.cholesky(np.asarray(C) * k * k)
    out = []
    while len(out) < n:
        d = rng.uniform(-1, 1, 2)
        if d @ d <= 1:
            out.append(L @ d)
    return np.array(out)


def test_bands_contain_true_mask_for_positions_in_radius(dsm, umask):
    rng = np.random.default_rng(3)
    n_checked = 0
    for _ in range(40):
        r, a = 5.0 * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
        x, y = CENTRE[0] + r * math.cos(a), CENTRE[1] + r * math.sin(a)
        if in_box(x, y, margin=0.5):
            continue
        true = compute_horizon(dsm, x, y).el_deg  # brute force at the exact position
        assert np.all(umask.outer.el_deg <= true + 1e-9)
        assert np.all(true <= umask.inner.el_deg + 1e-9)
        n_checked += 1
    assert n_checked > 20
    assert np.nanmax(umask.band_deg) > 5  # the region really is uncertain somewhere


def test_bands_contain_true_mask_for_positions_in_ellipse(dsm):
    C = np.array([[6.0, 2.0], [2.0, 2.0]])
    um = uncertain_skymask(dsm, *CENTRE, covariance=C, k_sigma=2.0, spacing_m=0.5)
    rng = np.random.default_rng(4)
    for d in _random_in_ellipse(rng, C, 2.0, 15):
        x, y = CENTRE[0] + d[0], CENTRE[1] + d[1]
        true = compute_horizon(dsm, x, y).el_deg
        assert np.all(um.outer.el_deg <= true + 1e-9)
        assert np.all(true <= um.inner.el_deg + 1e-9)


def test_inner_outer_are_max_min_of_node_horizons(dsm):
    um = uncertain_skymask(dsm, *CENTRE, radius_m=2.0, spacing_m=1.0, pad_m=0.0)
    # Nodes: cell centres at whole-metre offsets from the snapped centre, within 2 m.
    ks = np.arange(-4, 5)
    xx, yy = np.meshgrid(CENTRE[0] + 0.25 + ks, CENTRE[1] - 0.25 + ks)
    near = np.hypot(xx - CENTRE[0], yy - CENTRE[1]) <= 2.0
    want = sorted(zip(np.round(xx[near], 6), np.round(yy[near], 6)))
    assert sorted(map(tuple, np.round(um.nodes_xy, 6))) == want
    els = np.array([compute_horizon(dsm, x, y).el_deg for x, y in um.nodes_xy])
    np.testing.assert_allclose(um.inner.el_deg, els.max(axis=0), atol=1e-9)
    np.testing.assert_allclose(um.outer.el_deg, els.min(axis=0), atol=1e-9)
    np.testing.assert_allclose(um.percentiles[50.0], np.median(els, axis=0), atol=1e-9)


def test_zero_radius_without_pad_is_the_single_station_mask(dsm):
    um = uncertain_skymask(dsm, *CENTRE, radius_m=0.0, pad_m=0.0)
    m = compute_horizon(dsm, *um.nodes_xy[0])
    assert len(um.nodes_xy) == 1
    np.testing.assert_allclose(um.inner.el_deg, m.el_deg, atol=1e-9)
    np.testing.assert_allclose(um.outer.el_deg, m.el_deg, atol=1e-9)
    # Obstruction points rebuilt from distance and azimuth match the engine's.
    ok = np.isfinite(m.x_m)
    np.testing.assert_allclose(um.inner.x_m[ok], m.x_m[ok], atol=1e-6)
    np.testing.assert_allclose(um.inner.y_m[ok], m.y_m[ok], atol=1e-6)


def test_building_nodes_excluded(dsm):
    um = uncertain_skymask(dsm, X0 + 85.0, Y0 + 100.0, radius_m=15.0, spacing_m=1.0)
    assert not in_box(um.nodes_xy[:, 0], um.nodes_xy[:, 1], margin=-1.0).any()


def test_classify_against_masks(umask):
    az = umask.az_deg[::10]
    inner, outer = umask.inner.el_deg[::10], umask.outer.el_deg[::10]
    assert (umask.classify(az, inner + 0.1) == "visible").all()
    assert (umask.classify(az, outer - 0.1) == "blocked").all()
    band = inner - outer > 0.5
    mid = (inner + outer) / 2
    assert (umask.classify(az[band], mid[band]) == "uncertain").all()


def test_predict_and_combine_send_band_satellites_to_correlation_test(umask):
    # three azimuths with a real band, below the zenith
    k = np.flatnonzero((umask.band_deg > 2.0) & (umask.inner.el_deg < 85.0))[[0, 10, 20]]
    az = umask.az_deg[k]
    inner, outer = umask.inner.el_deg[k], umask.outer.el_deg[k]
    obs = pd.DataFrame({"sv": ["G01", "G02", "G03"] * 2, "az_deg": np.tile(az, 2),
                        "el_deg": np.tile([inner[0] + 1.0, (inner[1] + outer[1]) / 2,
                                           outer[2] - 1.0], 2)})
    pred = predict_with_uncertainty(obs, umask, obs_north="grid")
    assert list(pred["sky_class"]) == ["visible", "uncertain", "blocked"]
    assert list(pred["sky_visible"]) == [True, False, False]
    assert list(pred["sky_uncertain"]) == [False, True, False]
    pytest.importorskip("gisvis.method.classify")
    classes = pd.DataFrame({"sv": ["G01", "G02", "G03"], "signal_visible": True,
                            "signal_reason": ""})
    comb = combine_with_uncertainty(classes, pred, candidate_corr={"G02": 0.9, "G03": 0.9})
    got = dict(zip(comb["sv"], zip(comb["category"], comb["final"])))
    assert got["G01"] == ("common", "selected")
    assert got["G02"] == ("candidate", "selected")  # band -> correlation test passed
    assert got["G03"] == ("candidate", "excluded")  # surely blocked
    comb2 = combine_with_uncertainty(classes, pred, blocked="candidate",
                                     candidate_corr={"G02": 0.9, "G03": 0.9})
    assert dict(zip(comb2["sv"], comb2["final"]))["G03"] == "selected"


def test_layers_and_gpkg(umask, tmp_path):
    import geopandas as gpd

    layers = umask.to_geodataframes(scale_m=10.0)
    g = layers["uskymask_glyph"].set_index("kind")
    # glyph radii shrink with elevation; inner el >= outer el, so the inner glyph
    # lies inside the outer one and the band is their difference.
    assert g.geometry["inner"].area < g.geometry["outer"].area
    assert g.geometry["band"].area == pytest.approx(
        g.geometry["outer"].area - g.geometry["inner"].area, rel=1e-6)
    assert layers["uskymask_region"].geometry.iloc[0].area == pytest.approx(
        math.pi * 25, rel=0.01)
    p = umask.write_gpkg(tmp_path / "u.gpkg")
    back = gpd.read_file(p, layer="uskymask_glyph")
    assert list(back["kind"]) == ["inner", "outer", "band"]
    assert len(gpd.read_file(p, layer="uskymask_nodes")) == len(umask.nodes_xy)
    with pytest.raises(Exception):
        umask.write_gpkg(tmp_path / "u.gpkg")


def test_bad_input(dsm):
    with pytest.raises(ParameterError):
        uncertain_skymask(dsm, *CENTRE)
    with pytest.raises(ParameterError):
        uncertain_skymask(dsm, *CENTRE, radius_m=3.0, covariance=np.eye(2))
    with pytest.raises(ParameterError):
        uncertain_skymask(dsm, *CENTRE, covariance=[[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(ParameterError):
        uncertain_skymask(dsm, *CENTRE, radius_m=-1.0)
    with pytest.raises(CoverageError):  # centre of a box: every node is on a roof
        uncertain_skymask(dsm, X0 + 85.0, Y0 + 130.0, radius_m=3.0)


# ---------------------------------------------------------------- too-few-satellites fallback
def _fallback_case():
    """Raw rule leaves 2 (G01, G02); the re-admissible pool has a known evidence order.

    Pool (uncertain, signal-visible, correlation < 0.4 or none) and its documented
    ranking -- LOS fraction, then correlation, then C/N0 (NaN last):
    G05 (0.9) > E01 (0.8, 0.3, 45 dB-Hz) > G04 (0.8, 0.3, 40) > G03 (0.8, 0.1)
    > G06 (0.5).  G07 is surely blocked and G08 signal-invisible: never re-admitted.
    """
    sv = ["G01", "G02", "G03", "G04", "G05", "G06", "G07", "G08", "E01"]
    cls = ["visible", "visible", "uncertain", "uncertain", "uncertain", "uncertain", "blocked",
           "uncertain", "uncertain"]
    frac = [1.0, 1.0, 0.8, 0.8, 0.9, 0.5, 0.0, 0.95, 0.8]
    pred = pd.DataFrame({"sv": sv, "sky_visible": [c == "visible" for c in cls],
                         "sky_visible_frac": [1.0 if c == "visible" else 0.0 for c in cls],
                         "sky_margin_med_deg": np.nan, "sky_class": cls, "sky_los_frac": frac})
    classes = pd.DataFrame({"sv": sv, "signal_visible": [s != "G08" for s in sv],
                            "signal_reason": ["Prc+C/N0" if s == "G08" else "" for s in sv],
                            "cn0_mean_dbhz": [45, 45, 44, 40, 30, 42, 46, 47, 45.0]})
    corr = {"G03": 0.1, "G04": 0.3, "G06": 0.35, "G07": 0.9, "E01": 0.3}  # G05: none
    return classes, pred, corr


def test_fallback_readmits_by_documented_ranking():
    pytest.importorskip("gisvis.method.classify")
    classes, pred, corr = _fallback_case()
    raw = combine_with_uncertainty(classes, pred, candidate_corr=corr, min_selected=None)
    assert sorted(raw.loc[raw["final"] == "selected", "sv"]) == ["G01", "G02"]
    assert raw.attrs["fallback"] == "none" and not raw["readmitted"].any()
    rank = {"G05": 1, "E01": 2, "G04": 3, "G03": 4, "G06": 5}
    for need, want in ((4, ["G05", "E01"]), (5, ["G05", "E01", "G04"])):
        out = combine_with_uncertainty(classes, pred, candidate_corr=corr, min_selected=need)
        t = out.set_index("sv")
        assert out.attrs["fallback"] == "readmit"
        assert out.attrs["readmitted"] == want and out.attrs["n_readmitted"] == len(want)
        assert out.attrs["n_selected_raw"] == 2 and out.attrs["n_selected"] == need
        assert out.attrs["n_readmissible"] == 5 and out.attrs["min_selected"] == need
        assert sorted(t.index[t["final"] == "selected"]) == sorted(["G01", "G02", *want])
        assert set(t.index[t["readmitted"]]) == set(want)
        got_rank = t["readmit_rank"].dropna().astype(int).to_dict()
        assert got_rank == rank
        for s in want:
            assert t.loc[s, "final_reason"].startswith(f"re-admitted (rank {rank[s]}")
            assert "2 selected < min_selected" in t.loc[s, "final_reason"]
        # never re-admitted: surely blocked, signal-invisible
        assert t.loc["G07", "final"] == "excluded" and t.loc["G08", "final"] == "excluded"
        assert np.isnan(t.loc["G07", "readmit_rank"]) and np.isnan(t.loc["G08", "readmit_rank"])


def test_fallback_to_single_mask_then_insufficient():
    pytest.importorskip("gisvis.method.classify")
    classes, pred, corr = _fallback_case()
    # All 7 re-admissible + common satellites are not 8: the paper's single mask,
    # here predicting everything visible, selects the 8 signal-visible satellites.
    single = pd.DataFrame({"sv": pred["sv"], "sky_visible": True})
    out = combine_with_uncertainty(classes, pred, candidate_corr=corr, min_selected=8,
                                   single_predicted=single)
    assert out.attrs["fallback"] == "single-mask" and out.attrs["n_selected"] == 8
    sel = set(out.loc[out["final"] == "selected", "sv"])
    assert sel == set(pred["sv"]) - {"G08"}
    assert out["final_reason"].str.startswith("single-mask fallback").all()
    assert out.set_index("sv").loc["G07", "sky_class"] == "blocked"  # still reported
    # 9 is out of reach of both: every re-admissible satellite, flagged.
    out9 = combine_with_uncertainty(classes, pred, candidate_corr=corr, min_selected=9,
                                    single_predicted=single)
    assert out9.attrs["fallback"] == "insufficient" and out9.attrs["n_selected"] == 7
    assert out9.attrs["readmitted"] == ["G05", "E01", "G04", "G03", "G06"]
    # Without a single-mask table the fallback stops at the re-admission.
    out8 = combine_with_uncertainty(classes, pred, candidate_corr=corr, min_selected=8)
    assert out8.attrs["fallback"] == "insufficient"


def _sky(az_el):
    """Unit vectors (E, N, U) of (az, el) pairs in degrees."""
    a, e = np.radians(np.asarray(az_el, float)).T
    return np.column_stack([np.cos(e) * np.sin(a), np.cos(e) * np.cos(a), np.sin(e)])


def test_session_gdop_analytic():
    from gisvis.method.select import session_gdop
    # Zenith + three on the horizon 120 deg apart, one clock: G^T G =
    # diag(1.5, 1.5) (+) [[1, -1], [-1, 4]], trace of the inverse 4/3 + 5/3 = 3.
    g = pd.DataFrame({"epoch": [0] * 4 + [1] * 3, "sv": ["G01", "G02", "G03", "G04"] * 1
                      + ["G01", "G02", "G03"],
                      "az_deg": [0, 0, 120, 240, 0, 0, 120], "el_deg": [90, 0, 0, 0, 90, 0, 0]})
    assert session_gdop(g[g["epoch"] == 0], ["G01", "G02", "G03", "G04"]) == pytest.approx(
        math.sqrt(3.0))
    # epoch 1 has 3 satellites for 4 unknowns: infinite; the median of (sqrt 3, inf) is inf
    assert session_gdop(g, ["G01", "G02", "G03", "G04"]) == np.inf
    # two constellations, one clock each: 5 unknowns for 4 rows -> infinite
    g2 = g[g["epoch"] == 0].assign(sv=["G01", "G02", "E03", "E04"])
    assert session_gdop(g2, g2["sv"], clocks="constellation") == np.inf
    assert session_gdop(g2, g2["sv"]) == pytest.approx(math.sqrt(3.0))
    with pytest.raises(ParameterError):
        session_gdop(g, ["G01"], clocks="per-sv")


def test_fallback_on_bad_geometry_readmits_until_gdop_ok():
    pytest.importorskip("gisvis.method.classify")
    from gisvis.method.select import session_gdop
    # Four common satellites within 2 deg of the zenith: enough in number, hopeless
    # in geometry.  Candidates low in the sky, ranked by LOS fraction C1 > C2 > C3.
    common = [(0, 88), (90, 88.5), (180, 88), (270, 88.5)]
    cands = [(45, 20), (200, 25), (300, 15)]
    sv = ["G01", "G02", "G03", "G04", "C01", "C02", "C03"]
    az_el = common + cands
    geo = pd.DataFrame({"epoch": 0, "sv": sv, "az_deg": [a for a, _ in az_el],
                        "el_deg": [e for _, e in az_el]})
    pred = pd.DataFrame({"sv": sv, "sky_visible": [True] * 4 + [False] * 3,
                         "sky_class": ["visible"] * 4 + ["uncertain"] * 3,
                         "sky_los_frac": [1, 1, 1, 1, 0.7, 0.6, 0.5]})
    classes = pd.DataFrame({"sv": sv, "signal_visible": True, "signal_reason": ""})
    kw = dict(candidate_corr={"C01": 0.1, "C02": 0.1, "C03": 0.1}, geometry=geo)
    raw_gdop = session_gdop(geo, sv[:4])
    assert raw_gdop > 50
    ranked = ["C01", "C02", "C03"]
    for gmax in (10.0, 50.0):  # the default, and solve_wls's outlier limit
        out = combine_with_uncertainty(classes, pred, min_selected=4, max_gdop=gmax, **kw)
        k = len(out.attrs["readmitted"])
        assert out.attrs["fallback"] == "readmit" and out.attrs["readmitted"] == ranked[:k]
        # the minimal prefix of the ranking that brings the GDOP under the limit
        assert (session_gdop(geo, sv[:4] + ranked[:k]) <= gmax
                < session_gdop(geo, sv[:4] + ranked[:k - 1]))
        assert out.attrs["gdop_raw"] == pytest.approx(raw_gdop) and out.attrs["gdop"] <= gmax
        assert out.attrs["max_gdop"] == gmax
    assert "GDOP" in out.set_index("sv").loc["C01", "final_reason"]
    # Without geometry the count alone is met: no fallback.
    assert combine_with_uncertainty(classes, pred, min_selected=4,
                                    candidate_corr=kw["candidate_corr"]).attrs["fallback"] == "none"


def test_los_fraction_against_node_horizons(dsm, umask):
    # Brute force: the engine's horizon at every sampled node, linear in azimuth.
    rng = np.random.default_rng(8)
    az = rng.uniform(0, 360, 40)
    el = rng.uniform(0, 60, 40)
    masks = [compute_horizon(dsm, x, y) for x, y in umask.nodes_xy]
    vis = np.array([m.is_visible(az, el)[0] for m in masks])
    np.testing.assert_allclose(umask.los_fraction(az, el), vis.mean(axis=0), atol=1e-12)
    assert 0 < umask.los_fraction(az, el).mean() < 1
    obs = pd.DataFrame({"sv": np.repeat(["G01", "G02"], 20), "az_deg": az, "el_deg": el})
    pred = predict_with_uncertainty(obs, umask, obs_north="grid")
    want = pd.Series(vis.mean(axis=0)).groupby(obs["sv"]).mean()
    np.testing.assert_allclose(pred.set_index("sv")["sky_los_frac"], want.loc[["G01", "G02"]])


@pytest.mark.parametrize("kw", [dict(min_selected=-1), dict(min_selected=2.5),
                                dict(min_selected=True), dict(max_gdop=0.0),
                                dict(clocks="sv"), dict(single_predicted=["G01"]),
                                dict(geometry=pd.DataFrame({"sv": ["G01"]}))])
def test_fallback_bad_input(kw):
    pytest.importorskip("gisvis.method.classify")
    classes, pred, corr = _fallback_case()
    with pytest.raises(ParameterError):
        combine_with_uncertainty(classes, pred, candidate_corr=corr, **kw)
