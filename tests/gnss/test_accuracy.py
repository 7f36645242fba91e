"""Accuracy against a truth point: pyproj-independent truth and Eq. 7."""

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import CRSError, GisvisWarning, ParameterError
from gisvis.gnss.accuracy import accuracy_report, error_stats, fix_errors, rate_of_improvement, truth_point
from gisvis.gnss.wls import solve_wls
from gisvis.method.select import solve_selected

from gnss_synth import make_session

UTM10 = "EPSG:32610"


def _fixes_at(e_n_h, crs=UTM10):
    from pyproj import Transformer
    t = Transformer.from_crs(crs, "EPSG:4326", always_xy=True)
    e, n, h = np.asarray(e_n_h, float).T
    lon, lat = t.transform(e, n)
    x, y, z = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True).transform(lon, lat, h)
    return pd.DataFrame({"gps_time_ns": np.arange(len(e)), "lat_deg": lat, "lon_deg": lon, "h_m": h,
                         "x_ecef_m": x, "y_ecef_m": y, "z_ecef_m": z})


def test_rate_of_improvement_eq7():
    assert rate_of_improvement(2.427, 0.532) == pytest.approx(356.2, abs=0.05)
    assert np.isnan(rate_of_improvement(1.0, 0.0))
    assert np.allclose(rate_of_improvement([2.0, 3.0], [1.0, 1.5]), [100.0, 100.0])


def test_fix_errors_known_offsets():
    truth = (580000.0, 4170000.0, 10.0)
    offs = np.array([[3.0, 4.0, 1.0], [-6.0, 8.0, -2.0], [0.0, 0.0, 0.0]])
    f = _fixes_at(np.array(truth) + offs)
    e = fix_errors(f, truth, UTM10)
    assert np.allclose(e[["dx_m", "dy_m", "dh_m"]].to_numpy(), offs, atol=1e-6)
    assert np.allclose(e["dd_m"], [5.0, 10.0, 0.0], atol=1e-6)
    st = error_stats(e["dd_m"])
    assert st["median_m"] == pytest.approx(5.0, abs=1e-6)
    assert st["rms_m"] == pytest.approx(np.sqrt(125 / 3), abs=1e-6)
    assert st["p95_m"] == pytest.approx(np.percentile([5, 10, 0], 95), abs=1e-6)


def test_truth_in_another_crs():
    from pyproj import Transformer
    lon, lat = Transformer.from_crs(UTM10, "EPSG:4326", always_xy=True).transform(580000.0, 4170000.0)
    x, y, h = truth_point((lon, lat, 12.0), "EPSG:4979", UTM10)
    assert (x, y, h) == pytest.approx((580000.0, 4170000.0, 12.0), abs=1e-6)
    assert np.isnan(truth_point((580000.0, 4170000.0), UTM10, UTM10)[2])
    with pytest.raises(CRSError):
        truth_point((lon, lat), "EPSG:4326", "EPSG:4326")
    with pytest.raises(ParameterError):
        truth_point((1.0,), UTM10, UTM10)


def test_report_reproduces_table_layout_and_rate():
    truth = (580000.0, 4170000.0, 10.0)
    wls = _fixes_at(np.array(truth) + [[2.373, 0.509, 0.0]] * 3)
    sm = _fixes_at(np.array(truth) + [[-0.443, -0.294, 0.0]] * 3)
    rep = accuracy_report({"wls_all": wls, "selected": sm}, truth, truth_crs=UTM10, crs=UTM10)
    assert rep.loc["wls_all", "dd_m"] == pytest.approx(2.427, abs=1e-3)
    assert rep.loc["selected", "dd_m"] == pytest.approx(0.532, abs=1e-3)
    assert round(rep.loc["selected", "rate_of_improvement_pct"]) == 356
    assert np.isnan(rep.loc["wls_all", "rate_of_improvement_pct"])
    assert rep.loc["selected", "n_epochs"] == 3


def test_no_truth_returns_none_and_none_solution_is_nan():
    obs, truth = make_session(n_epochs=3, n_per_const=20)
    f_all = solve_wls(obs)
    with pytest.warns(GisvisWarning, match="give no fix"):
        f_sel = solve_selected(obs, [], fixes_all=f_all)  # no satellite selected: no solution
    assert f_sel is None
    assert accuracy_report({"wls_all": f_all, "selected": f_sel}, None, crs=UTM10) is None
    rep = accuracy_report({"wls_all": f_all, "selected": None}, (-122.09, 37.69, 20.0), crs=UTM10)
    assert rep.loc["wls_all", "dd_m"] < 1e-3 and abs(rep.loc["wls_all", "dh_m"]) < 1e-3
    assert np.isnan(rep.loc["selected", "dd_m"])
