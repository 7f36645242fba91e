"""Uncertainty-aware sky masks on the analytic box scene (see test_shadow)."""

import math

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import CoverageError, ParameterError
from gisvis.horizon import compute_horizon
from gisvis.uncertainty import (combine_with_uncertainty, predict_with_uncertainty,
                                uncertain_skymask)
from test_shadow import X0, Y0, canyon_dsm, in_box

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
    pytest.importorskip("gisvis.gnss.classify")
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
