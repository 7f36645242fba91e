"""``run_position`` on GSDC tables: Google's satellite states, no navigation file, truth per epoch."""

import warnings

import numpy as np
import pandas as pd
import pytest
from pyproj import Geod, Transformer

from gisvis.errors import GisvisWarning
from gisvis.gnss.readers.gsdc import read_gsdc
from gisvis.pipelines.position import run_position

DEVICE = {
    "2022": ("gnss/google_decimeter_2022/device_gnss.csv", "gnss/google_decimeter_2022/ground_truth.csv"),
    "2023": ("gnss/google_decimeter_2023/2023-09-07-18-59-us-ca/pixel7pro/device_gnss.csv",
             "gnss/google_decimeter_2023/2023-09-07-18-59-us-ca/pixel7pro/ground_truth.csv"),
}
DERIVED = ("gnss/google_decimeter_2021/Pixel4_derived.csv", "gnss/google_decimeter_2021/Pixel4_ground_truth.csv")
UNIX_GPS_MS, LEAP_MS = 315_964_800_000, 18_000
_GEOD = Geod(ellps="WGS84")


def _paths(shared_data, pair):
    ps = [shared_data / p for p in pair]
    for p in ps:
        if not p.is_file():
            pytest.skip(f"{p} missing")
    return ps


def _truth(gt_path):
    """Ground truth by GPS time (ns): the car moves after the logged epochs, so per epoch."""
    gt = pd.read_csv(gt_path)
    if "millisSinceGpsEpoch" in gt:
        return pd.DataFrame({"lat": gt["latDeg"].to_numpy(), "lon": gt["lngDeg"].to_numpy()},
                            index=gt["millisSinceGpsEpoch"].to_numpy(np.int64) * 1_000_000)
    t = (gt["UnixTimeMillis"].to_numpy(np.int64) - UNIX_GPS_MS + LEAP_MS) * 1_000_000
    return pd.DataFrame({"lat": gt["LatitudeDegrees"].to_numpy(), "lon": gt["LongitudeDegrees"].to_numpy()},
                        index=t)


def _errors(t_ns, lat, lon, truth):
    tt = truth.reindex(t_ns)
    assert tt["lat"].notna().all()
    return _GEOD.inv(lon, lat, tt["lon"].to_numpy(), tt["lat"].to_numpy())[2]


@pytest.mark.parametrize("year", sorted(DEVICE))
def test_device_gnss_every_epoch_and_no_worse_than_google(shared_data, year):
    dev, gt = _paths(shared_data, DEVICE[year])
    truth = _truth(gt)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GisvisWarning)  # no Fix records: initial from the WLS
        r = run_position(dev, weights="cn0_el", clocks="single", quiet=True)
    g = read_gsdc(dev).google_wls
    f = r.fixes["wls_all"]
    assert r.counts["wls_all_solved"] == r.counts["n_epochs"] == len(g)
    ok = ~f["outlier"].to_numpy(bool)
    ours = _errors(f["gps_time_ns"].to_numpy()[ok], f["lat_deg"].to_numpy()[ok], f["lon_deg"].to_numpy()[ok], truth)
    lon, lat, _ = Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True).transform(
        *g[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy().T)
    google = _errors(g["gps_time_ns"].to_numpy(), lat, lon, truth)
    # measured (m): 2022 ours 2.47 / 3.61 (median / p95), Google 2.52 / 4.20;
    #               2023 ours 2.57 / 3.64, Google 2.75 / 4.45
    assert ok.all()
    assert np.median(ours) <= np.median(google) and np.percentile(ours, 95) <= np.percentile(google, 95)
    assert r.params["log"] == str(dev) and r.params["nav"] is None and str(dev) in r.inputs


def test_navigation_files_beside_a_gsdc_table_warn_and_are_not_read(shared_data, tmp_path):
    dev, _ = _paths(shared_data, DEVICE["2023"])
    with pytest.warns(GisvisWarning, match="not used"):
        r = run_position(dev, nav=tmp_path / "no_such_nav.rnx", initial="wls", quiet=True)
    assert r.counts["wls_all_solved"] == 5


def test_derived_2021_table_positions(shared_data):
    dev, gt = _paths(shared_data, DERIVED)
    r = run_position(dev, initial="wls", quiet=True)
    f = r.fixes["wls_all"]
    assert r.counts["wls_all_solved"] == r.counts["n_epochs"] == 7
    e = _errors(f["gps_time_ns"].to_numpy(), f["lat_deg"].to_numpy(), f["lon_deg"].to_numpy(), _truth(gt))
    assert np.median(e) < 5.0  # measured 2.1 m (no C/N0 in the 2021 layout: sigma weights)
    assert r.station["station_id"] == "Pixel4_derived"


def test_command_on_a_table_equals_the_api(shared_data, tmp_path):
    """``gisvis position device_gnss.csv`` (no --nav): the fixes it writes are the API's."""
    import json

    import pyogrio
    from click.testing import CliRunner

    from gisvis.cli.main import cli

    dev, _ = _paths(shared_data, DEVICE["2023"])
    out = tmp_path / "p.gpkg"
    res = CliRunner().invoke(cli, ["position", str(dev), "--initial", "wls", "-o", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    counts = json.loads(out.with_suffix(".json").read_text())["counts"]
    assert counts["wls_all_solved"] == counts["n_epochs"] == 5
    fx = pyogrio.read_dataframe(out, layer="fixes", read_geometry=False)
    fx = fx[fx["solution"] == "wls_all"].reset_index(drop=True)
    api = run_position(dev, initial="wls", quiet=True).fixes["wls_all"]
    np.testing.assert_array_equal(fx["gps_time_ns"].to_numpy(np.int64), api["gps_time_ns"].to_numpy(np.int64))
    np.testing.assert_allclose(fx["lat_deg"], api["lat_deg"], atol=1e-9)
