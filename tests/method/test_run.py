"""run_method: the paper's method once, on a synthetic canyon session whose truth is known."""

import warnings

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import GisvisWarning, ParameterError
from gisvis.geo import crs_to_ecef, true_to_grid_az
from gisvis.gnss.geometry import add_el_az
from gisvis.gnss.wls import estimate_isb, solve_wls
from gisvis.method.run import run_method
from gisvis.method.select import selected_satellites, solve_selected

from canyon_scene import EYE_M, X0, Y0, analytic_horizon, canyon_dsm
from gnss_synth import make_session

POS = ["x_ecef_m", "y_ecef_m", "z_ecef_m"]
#: In the east-west street of the box scene: 8 satellites LOS above 15 deg, 22 blocked.
X, Y = X0 + 80.0, Y0 + 102.0


@pytest.fixture(scope="module")
def canyon():
    """Noise-free ranges of LOS satellites; blocked ones arrive reflected (the analytic
    horizon decides): +10..70 m of extra path, noisy C/N0 and pseudorange rate."""
    z, g = canyon_dsm()
    rx = np.array([float(np.asarray(c)) for c in crs_to_ecef(X, Y, EYE_M, g.crs)])
    obs, _ = make_session(n_epochs=10, n_per_const=20, consts=("G", "R", "E", "C", "J"), rx=rx, seed=3)
    obs = add_el_az(obs, rx)
    h = analytic_horizon(X, Y, true_to_grid_az(obs["az_deg"].to_numpy(), g.crs, X, Y))
    los = obs["el_deg"].to_numpy() > np.where(np.isfinite(h), h, -1.0)
    rng = np.random.default_rng(7)
    svs = sorted(obs["sv"].unique())
    extra = {s: 10.0 + 2.0 * i for i, s in enumerate(svs)}
    nl = ~los
    obs.loc[nl, "pseudorange_m"] += obs.loc[nl, "sv"].map(extra).to_numpy()
    obs.loc[nl, "prr_mps"] += rng.normal(0.0, 0.5, nl.sum())
    obs.loc[nl, "cn0_dbhz"] += rng.normal(-8.0, 4.0, nl.sum())
    all_los = obs.assign(los=los).groupby("sv")["los"].all()
    el_med = obs.groupby("sv")["el_deg"].median()
    expect = sorted(s for s in svs if all_los[s] and el_med[s] >= 15.0)
    return obs, (z, g), rx, expect


def test_selection_is_the_los_set_and_its_fix_is_the_truth(canyon):
    obs, dsm, rx, expect = canyon
    assert len(expect) == 8
    r = run_method(obs, dsm=dsm, initial_xy=(X, Y), selected_clocks="constellation")
    assert sorted(r.selected) == expect
    assert r.selected == selected_satellites(r.combined)
    # every blocked satellite above the mask is excluded by its signal or the correlation test
    ex = r.combined.set_index("sv").loc[[s for s in r.combined["sv"] if s not in expect]]
    assert (ex["final"] == "excluded").all()
    # one clock per constellation from the 8 clean ranges: the truth, exactly
    err_sel = np.linalg.norm(r.fixes_selected[POS].to_numpy() - rx, axis=1)
    err_all = np.linalg.norm(r.fixes_all[POS].to_numpy() - rx, axis=1)
    assert err_sel.max() < 1e-3 and err_all.min() > 10.0
    # the sky mask is the DSM's horizon at the initial position
    assert r.skymask.observer[:2] == pytest.approx((X, Y))
    assert set(r.timings) == {"wls_all", "classify", "skymask", "selected"}


def test_held_isb_selection_equals_the_steps_composed_by_hand(canyon):
    obs, dsm, _, expect = canyon
    r = run_method(obs, dsm=dsm, initial_xy=(X, Y))
    f_all = solve_wls(obs)
    isb = estimate_isb(f_all)
    assert dict(r.isb_m) == pytest.approx(dict(isb))
    ref = solve_wls(obs, sats=expect, isb_m=dict(isb))
    assert r.fixes_selected.attrs["clock_model"] == "held-isb"
    np.testing.assert_allclose(r.fixes_selected[POS].to_numpy(), ref[POS].to_numpy(), atol=1e-6)


def test_without_a_dsm_only_the_classification_runs(canyon):
    obs, _, _, _ = canyon
    r = run_method(obs)
    assert r.combined is None and r.fixes_selected is None and r.selected == []
    assert len(r.classes) == obs["sv"].nunique() and r.fixes_all is not None


def test_the_pipeline_runs_the_same_computation(canyon):
    """run_position_table's selected solution is run_method's on the same input."""
    from gisvis.pipelines.position import run_position_table

    obs, dsm, _, expect = canyon
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GisvisWarning)
        p = run_position_table(obs, dsm=dsm, initial=(X, Y))
    # the pipeline's initial point: the given point itself (the DSM's CRS is the report CRS)
    ini = (p.initial["x_m"], p.initial["y_m"])
    assert ini == (X, Y)
    r = run_method(obs, dsm=dsm, initial_xy=ini)
    pd.testing.assert_frame_equal(p.fixes["selected"], r.fixes_selected)
    pd.testing.assert_frame_equal(p.combined, r.combined)
    assert sorted(p.combined.loc[p.combined["final"] == "selected", "sv"]) == expect


def test_no_satellite_selected_gives_no_solution_and_a_warning(canyon):
    obs, _, _, _ = canyon
    f_all = solve_wls(obs)
    with pytest.warns(GisvisWarning, match="give no fix"):
        assert solve_selected(obs, [], fixes_all=f_all) is None


@pytest.mark.parametrize("kw", [dict(mode="disc"), dict(selected_clocks="one"), dict(obs_north="magnetic"),
                                dict(corr_min=float("nan")), dict(uncertainty_radius_m=-1.0),
                                dict(dsm=None, uncertainty_radius_m=5.0), dict(initial_xy=("x", 1.0)),
                                dict(initial_xy=5.0), dict(initial_xy=(1.0, 2.0, 3.0))])
def test_bad_options_raise_parameter_error(canyon, kw):
    obs, dsm, _, _ = canyon
    args = dict(dsm=dsm, initial_xy=(X, Y))
    args.update(kw)
    with pytest.raises(ParameterError):
        run_method(obs, **args)


def test_solve_selected_subset_holds_the_isbs_of_wls_all():
    """(was tests/gnss/test_wls.py::test_solve_two_selected_subset, for the deleted solve_two)"""
    from gisvis.gnss.wls import session_mean

    obs, truth = make_session(n_epochs=4, n_per_const=20, consts=("G", "R", "E", "C", "J"))
    sel = pd.DataFrame({"sv": obs["sv"].unique()})
    sel["final"] = np.where(np.arange(len(sel)) % 3 == 0, "excluded", "selected")
    f_all = solve_wls(obs)
    f = solve_selected(obs, selected_satellites(sel), fixes_all=f_all)
    assert f.attrs["clock_model"] == "held-isb"
    assert (f["n_sats"] < f_all["n_sats"]).all()
    # noise-free: the held ISBs are the true ones, so the subset's fix is the truth
    assert np.linalg.norm(f[POS].to_numpy() - truth["rx"], axis=1).max() < 1e-3
    with pytest.warns(GisvisWarning):
        assert solve_selected(obs, [], fixes_all=f_all) is None
    assert session_mean(f_all)["n_epochs"] == 4
