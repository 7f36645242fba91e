"""gisvis.pipelines.position_layers: the GeoPackage / GeoJSON / JSON outputs of a positioning session."""

import json
import math
import warnings

import numpy as np
import pandas as pd
import pyogrio
import pytest
import shapely
from pyproj import CRS as PCRS
from pyproj import Transformer

from gisvis.errors import ParameterError
from gisvis.io.styles import known_layer
from gisvis.pipelines.position_layers import _USKY_LAYERS, SPATIAL_LAYERS, position_layers

# Written by every run with a DSM; the uncertainty-mask layers only with uncertainty_radius_m.
BASE_LAYERS = tuple(n for n in SPATIAL_LAYERS if n not in _USKY_LAYERS)
from gisvis.pipelines.position import run_position
from gisvis.skymask import DEFAULT_GLYPH_SCALE_M, read_gpkg_provenance

CRS = "EPSG:5186"


@pytest.fixture(scope="module")
def written(sample_dir, tmp_path_factory):
    d = sample_dir / "sessions" / "tall_buildings"
    t = pd.read_csv(d / "truth.csv")
    out = tmp_path_factory.mktemp("layers") / "tb.gpkg"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = run_position(d / "gnss_log.txt.gz", nav=d / "nav.rnx.gz", dsm=sample_dir / "campus_dsm.tif",
                         truth=(t["x_m"].mean(), t["y_m"].mean()), output=out, quiet=True)
    gj = json.loads(out.with_suffix(".geojson").read_text())
    layers = {name: pyogrio.read_dataframe(out, layer=name) for name, _ in pyogrio.list_layers(out)}
    return r, out, gj, layers


def _thinned_tracks(geo, step_s):
    """Brute force: per satellite, walk its epochs; keep the first of each step_s window
    (windows from the session start, epochs shifted by half the median interval) and the last."""
    ep = np.sort(geo["gps_time_ns"].unique())
    half = np.median(np.diff(ep)) / 2
    keep = []
    for sv, g in geo.groupby(geo["sv"].astype(str), sort=True):
        t = np.sort(g["gps_time_ns"].to_numpy())
        last_win = None
        for i, ti in enumerate(t):
            win = int((ti - ep[0] + half) // (step_s * 1e9))
            if win != last_win or i == len(t) - 1:
                keep.append((sv, int(ti)))
            last_win = win
    return keep


def _coords(geom):
    return np.asarray(shapely.get_coordinates(geom, include_z=False))


def test_every_layer_is_in_the_dsm_crs_with_the_expected_counts(written):
    r, out, _, L = written
    # layer_styles: the QGIS default styles the vector writer stores (gisvis.io.vector)
    expect = set(BASE_LAYERS) | {"classification", "sv_classes", "accuracy", "layer_styles"}
    assert set(L) == expect
    styled = set(L["layer_styles"]["f_table_name"])
    assert styled == {n for n in BASE_LAYERS if known_layer(n)} and "fixes" in styled
    for name in BASE_LAYERS:
        assert PCRS(L[name].crs) == PCRS(CRS), name
    assert len(L["station"]) == 1 and L["station"]["station_id"].iloc[0] == r.station["station_id"]
    assert len(L["truth"]) == 1 and len(L["initial_position"]) == 1
    assert sorted(L["means"]["solution"]) == ["selected", "wls_all"]
    for name in ("wls_all", "selected"):
        n_solved = int(np.isfinite(r.fixes[name]["x_ecef_m"]).sum())
        assert (L["fixes"]["solution"] == name).sum() == n_solved
    o = r.obs
    geo = o[np.isfinite(o["el_deg"]) & np.isfinite(o["az_deg"])]
    assert len(L["satellites"]) == len(_thinned_tracks(geo.drop_duplicates(["gps_time_ns", "sv"]), 10.0))
    assert len(L["barrier_points"]) == 360
    # the tables: Table 17 layout and the accuracy rows
    pd.testing.assert_frame_equal(L["classification"].reset_index(drop=True), r.final_table,
                                  check_dtype=False)
    assert list(L["accuracy"]["solution"]) == ["truth", "wls_all", "selected"]


def test_fix_errors_and_error_vectors(written):
    r, _, _, L = written
    tx, ty, _ = r.truth
    f = L["fixes"]
    assert np.allclose(f["err_2d_m"], np.hypot(f.geometry.x - tx, f.geometry.y - ty), atol=1e-6)
    ev = L["error_vectors"]
    m = L["means"].set_index("solution")
    for row in ev.itertuples():
        c = _coords(row.geometry)
        assert np.allclose(c[0], (tx, ty)) and np.allclose(c[-1], (m.loc[row.solution].geometry.x,
                                                                    m.loc[row.solution].geometry.y))
        assert row.dd_m == pytest.approx(math.dist(c[0], c[-1]), abs=1e-6)


def test_geojson_is_pyprojs_transform_of_the_geopackage(written):
    _, _, gj, L = written
    assert gj["type"] == "FeatureCollection" and "crs" not in gj
    assert gj["gisvis"]["software"].startswith("gisvis")
    tr = Transformer.from_crs(CRS, "EPSG:4326", always_xy=True)
    by_layer = {}
    for f in gj["features"]:
        by_layer.setdefault(f["properties"]["layer"], []).append(f)
    for name in BASE_LAYERS:
        feats = by_layer[name]
        assert len(feats) == len(L[name]), name
        for f, geom in zip(feats, L[name].geometry):
            if geom is None:
                assert f["geometry"] is None
                continue
            got = _coords(shapely.from_geojson(json.dumps(f["geometry"])))
            xy = _coords(geom)
            lon, lat = tr.transform(xy[:, 0], xy[:, 1])
            assert np.allclose(got, np.column_stack([lon, lat]), rtol=0, atol=1e-9), name
    # attributes survive (null ones left out)
    s = by_layer["means"][0]["properties"]
    assert s["solution"] == "wls_all" and s["n_epochs"] == L["means"]["n_epochs"].iloc[0]


def test_satellite_tracks_lie_on_the_glyph_projection(written):
    r, _, _, L = written
    s = L["satellites"]
    x0, y0 = r.station["x_m"], r.station["y_m"]
    dx, dy = s.geometry.x - x0, s.geometry.y - y0
    r_exp = DEFAULT_GLYPH_SCALE_M * (90 - np.clip(s["el_deg"], 0, 90)) / 90
    assert np.allclose(np.hypot(dx, dy), r_exp, atol=1e-6)
    ok = r_exp > 1e-3
    ang = np.degrees(np.arctan2(dx[ok], dy[ok])) % 360
    d = (ang - s["map_az_deg"][ok] + 180) % 360 - 180
    assert np.abs(d).max() < 1e-6
    # map azimuth = true azimuth + grid bearing of true north (independent: project points
    # 1 m north and south along the meridian; a central difference, error ~1e-10 deg)
    to_ll = Transformer.from_crs(CRS, "EPSG:4326", always_xy=True)
    to_xy = Transformer.from_crs("EPSG:4326", CRS, always_xy=True)
    lon, lat = to_ll.transform(x0, y0)
    (x1, x2), (y1, y2) = to_xy.transform([lon, lon], [lat + 1e-5, lat - 1e-5])
    conv = math.degrees(math.atan2(x1 - x2, y1 - y2))
    off = (s["map_az_deg"] - s["az_deg"] - conv + 180) % 360 - 180
    assert np.abs(off).max() < 1e-6
    # classification attributes come from the per-satellite table
    cls = r.sv_table.set_index("sv")
    for col in ("sky_class", "sig_class", "final_class"):
        assert (s[col].to_numpy() == cls.loc[s["sv"], col].to_numpy()).all()
    # the glyph layer uses the same projection: its vertices at r = scale (90 - el) / 90
    mask = r.skymask
    g = _coords(L["skymask_glyph"].geometry.iloc[0])[:-1]
    rg = DEFAULT_GLYPH_SCALE_M * (90 - np.clip(mask.el_deg, 0, 90)) / 90
    assert np.allclose(np.sort(np.hypot(g[:, 0] - x0, g[:, 1] - y0)), np.sort(rg), atol=1e-6)


def test_provenance_in_the_geopackage_and_json_summary(written):
    r, out, _, _ = written
    recs = read_gpkg_provenance(out, "fixes")
    assert len(recs) == 1 and recs[0]["format"] == "gisvis-position"
    assert recs[0]["params"]["corr_min"] == 0.4
    names = {i["name"]: i["sha256"] for i in recs[0]["inputs"]}
    assert set(names) == {"gnss_log.txt.gz", "nav.rnx.gz", "campus_dsm.tif"} and all(names.values())
    js = json.loads(out.with_suffix(".json").read_text())
    assert js["outputs"] == {"gpkg": "tb.gpkg", "geojson": "tb.geojson", "json": "tb.json"}
    assert js["truth"]["h_m"] is None                      # a 2D truth: NaN written as null
    assert js["solutions"]["selected"]["dh_m"] is None


def test_epoch_vectors_and_glyph_scale_options(written):
    r, _, _, _ = written
    L = position_layers(r, glyph_scale_m=20.0, epoch_vectors=True)
    n = len(L["fixes"])
    assert len(L["error_vectors"]) == 2 + n
    s = L["satellites"]
    r20 = np.hypot(s.geometry.x - r.station["x_m"], s.geometry.y - r.station["y_m"])
    assert np.allclose(r20, 20.0 * (90 - np.clip(s["el_deg"], 0, 90)) / 90, atol=1e-6)


def test_satellite_track_thinning(written):
    r, _, gj, L = written
    o = r.obs
    geo = o[np.isfinite(o["el_deg"]) & np.isfinite(o["az_deg"])].drop_duplicates(["gps_time_ns", "sv"])
    full = position_layers(r, track_step_s=None)["satellites"]
    assert len(full) == len(geo)                                    # one point per epoch and satellite
    per_s = position_layers(r, track_step_s=1.0)["satellites"]      # a 1 Hz log: every epoch too
    assert len(per_s) == len(geo)
    s = L["satellites"]                                             # written with the default 10 s
    got = list(zip(s["sv"], s["gps_time_ns"].astype(np.int64)))
    assert got == _thinned_tracks(geo, 10.0)
    assert 5 * len(s) < len(full)
    # a thinned point is the per-epoch point: same attributes and position
    f = full.set_index(["sv", "gps_time_ns"])
    sub = f.loc[list(zip(s["sv"], s["gps_time_ns"]))]
    assert np.allclose(sub.geometry.x.to_numpy(), s.geometry.x.to_numpy(), atol=1e-9)
    assert (sub["final_class"].to_numpy() == s["final_class"].to_numpy()).all()
    # the GeoJSON holds the same thinned layer
    assert sum(f["properties"]["layer"] == "satellites" for f in gj["features"]) == len(s)
    for bad in (0, -1.0, float("nan"), "x"):
        with pytest.raises(ParameterError):
            position_layers(r, track_step_s=bad)
