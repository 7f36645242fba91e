"""QGIS styles: QML structure, raster ramps from the data, GeoPackage layer_styles, PyQGIS."""

import json
import shutil
import sqlite3
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from gisvis.grid import Grid, to_crs
from gisvis.io.raster import write_raster
from gisvis.io.styles import (FINAL_CLASSES, LAYER_STYLES, STYLE_NAME, known_layer, layer_qml,
                              raster_qml, style_gpkg, write_raster_qml)
from gisvis.viz.styles import style_outputs

RENDERERS = {"skymask_footprint": "singleSymbol", "skymask_glyph": "singleSymbol",
             "skyline": "singleSymbol", "barrier_points": "singleSymbol",
             "station": "singleSymbol", "fixes": "categorizedSymbol",
             "means": "categorizedSymbol", "session_means": "categorizedSymbol",
             "error_vectors": "categorizedSymbol", "truth": "singleSymbol",
             "initial_position": "singleSymbol", "satellites": "categorizedSymbol",
             "skymask_geojson": "categorizedSymbol"}
SYMBOL = {"polygon": "fill", "line": "line", "point": "marker"}


@pytest.mark.parametrize("kind", sorted(LAYER_STYLES))
def test_layer_qml_structure(kind):
    root = ET.fromstring(layer_qml(kind))
    assert root.tag == "qgis"
    r = root.find("renderer-v2")
    assert r.get("type") == RENDERERS[kind]
    syms = r.find("symbols").findall("symbol")
    assert syms and all(s.get("type") == SYMBOL[LAYER_STYLES[kind]] for s in syms)
    if r.get("type") == "categorizedSymbol":
        cats = r.find("categories").findall("category")
        assert len(cats) == len(syms)
        assert {c.get("symbol") for c in cats} == {s.get("name") for s in syms}
    geom = {"point": "0", "line": "1", "polygon": "2"}[LAYER_STYLES[kind]]
    assert root.find("layerGeometryType").text == geom


def _props(layer):
    return {p.get("k"): p.get("v") for p in layer.findall("prop")}


def test_semi_transparent_masks_and_arrows():
    for kind in ("skymask_footprint", "skymask_glyph"):
        lay = ET.fromstring(layer_qml(kind)).find(".//layer")
        alpha = int(_props(lay)["color"].split(",")[3])
        assert 0 < alpha < 200
    arrows = ET.fromstring(layer_qml("error_vectors")).findall(".//layer[@class='ArrowLine']")
    assert len(arrows) == 3  # one per known solution
    sats = ET.fromstring(layer_qml("satellites"))
    assert sats.find("renderer-v2").get("attr") == "final_class"
    assert [c.get("value") for c in sats.iter("category")] == ["selected", "excluded"]
    for kind in ("fixes", "means", "error_vectors"):
        assert ET.fromstring(layer_qml(kind)).find("renderer-v2").get("attr") == "solution"
    assert sats.find(".//text-style").get("fieldName") == "sv"
    fixes = ET.fromstring(layer_qml("fixes", values=["wls_all", "kalman"]))
    assert [c.get("value") for c in fixes.iter("category")] == \
        ["wls_all", "selected", "shadow", "kalman"]


def test_known_layer_names():
    assert known_layer("skymask_footprint") == "skymask_footprint"
    assert known_layer("batch_station") == "station"
    assert known_layer("error_vectors") == "error_vectors"
    assert known_layer("elevation") is None


def test_raster_qml_stretches_over_data(tmp_path):
    g = Grid(0.0, 10.0, 1.0, 10, 10, to_crs("EPSG:5186"))
    a = np.arange(100, dtype=float).reshape(10, 10) + 20.0
    a[0, 0] = np.nan
    tif = write_raster(tmp_path / "x_dsm.tif", a, g)
    qml = write_raster_qml(tif, "dsm")
    assert qml == tmp_path / "x_dsm.qml"
    rr = ET.parse(qml).getroot().find("pipe/rasterrenderer")
    assert rr.get("type") == "singlebandpseudocolor"
    items = [float(i.get("value")) for i in rr.iter("item")]
    assert items[0] == 21.0 and items[-1] == 119.0 and items == sorted(items)
    sh = rr.find("rastershader/colorrampshader")
    assert float(sh.get("minimumValue")) == 21.0 and float(sh.get("maximumValue")) == 119.0
    heat = ET.fromstring(raster_qml(0.0, 1.0, "score"))
    assert [i.get("color") for i in heat.iter("item")][0] != \
        [i.get("color") for i in ET.parse(qml).getroot().iter("item")][0]


def _layer_styles(path):
    con = sqlite3.connect(path)
    try:
        rows = con.execute("SELECT f_table_name, f_geometry_column, styleName, styleQML, "
                           "useAsDefault FROM layer_styles").fetchall()
        geoms = dict(con.execute("SELECT table_name, column_name FROM gpkg_geometry_columns"))
        contents = {r[0]: r[1] for r in con.execute(
            "SELECT table_name, data_type FROM gpkg_contents")}
    finally:
        con.close()
    return rows, geoms, contents


def test_style_gpkg_layer_styles(demo_run, tmp_path):
    gpkg = tmp_path / "skymasks.gpkg"
    shutil.copy(demo_run / "skymasks.gpkg", gpkg)
    styled = style_gpkg(gpkg)
    rows, geoms, contents = _layer_styles(gpkg)
    assert sorted(styled) == sorted(geoms)  # every sky mask layer is known
    assert contents["layer_styles"] == "attributes"
    for table, gcol, name, qml, default in rows:
        assert geoms[table] == gcol and name == STYLE_NAME and default == 1
        assert ET.fromstring(qml).find("renderer-v2").get("type") == RENDERERS[table]
    style_gpkg(gpkg)  # idempotent
    assert len(_layer_styles(gpkg)[0]) == len(rows)
    import pyogrio
    layers = dict(pyogrio.list_layers(gpkg))
    assert "layer_styles" in layers and layers["layer_styles"] is None
    import geopandas as gpd
    assert len(gpd.read_file(gpkg, layer="station")) == 6  # data untouched


def test_style_gnss_layers_with_extra_solutions(tmp_path):
    import geopandas as gpd
    from shapely import LineString, Point
    path = tmp_path / "gnss.gpkg"
    gpd.GeoDataFrame({"solution": ["wls_all", "ekf"]}, geometry=[Point(0, 0), Point(1, 1)],
                     crs="EPSG:5186").to_file(path, layer="fixes")
    gpd.GeoDataFrame({"solution": ["ekf"], "dd_m": [1.4]},
                     geometry=[LineString([(0, 0), (1, 1)])],
                     crs="EPSG:5186").to_file(path, layer="error_vectors", mode="a")
    gpd.GeoDataFrame({"x": [1]}, geometry=[Point(0, 0)], crs="EPSG:5186").to_file(
        path, layer="other", mode="a")
    assert sorted(style_gpkg(path)) == ["error_vectors", "fixes"]
    rows = {r[0]: r[3] for r in _layer_styles(path)[0]}
    vals = [c.get("value") for c in ET.fromstring(rows["fixes"]).iter("category")]
    assert "ekf" in vals and "wls_all" in vals


def test_style_outputs(demo_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(demo_run, run)
    done = style_outputs(run)
    assert set(Path(p).name for p in done) == {"skymasks.gpkg", "campus_dsm.tif",
                                               "skymasks.geojson"}
    assert (run / "campus_dsm.qml").is_file() and (run / "skymasks.qml").is_file()
    gj = ET.parse(run / "skymasks.qml").getroot()
    assert gj.find("renderer-v2").get("attr") == "layer"


def test_style_outputs_skips_json_that_is_no_feature_collection(demo_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(demo_run, run)
    (run / "list.geojson").write_text("[1, 2]")
    (run / "numbers.geojson").write_text('{"type": "FeatureCollection", "features": [1]}')
    done = style_outputs(run)
    assert set(Path(p).name for p in done) == {"skymasks.gpkg", "campus_dsm.tif",
                                               "skymasks.geojson"}
    assert not (run / "list.qml").exists() and not (run / "numbers.qml").exists()


# -- PyQGIS (system python), skipped where QGIS is not installed ---------------------------------
QGIS_PY = "/usr/bin/python3"


def _have_qgis():
    try:
        r = subprocess.run([QGIS_PY, "-c", "import qgis.core"], capture_output=True,
                           timeout=120)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0


@pytest.mark.slow
def test_qgis_opens_styled_outputs(demo_run, tmp_path):
    if not _have_qgis():
        pytest.skip("PyQGIS not available (apt-get install qgis python3-qgis)")
    import geopandas as gpd

    from gisvis.io.raster import read_raster
    run = tmp_path / "run"
    shutil.copytree(demo_run, run)
    style_outputs(run)
    probe = Path(__file__).with_name("qgis_probe.py")
    png = tmp_path / "qgis_map.png"
    env = {"QT_QPA_PLATFORM": "offscreen", "HOME": str(tmp_path), "PATH": "/usr/bin:/bin",
           "XDG_RUNTIME_DIR": str(tmp_path)}
    r = subprocess.run([QGIS_PY, str(probe), str(png), str(run / "skymasks.gpkg"),
                        str(run / "skymasks.geojson"), str(run / "campus_dsm.tif")],
                       capture_output=True, text=True, timeout=300, env=env)
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("JSON")]
    assert line, f"probe failed (rc {r.returncode}): {r.stderr[-2000:]}"
    rep = json.loads(line[0][4:])
    by = {(d["file"], d["layer"]): d for d in rep["layers"]}
    for layer, renderer in RENDERERS.items():
        if layer == "skymask_geojson" or ("skymasks.gpkg", layer) not in by:
            continue
        d = by[("skymasks.gpkg", layer)]
        assert d["valid"] and d["crs"] == "EPSG:5186"
        assert d["features"] == len(gpd.read_file(run / "skymasks.gpkg", layer=layer))
        assert d["renderer"] == renderer
    assert len([k for k in by if k[0] == "skymasks.gpkg"]) == 5
    # our styles, not QGIS's random defaults
    assert by[("skymasks.gpkg", "station")]["color"] == "#ffffd400"
    assert by[("skymasks.gpkg", "station")]["labels"] is True
    assert by[("skymasks.gpkg", "skymask_footprint")]["color"] == "#4656b4e9"
    gj = by[("skymasks.geojson", None)]
    assert gj["valid"] and gj["crs"] == "EPSG:4326" and gj["renderer"] == "categorizedSymbol"
    assert gj["attr"] == "layer" and gj["features"] == 12
    dsm = by[("campus_dsm.tif", None)]
    a, _ = read_raster(run / "campus_dsm.tif")
    assert dsm["valid"] and dsm["renderer"] == "singlebandpseudocolor"
    assert dsm["min"] == pytest.approx(np.nanmin(a)) and dsm["max"] == pytest.approx(np.nanmax(a))
    # the rendered map is not blank
    assert rep["nonwhite"] > 0.5 * rep["sampled"] and rep["colours"] > 50
    import matplotlib.image as mpimg
    img = mpimg.imread(png)
    assert img[..., :3].std() > 0.05


def test_final_class_colours_are_the_figures():
    """io.styles cannot import viz (layer 10): its two class colours are checked here."""
    from gisvis.viz.figure import CLASS_COLORS
    assert FINAL_CLASSES["selected"][1] == CLASS_COLORS["selected"]
    assert FINAL_CLASSES["excluded"][1] == CLASS_COLORS["excluded by signal"]
