"""The all-satellite WLS model a GSDC table gets by default, checked against the truth.

A GSDC ``device_gnss.csv`` positioned with no ``weights`` / ``clocks`` gets one receiver
clock and elevation + C/N0 weights (:func:`gisvis.gnss.gsdc.gsdc_wls_defaults`); its
all-satellite WLS must then be no worse than Google's own ``WlsPosition*`` of the same
file, per epoch against ``ground_truth.csv`` (issue #17, item 5).  The claimed-sigma model
(the defaults of a GnssLogger log) misses that on the 2022 log, which is why the table
default differs; a GnssLogger log keeps the claimed sigma and one clock per constellation.
"""

import warnings

import numpy as np
import pandas as pd
import pytest
from pyproj import Geod, Transformer

from gisvis.errors import GisvisWarning
from gisvis.gnss.gsdc import gsdc_observables, gsdc_wls_defaults
from gisvis.gnss.readers.gsdc import read_gsdc
from gisvis.pipelines.position import run_position

D2022 = "gnss/google_decimeter_2022"
D2023 = "gnss/google_decimeter_2023/2023-09-07-18-59-us-ca/pixel7pro"
D2021 = "gnss/google_decimeter_2021"
UNIX_GPS_MS, LEAP_MS = 315_964_800_000, 18_000  # both logs are after 2017: 18 leap seconds
_GEOD = Geod(ellps="WGS84")


def _need(shared_data, *rel):
    ps = [shared_data / r for r in rel]
    for p in ps:
        if not p.is_file():
            pytest.skip(f"{p} missing")
    return ps


def _truth(gt_path):
    gt = pd.read_csv(gt_path)
    t = (gt["UnixTimeMillis"].to_numpy(np.int64) - UNIX_GPS_MS + LEAP_MS) * 1_000_000
    return pd.DataFrame({"lat": gt["LatitudeDegrees"].to_numpy(), "lon": gt["LongitudeDegrees"].to_numpy()},
                        index=t)


def _errors(t_ns, lat, lon, truth):
    """Horizontal error (m) per epoch against the truth at the same time."""
    tt = truth.reindex(np.asarray(t_ns, np.int64))
    assert tt["lat"].notna().all()
    return _GEOD.inv(np.asarray(lon), np.asarray(lat), tt["lon"].to_numpy(), tt["lat"].to_numpy())[2]


def _ours(r, truth):
    f = r.fixes["wls_all"]
    f = f[(f["status"] == "ok") & ~f["outlier"].to_numpy(bool)]
    return _errors(f["gps_time_ns"], f["lat_deg"], f["lon_deg"], truth)


def _google(dev, truth):
    g = read_gsdc(dev).google_wls
    g = g[np.isfinite(g["x_ecef_m"])]
    lon, lat, _ = Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True).transform(
        *g[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy().T)
    return _errors(g["gps_time_ns"], lat, lon, truth)


def _run(dev, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GisvisWarning)  # no Fix records: initial from the WLS
        return run_position(dev, initial="wls", quiet=True, **kw)


@pytest.mark.parametrize("folder", [D2022, D2023])
def test_table_defaults_no_worse_than_google(shared_data, folder):
    dev, gt = _need(shared_data, f"{folder}/device_gnss.csv", f"{folder}/ground_truth.csv")
    truth = _truth(gt)
    r = _run(dev)
    assert (r.params["weights"], r.params["clocks"]) == ("cn0_el", "single")
    ours, google = _ours(r, truth), _google(dev, truth)
    # measured (m, median / p95): 2022 ours 2.47 / 3.61, Google 2.52 / 4.20;
    #                             2023 ours 2.57 / 3.64, Google 2.75 / 4.45
    assert len(ours) >= len(google) == r.counts["n_epochs"]
    assert np.median(ours) <= np.median(google)
    assert np.percentile(ours, 95) <= np.percentile(google, 95)


def test_claimed_sigma_misses_google_on_2022(shared_data):
    """Why the table default is not the log default: 1/sigma^2 with per-constellation clocks
    trusts BeiDou B1I rows that claim 2 m (measured 8.63 / 10.21 m against Google's 2.52 / 4.20)."""
    dev, gt = _need(shared_data, f"{D2022}/device_gnss.csv", f"{D2022}/ground_truth.csv")
    truth = _truth(gt)
    ours = _ours(_run(dev, weights="sigma", clocks="constellation"), truth)
    assert np.median(ours) > np.median(_google(dev, truth)) + 2.0


def test_claimed_sigma_understates_beidou_on_2022(shared_data):
    """The evidence behind the model: against the truth position (and one clock per epoch, the
    median), BeiDou B1I rows are off by more than the 2.1 m they claim (measured 3.9 m median),
    GLONASS rows by far less than their 24 m (6.2 m), so 1/sigma^2 weights rank the
    constellations the wrong way round."""
    dev, gt = _need(shared_data, f"{D2022}/device_gnss.csv", f"{D2022}/ground_truth.csv")
    from gisvis.gnss.wls import OMEGA_E, C_MPS, corrected_pseudorange, primary_signals

    t = gsdc_observables(dev).table
    t = t[t["eph_ok"].to_numpy(bool)].reset_index(drop=True)
    t = t[primary_signals(t)].reset_index(drop=True)
    tr = _truth(gt).reindex(t["gps_time_ns"].to_numpy(np.int64))
    x, y, z = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True).transform(
        tr["lon"].to_numpy(), tr["lat"].to_numpy(), np.zeros(len(t)))
    rx = np.column_stack([x, y, z])
    s = t[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()
    th = OMEGA_E * np.linalg.norm(s - rx, axis=1) / C_MPS  # Sagnac, as solve_wls applies it
    s = np.column_stack([np.cos(th) * s[:, 0] + np.sin(th) * s[:, 1],
                         -np.sin(th) * s[:, 0] + np.cos(th) * s[:, 1], s[:, 2]])
    # the truth has no height: the WLS height of the GSDC table (Google's median) is used
    gz = np.median(read_gsdc(dev).google_wls[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy(), axis=0)
    _, _, h = Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True).transform(*gz)
    x, y, z = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True).transform(
        tr["lon"].to_numpy(), tr["lat"].to_numpy(), np.full(len(t), h))
    rx = np.column_stack([x, y, z])
    res = corrected_pseudorange(t) - np.linalg.norm(s - rx, axis=1)
    res = res - pd.Series(res).groupby(t["gps_time_ns"]).transform("median").to_numpy()  # one clock
    d = pd.DataFrame({"c": t["constellation"], "abs_m": np.abs(res), "sigma_m": t["pseudorange_sigma_m"]})
    g = d.groupby("c").median()
    assert g.loc["C", "abs_m"] > 1.5 * g.loc["C", "sigma_m"]   # BeiDou: errors above its claim
    assert g.loc["R", "abs_m"] < 0.5 * g.loc["R", "sigma_m"]   # GLONASS: errors below its claim


def test_defaults_of_a_2021_table_and_of_a_log(shared_data, tmp_path):
    """No C/N0 in the 2021 layout: claimed sigma, one clock.  The same 2022 rows as a
    GnssLogger log with a navigation file: the log defaults (sigma, per-constellation clocks)."""
    derived, = _need(shared_data, f"{D2021}/Pixel4_derived.csv")
    assert gsdc_wls_defaults(gsdc_observables(derived).table) == {"weights": "sigma", "clocks": "single"}
    dev, nav = _need(shared_data, f"{D2022}/device_gnss.csv", "gnss/rinex/nav/brdc1190.21n")
    lines = dev.read_text().splitlines()
    hdr = lines[0].split(",")
    n = hdr.index("ArrivalTimeNanosSinceGpsEpoch") - 1  # the GnssLogger Raw columns
    log = tmp_path / "gnss_log.txt"
    log.write_text("\n".join(["# Version: v3.0.0.0 Platform: 11 Manufacturer: Google Model: Pixel",
                              "# Raw," + ",".join(hdr[1:1 + n])]
                             + ["Raw," + ",".join(ln.split(",")[1:1 + n]) for ln in lines[1:]]) + "\n")
    r = _run(log, nav=nav)
    assert (r.params["weights"], r.params["clocks"]) == ("sigma", "constellation")
    explicit = _run(log, nav=nav, weights="sigma", clocks="constellation")
    np.testing.assert_array_equal(r.fixes["wls_all"]["lat_deg"], explicit.fixes["wls_all"]["lat_deg"])
