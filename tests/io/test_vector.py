"""gisvis.io.vector, the one GeoPackage / GeoJSON writer, and the three file defects it fixed.

References are independent of the writer: pyogrio / sqlite3 read the files back, pyproj
reprojects the coordinates, the shoelace formula gives ring orientation.
"""

from __future__ import annotations

import json
import sqlite3
import xml.etree.ElementTree as ET

import geopandas as gpd
import numpy as np
import pandas as pd
import pyogrio
import pytest
import shapely
from click.testing import CliRunner
from pyproj import Transformer
from shapely import LineString, Point, Polygon

from gisvis.errors import InputNotFoundError, OutputExistsError
from gisvis.grid import Grid, to_crs
from gisvis.io.raster import write_raster
from gisvis.io.vector import (geojson_text, gpkg_writer, read_gpkg_provenance, write_geojson,
                              write_gpkg)

CRS = "EPSG:28992"
X0, Y0 = 85000.0, 447500.0
RECORD = {"software": "gisvis test", "params": {"a": 1}, "inputs": []}


def _layers():
    # a clockwise square (the writer must turn it counter-clockwise in GeoJSON)
    cw = Polygon([(X0, Y0), (X0, Y0 + 10), (X0 + 10, Y0 + 10), (X0 + 10, Y0)])
    return {
        "station": gpd.GeoDataFrame({"station_id": ["s1", "s2"], "svf": [0.5, np.nan]},
                                    geometry=[Point(X0, Y0, 1.5), Point(X0 + 5, Y0, 2.0)], crs=CRS),
        "skymask_footprint": gpd.GeoDataFrame({"station_id": ["s1"]}, geometry=[cw], crs=CRS),
        "skyline": gpd.GeoDataFrame({"station_id": ["s1"]},
                                    geometry=[LineString([(X0, Y0, 1), (X0 + 1, Y0, 2)])], crs=CRS),
        "notes": pd.DataFrame({"k": ["x", "y"], "v": [1, 2]}),  # attribute table
        "other": gpd.GeoDataFrame({"v": [1]}, geometry=[Point(X0, Y0)], crs=CRS),  # no style
    }


def _styles(path):
    con = sqlite3.connect(path)
    try:
        return {t: (q, d) for t, q, d in con.execute(
            "SELECT f_table_name, styleQML, useAsDefault FROM layer_styles")}
    finally:
        con.close()


# --------------------------------------------------------------------------- GeoPackage

def test_gpkg_round_trip_with_provenance_and_styles(tmp_path):
    p = write_gpkg(tmp_path / "a.gpkg", _layers(), provenance_record=RECORD)
    listed = dict(pyogrio.list_layers(p))
    assert listed == {"station": "Point Z", "skymask_footprint": "Polygon",
                      "skyline": "LineString Z", "notes": None, "other": "Point",
                      "layer_styles": None}
    st = pyogrio.read_dataframe(p, layer="station")
    assert st["station_id"].tolist() == ["s1", "s2"] and st["svf"].iloc[0] == 0.5
    assert np.isnan(st["svf"].iloc[1])
    assert shapely.equals(st.geometry.iloc[0], Point(X0, Y0, 1.5))
    assert pyogrio.read_dataframe(p, layer="notes")["v"].tolist() == [1, 2]
    for t in ("station", "skymask_footprint", "skyline", "notes", "other"):
        assert read_gpkg_provenance(p, t) == [RECORD]
    styles = _styles(p)
    assert set(styles) == {"station", "skymask_footprint", "skyline"}  # the known layers
    for qml, default in styles.values():
        assert default == 1 and ET.fromstring(qml).tag == "qgis"


def test_provenance_of_a_missing_or_foreign_file(tmp_path):
    with pytest.raises(InputNotFoundError, match="no.gpkg: no such file"):
        read_gpkg_provenance(tmp_path / "no.gpkg")  # was sqlite3's 'unable to open database file'
    (tmp_path / "t.txt").write_text("not a GeoPackage\n")
    assert read_gpkg_provenance(tmp_path / "t.txt") == []
    assert [q.name for q in tmp_path.iterdir()] == ["t.txt"]  # read-only: nothing created


def test_gpkg_no_clobber_overwrite_and_append(tmp_path):
    p = write_gpkg(tmp_path / "a.gpkg", {"station": _layers()["station"]})
    before = p.read_bytes()
    with pytest.raises(OutputExistsError):
        write_gpkg(p, {"station": _layers()["station"]})
    assert p.read_bytes() == before
    write_gpkg(p, {"station": _layers()["station"].iloc[:1]}, overwrite=True)
    assert len(pyogrio.read_dataframe(p, layer="station")) == 1
    write_gpkg(p, {"station": _layers()["station"], "other": _layers()["other"]}, append=True,
               provenance_record=RECORD)
    assert len(pyogrio.read_dataframe(p, layer="station")) == 3
    assert set(_styles(p)) == {"station"}  # styling twice keeps one row per layer
    assert read_gpkg_provenance(p, "other") == [RECORD]
    assert [q.name for q in tmp_path.iterdir()] == ["a.gpkg"]  # no temporary file left


def test_a_failed_gpkg_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError):
        with gpkg_writer(tmp_path / "a.gpkg") as w:
            w.write("station", _layers()["station"])
            raise RuntimeError("disk full")
    assert list(tmp_path.iterdir()) == []


def test_gpkg_writer_streams_arrow_batches(tmp_path):
    import pyarrow as pa

    schema = pa.schema([pa.field("station_id", pa.string()), pa.field("geom", pa.binary())])
    pts = [Point(X0 + i, Y0, 0.0) for i in range(5)]
    batches = [pa.record_batch([pa.array(["a", "b"]), pa.array(shapely.to_wkb(pts[:2]))],
                               schema=schema),
               pa.record_batch([pa.array(["c", "d", "e"]), pa.array(shapely.to_wkb(pts[2:]))],
                               schema=schema)]
    with gpkg_writer(tmp_path / "b.gpkg", provenance_record=RECORD) as w:
        w.write("station", _layers()["station"])
        w.write_arrow("barrier_points", pa.RecordBatchReader.from_batches(schema, batches),
                      geometry_type="Point Z", crs=CRS)
    got = pyogrio.read_dataframe(tmp_path / "b.gpkg", layer="barrier_points")
    assert got["station_id"].tolist() == list("abcde")
    assert got.crs.to_epsg() == 28992
    np.testing.assert_array_equal(got.geometry.x, [X0 + i for i in range(5)])
    assert set(_styles(tmp_path / "b.gpkg")) == {"station", "barrier_points"}
    assert read_gpkg_provenance(tmp_path / "b.gpkg", "barrier_points") == [RECORD]


# --------------------------------------------------------------------------- GeoJSON

def _signed_area(ring):
    x, y = np.asarray(ring)[:, 0], np.asarray(ring)[:, 1]
    return 0.5 * float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))


def test_geojson_is_rfc7946_wgs84_named_after_the_file(tmp_path):
    layers = _layers()
    del layers["notes"]
    p = write_geojson(tmp_path / "skymasks.geojson", layers, provenance_record=RECORD)
    fc = json.loads(p.read_text())
    assert fc["type"] == "FeatureCollection" and "crs" not in fc
    assert fc["name"] == "skymasks"  # not the temporary file's ".skymasks.<random>.partial"
    assert fc["gisvis"] == RECORD
    assert [f["properties"]["layer"] for f in fc["features"]] == \
        ["station", "station", "skymask_footprint", "skyline", "other"]
    t = Transformer.from_crs(CRS, "EPSG:4326", always_xy=True)
    lon, lat, _ = t.transform(X0, Y0, 1.5)  # a Point Z goes through the 3-D pipeline
    s1, s2 = fc["features"][:2]
    assert s1["geometry"]["coordinates"][:2] == pytest.approx([lon, lat], abs=1e-12)
    assert s1["properties"] == {"layer": "station", "station_id": "s1", "svf": 0.5}
    assert "svf" not in s2["properties"]  # null attributes are left out
    ring = fc["features"][2]["geometry"]["coordinates"][0]
    assert _signed_area(ring) > 0  # exterior counter-clockwise (RFC 7946 3.1.6)
    native = np.asarray(layers["skymask_footprint"].geometry.iloc[0].exterior.coords)
    want = np.column_stack(t.transform(native[:, 0], native[:, 1]))
    assert {tuple(np.round(c, 12)) for c in ring} == {tuple(np.round(c, 12)) for c in want}


def test_geojson_drop_columns_and_no_clobber(tmp_path):
    layers = {"station": _layers()["station"]}
    text = geojson_text(layers, drop_columns=("svf",))
    assert all("svf" not in f["properties"] for f in json.loads(text)["features"])
    p = write_geojson(tmp_path / "a.geojson", layers)
    with pytest.raises(OutputExistsError):
        write_geojson(p, layers)
    write_geojson(p, layers, overwrite=True, drop_columns=("svf",))
    assert "svf" not in p.read_text()


# --------------------------------------------------------------------------- the fixed defects

def _masks():
    from gisvis.skymask import SkyMask

    out = []
    for i in range(2):
        az = np.arange(0.0, 360.0, 10.0)
        d = np.full(az.shape, 15.0)
        a = np.radians(az)
        x0, y0 = X0 + 40 * i, Y0
        out.append(SkyMask(az, np.full(az.shape, 20.0), d, x0 + d * np.sin(a), y0 + d * np.cos(a),
                           np.full(az.shape, 8.0), np.zeros(az.shape, bool), (x0, y0, 1.5), CRS,
                           {"step_deg": 10.0, "north": "grid"}, f"s{i}"))
    return out


def test_demo_skymask_geojson_has_its_name_and_the_stations(tmp_path):
    from gisvis.demo import _gpkg_to_geojson
    from gisvis.skymask import write_skymasks_gpkg

    gpkg = write_skymasks_gpkg(_masks(), tmp_path / "skymasks.gpkg")
    _gpkg_to_geojson(gpkg, tmp_path / "skymasks.geojson", False)
    fc = json.loads((tmp_path / "skymasks.geojson").read_text())
    assert fc["name"] == "skymasks"
    kinds = pd.Series([f["properties"]["layer"] for f in fc["features"]]).value_counts().to_dict()
    assert kinds == {"skymask_footprint": 2, "skymask_glyph": 2, "station": 2}
    st = [f for f in fc["features"] if f["properties"]["layer"] == "station"]
    assert [f["properties"]["station_id"] for f in st] == ["s0", "s1"]
    assert fc["gisvis"]["software"].startswith("gisvis")


def _dsm(tmp_path):
    a = np.zeros((80, 80))
    a[:, 50] = 10.0  # a wall east of the stations
    return write_raster(tmp_path / "dsm.tif", a, Grid(X0 - 40, Y0 + 40, 1.0, 80, 80, to_crs(CRS)))


def test_horizon_point_gpkg_carries_qgis_styles(tmp_path):
    from gisvis.cli.main import cli

    out = tmp_path / "p.gpkg"
    r = CliRunner().invoke(cli, ["horizon", "point", str(_dsm(tmp_path)), "--x", str(X0 + 0.5),
                                 "--y", str(Y0 + 0.5), "--max-distance-m", "30", "-o", str(out),
                                 "--quiet"])
    assert r.exit_code == 0, r.output
    assert set(_styles(out)) == {"skymask_footprint", "skymask_glyph", "skyline",
                                 "barrier_points", "station"}


def test_horizon_batch_gpkg_carries_qgis_styles(tmp_path):
    from gisvis.batch.horizons import horizon_batch

    st = pd.DataFrame({"station_id": ["a", "b"], "x_m": [X0 + 0.5, X0 - 5.5],
                       "y_m": [Y0 + 0.5, Y0 + 3.5]})
    out = tmp_path / "b.gpkg"
    horizon_batch(_dsm(tmp_path), st, out, crs=CRS, max_distance_m=30.0, progress=False,
                  layers="all")
    assert set(_styles(out)) == {"skymask_footprint", "skymask_glyph", "skyline",
                                 "barrier_points", "station"}
    assert len(pyogrio.read_dataframe(out, layer="barrier_points")) == 2 * 360
    assert read_gpkg_provenance(out, "barrier_points")[0]["software"].startswith("gisvis")


def test_horizon_csv_sidecar_leaves_a_position_summary_alone(tmp_path):
    from gisvis.skymask import read_skymask

    m = _masks()[0]
    summary = tmp_path / "run.json"  # what `gisvis position -o run.gpkg` writes
    summary.write_text('{"format": "gisvis-position"}')
    m.write(tmp_path / "run.csv")
    assert summary.read_text() == '{"format": "gisvis-position"}'
    assert (tmp_path / "run.skymask.json").is_file()
    assert read_skymask(tmp_path / "run.csv") == m
    with pytest.raises(OutputExistsError, match="run.csv"):  # not advice to delete run.json
        m.write(tmp_path / "run.csv")


def test_old_stem_json_sidecars_are_still_read(tmp_path):
    from gisvis.skymask import read_skymask

    m = _masks()[0]
    m.write(tmp_path / "old.csv")
    (tmp_path / "old.skymask.json").rename(tmp_path / "old.json")  # the name before 0.2
    assert read_skymask(tmp_path / "old.csv") == m


def test_geojson_leaves_binary_columns_out():
    """A compact sky mask's profile BLOB has no GeoJSON form: the column stays out."""
    import json

    import geopandas as gpd
    from shapely import Point

    from gisvis.io.vector import geojson_text

    gdf = gpd.GeoDataFrame({"station_id": ["a", "b"], "profile": [b"\x00\x01", b"\x02"],
                            "svf": [0.5, 0.25]}, geometry=[Point(0, 0), Point(1, 1)],
                           crs="EPSG:4326")
    fc = json.loads(geojson_text({"skymask_footprint": gdf}))
    props = [f["properties"] for f in fc["features"]]
    assert props == [{"layer": "skymask_footprint", "station_id": "a", "svf": 0.5},
                     {"layer": "skymask_footprint", "station_id": "b", "svf": 0.25}]
