"""``run_position(..., uncertainty_radius_m=R)``: the pipeline's uncertainty-aware selection.

Checked against the same chain composed by hand from the public pieces
(:func:`gisvis.method.uncertainty.uncertain_skymask` -> ``predict_with_uncertainty``
-> ``combine_with_uncertainty``) and a WLS over the satellites it selects, on
the shipped high-rise canyon session, where the single mask at the biased
initial position and the uncertainty-aware masks disagree.
"""

import warnings

import numpy as np
import pytest
from click.testing import CliRunner

from gisvis.errors import ParameterError
from gisvis.pipelines.position import run_position

CRS = "EPSG:5186"


@pytest.fixture(scope="module")
def canyon(sample_dir, tmp_path_factory):
    d = sample_dir / "sessions" / "high_rise"
    out = tmp_path_factory.mktemp("upos") / "hr.gpkg"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = run_position(d / "gnss_log.txt.gz", nav=d / "nav.rnx.gz", dsm=sample_dir / "campus_dsm.tif",
                         uncertainty_radius_m=10.0, output=out, quiet=True)
    return d, r, out


def test_selection_equals_the_chain_composed_by_hand(canyon, sample_dir):
    from gisvis.method import classify as C
    from gisvis.gnss.wls import estimate_isb, solve_wls
    from gisvis.method.uncertainty import (combine_with_uncertainty, predict_with_uncertainty,
                                    uncertain_skymask)

    _, r, _ = canyon
    ini = r.initial
    dsm = sample_dir / "campus_dsm.tif"
    um = uncertain_skymask(dsm, ini["x_m"], ini["y_m"], radius_m=10.0)
    chars, series = C.signal_characteristics(r.obs, return_series=True)
    single = r.prediction_sv
    single = single.assign(sky_visible=(single["pred_class"] == "visible"),
                           sky_visible_frac=single["visible_fraction"],
                           sky_margin_med_deg=single["margin_median_deg"])
    ref = combine_with_uncertainty(C.classify_signals(chars), predict_with_uncertainty(r.obs, um),
                                   prc_series=series, min_selected=4, single_predicted=single,
                                   geometry=r.obs, clocks="held")
    got = r.combined
    assert sorted(got.loc[got["final"] == "selected", "sv"]) == \
        sorted(ref.loc[ref["final"] == "selected", "sv"])
    assert got.attrs["fallback"] == ref.attrs["fallback"]
    np.testing.assert_array_equal(r.uncertain_skymask.inner.el_deg, um.inner.el_deg)
    # the selected solution is a WLS over exactly those satellites, ISBs of WLS-all held
    sel = got.loc[got["final"] == "selected", "sv"].tolist()
    assert len(sel) >= 4 and r.params["uncertainty_radius_m"] == 10.0
    f = solve_wls(r.obs, sats=sel, isb_m=dict(estimate_isb(r.fixes["wls_all"])))
    a, b = f.set_index("gps_time_ns"), r.fixes["selected"].set_index("gps_time_ns")
    # epochs both solutions trust (an outlier epoch depends on the iteration's start)
    good = lambda t: t.index[(t["status"] == "ok") & ~t["outlier"].astype(bool)]  # noqa: E731
    common = good(a).intersection(good(b))
    assert len(common) > 0.5 * len(b)
    for c in ("x_ecef_m", "y_ecef_m", "z_ecef_m"):
        np.testing.assert_allclose(a.loc[common, c], b.loc[common, c], atol=1e-3)


def test_band_polygons_are_written_to_the_geopackage(canyon):
    import geopandas as gpd
    import pyogrio

    _, r, out = canyon
    names = [n for n, _ in pyogrio.list_layers(out)]
    assert "uskymask_glyph" in names and "uskymask_region" in names
    reg = gpd.read_file(out, layer="uskymask_region")
    # the region is the 10 m circle around the initial position
    assert reg.geometry.iloc[0].area == pytest.approx(np.pi * 10.0 ** 2, rel=0.01)
    c = reg.geometry.iloc[0].centroid
    assert (c.x, c.y) == pytest.approx((r.initial["x_m"], r.initial["y_m"]), abs=0.01)


def test_cli_option_and_bad_input(canyon, sample_dir, tmp_path):
    from gisvis.cli.main import cli

    d, r, _ = canyon
    out = tmp_path / "cli.gpkg"
    res = CliRunner().invoke(cli, ["position", str(d / "gnss_log.txt.gz"), "--nav", str(d / "nav.rnx.gz"),
                                   "--dsm", str(sample_dir / "campus_dsm.tif"), "--uncertainty-radius", "10",
                                   "-o", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    import json

    import pyogrio
    assert "uskymask_glyph" in [n for n, _ in pyogrio.list_layers(out)]
    s = json.loads(out.with_suffix(".json").read_text())
    assert s["classification"]["n_selected"] == int((r.combined["final"] == "selected").sum())
    with pytest.raises(ParameterError, match="uncertainty_radius_m"):
        run_position(d / "gnss_log.txt.gz", nav=d / "nav.rnx.gz", dsm=sample_dir / "campus_dsm.tif",
                     uncertainty_radius_m=-1.0, quiet=True)
    with pytest.raises(ParameterError, match="needs a dsm"):
        run_position(d / "gnss_log.txt.gz", nav=d / "nav.rnx.gz", uncertainty_radius_m=10.0, quiet=True)
