"""The gisvis Processing plugin, headless, through ``qgis_process.bin`` on the sample scene.

Each algorithm runs in QGIS (offscreen, a temporary profile); its outputs must open in
QGIS as valid layers with a CRS and equal what the ``gisvis`` CLI writes for the same
inputs, run here independently of the plugin (the CLI's own files are the reference).
Also: the two-step model (``data/dembuild_skymask.model3``), the CLI's error line as the
Processing error, progress reaching the feedback, Cancel leaving nothing behind, and the
``gisvis qgis package`` zip installed the way QGIS's *Install from ZIP* does it.

Skips cleanly where QGIS is not installed (``conftest.py``).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import geopandas as gpd
import numpy as np
import pandas as pd
import pyogrio
import pytest
from click.testing import CliRunner
from qgis_run import Qgis, gisvis_command

from gisvis.cli.main import cli
from gisvis.io.raster import read_raster
from gisvis.qgis_install import install_plugin, package_plugin

HERE = Path(__file__).resolve().parent
MODEL = HERE / "data" / "dembuild_skymask.model3"
ALGORITHMS = {"gisvis:dembuild", "gisvis:skymask", "gisvis:position", "gisvis:shadowmatch"}
SESSION = "high_rise"


def _cli(*args):
    r = CliRunner().invoke(cli, [str(a) for a in args])
    assert r.exit_code == 0, r.output
    return r.output


def _both_layers() -> list:
    """``--layers glyph`` where ``horizon batch`` writes only footprints by default."""
    r = CliRunner().invoke(cli, ["horizon", "batch", "--help"])
    return ["--layers", "glyph"] if "--layers" in r.output else []


def _layer(path, name=None):
    """A vector file's layer (its only non-style layer when ``name`` is None) as a GeoDataFrame."""
    if name is None:
        names = [n for n, _ in pyogrio.list_layers(path) if n != "layer_styles"]
        assert len(names) == 1, names
        name = names[0]
    return gpd.read_file(path, layer=name, engine="pyogrio")


def _same_features(got, ref, *, key="station_id"):
    """Same rows (matched by ``key``), same attributes, same geometry, same CRS."""
    got = got.sort_values(key).reset_index(drop=True)
    ref = ref.sort_values(key).reset_index(drop=True)
    assert got.crs == ref.crs
    cols = [c for c in ref.columns if c not in ("geometry", "fid")]
    assert sorted(c for c in got.columns if c != "fid") == sorted(ref.columns)
    pd.testing.assert_frame_equal(pd.DataFrame(got[cols]), pd.DataFrame(ref[cols]))
    assert all(a.equals_exact(b, 0.0) for a, b in zip(got.geometry, ref.geometry))


@pytest.fixture(scope="module")
def stations(sample_dir, tmp_path_factory):
    """The sample stations as point files: in the DSM's CRS and in WGS 84."""
    d = tmp_path_factory.mktemp("stations")
    df = pd.read_csv(sample_dir / "stations.csv")
    g = gpd.GeoDataFrame(df[["station_id", "environment"]],
                         geometry=gpd.points_from_xy(df.x_m, df.y_m), crs="EPSG:5186")
    g.to_file(d / "stations_5186.geojson", driver="GeoJSON")
    g.to_crs("EPSG:4326").to_file(d / "stations_4326.geojson", driver="GeoJSON")
    return {"5186": d / "stations_5186.geojson", "4326": d / "stations_4326.geojson",
            "table": df}


@pytest.fixture(scope="module")
def cli_dsm(sample_dir, tmp_path_factory):
    """``gisvis dem build`` of a window of the sample cloud at 1 m, with the DEM filters."""
    out = tmp_path_factory.mktemp("cli_dem") / "dsm.tif"
    _cli("dem", "build", sample_dir / "campus.laz", "-o", out, "--res-m", "1",
         "--classes", "2,5,6", "--max-edge-m", "12", "--bounds", "358700,177600,358850,177750",
         "--z-min", "50", "--z-max", "200", "--outlier-k", "8", "--outlier-std", "3", "--quiet")
    return out


def test_dembuild_equals_the_cli(qgis, sample_dir, cli_dsm, tmp_path):
    out = tmp_path / "dsm.tif"
    res = qgis.run("gisvis:dembuild", INPUT=sample_dir / "campus.laz", RES_M=1, CLASSES="2,5,6",
                   MAX_EDGE_M=12, BOUNDS="358700,358850,177600,177750",  # QGIS: x, x, y, y
                   Z_MIN=50, Z_MAX=200, OUTLIER_K=8, OUTLIER_STD=3, OUTPUT=out)
    assert Path(res["OUTPUT"]) == out
    a, ga = read_raster(out)
    b, gb = read_raster(cli_dsm)
    assert ga == gb and np.array_equal(a, b, equal_nan=True)
    (info,) = qgis.layers((out, "raster"))
    assert info["valid"] and info["crs"] == "EPSG:5186"
    assert (info["width"], info["height"]) == (a.shape[1], a.shape[0])
    assert info["renderer"] == "singlebandpseudocolor"  # QGIS loads the .qml beside it
    # the project's raster style beside it: the one `gisvis qgis style` writes for the CLI's
    _cli("qgis", "style", cli_dsm.parent, "--quiet")
    assert out.with_suffix(".qml").read_text() == cli_dsm.with_suffix(".qml").read_text()
    assert not list(tmp_path.glob(".*partial*"))


def test_skymask_equals_the_cli(qgis, sample_dir, stations, tmp_path):
    dsm = sample_dir / "campus_dsm.tif"
    fp, gl = tmp_path / "footprints.gpkg", tmp_path / "glyphs.gpkg"
    qgis.run("gisvis:skymask", DSM=dsm, STATIONS=stations["5186"], HEIGHT=1.5,
             MAX_DISTANCE=250, AZ_STEP=2, OUTPUT=fp, OUTPUT_GLYPHS=gl)
    ref = tmp_path / "cli.gpkg"
    _cli("horizon", "batch", dsm, stations["5186"], "-o", ref, "--observer-height-m", "1.5",
         "--max-distance-m", "250", "--step-deg", "2", "--quiet", *_both_layers())
    for got, layer in ((fp, "skymask_footprint"), (gl, "skymask_glyph")):
        g = _layer(got)
        assert len(g) == len(stations["table"])  # one feature per station
        assert {"station_id", "svf"} <= set(g.columns)
        _same_features(g, _layer(ref, layer))
    infos = qgis.layers((fp, "vector"), (gl, "vector"))
    assert all(i["valid"] and i["crs"] == "EPSG:5186" and i["count"] == 6 for i in infos)


def test_skymask_outputs_load_with_the_cli_styles(qgis, sample_dir, stations, tmp_path):
    dsm = sample_dir / "campus_dsm.tif"
    ref = tmp_path / "cli.gpkg"
    _cli("horizon", "batch", dsm, stations["5186"], "-o", ref, "--quiet", *_both_layers())
    params = {"DSM": str(dsm), "STATIONS": str(stations["5186"]),
              "OUTPUT": "TEMPORARY_OUTPUT", "OUTPUT_GLYPHS": "TEMPORARY_OUTPUT"}
    rec = qgis.helper("styled", qgis.plugins_dir, json.dumps(params), ref)
    assert rec["ok"]
    for name, got in rec["layers"].items():
        # loaded into the map, each output is drawn as QGIS draws the CLI's own layer
        assert got["post_processor"], name
        assert got["renderer"] == got["ref_renderer"] and got["opacity"] == got["ref_opacity"]


def test_skymask_reprojects_stations_to_the_dsm_crs(qgis, sample_dir, stations, tmp_path):
    dsm = sample_dir / "campus_dsm.tif"
    fp, gl = tmp_path / "fp.gpkg", tmp_path / "gl.gpkg"
    qgis.run("gisvis:skymask", DSM=dsm, STATIONS=stations["4326"], MAX_DISTANCE=250,
             AZ_STEP=2, OUTPUT=fp, OUTPUT_GLYPHS=gl)
    got = _layer(fp).set_index("station_id")
    truth = stations["table"].set_index("station_id")
    assert got.crs.to_epsg() == 5186
    # WGS 84 -> EPSG:5186 in QGIS lands on the table's coordinates (PROJ round trip, < 1 mm)
    assert np.allclose(got.loc[truth.index, "obs_x_m"], truth["x_m"], atol=1e-3, rtol=0)
    assert np.allclose(got.loc[truth.index, "obs_y_m"], truth["y_m"], atol=1e-3, rtol=0)
    ref = tmp_path / "cli.gpkg"
    _cli("horizon", "batch", dsm, sample_dir / "stations.csv", "-o", ref, "--max-distance-m",
         "250", "--step-deg", "2", "--quiet")
    ref_svf = _layer(ref, "skymask_footprint").set_index("station_id")["svf"]
    assert np.allclose(got.loc[ref_svf.index, "svf"], ref_svf, atol=0.01, rtol=0)


def test_position_equals_the_cli(qgis, sample_dir, tmp_path):
    d = sample_dir / "sessions" / SESSION
    dsm = sample_dir / "campus_dsm.tif"
    out = tmp_path / "plugin" / "pos.gpkg"
    run = qgis.run("gisvis:position", LOG=d / "gnss_log.txt.gz", NAV=d / "nav.rnx.gz", DSM=dsm,
                   MIN_CN0_DBHZ=25, OUTPUT=out, full=True)
    assert Path(run["results"]["SUMMARY"]) == out.with_suffix(".json")
    ref = tmp_path / "cli" / "pos.gpkg"
    ref.parent.mkdir()
    printed = _cli("position", d / "gnss_log.txt.gz", "--nav", d / "nav.rnx.gz", "--dsm", dsm,
                   "--min-cn0-dbhz", "25", "-o", ref)
    # the command's report lines are in the Processing log, the drop report among them
    report = [ln.strip() for ln in printed.splitlines() if ln.strip().startswith("measurements:")]
    assert report and "C/N0 below the floor" in report[0]
    assert report[0] in [ln.strip() for ln in run["log"]["info"]]
    names = [n for n, _ in pyogrio.list_layers(ref) if n != "layer_styles"]
    assert [n for n, _ in pyogrio.list_layers(out) if n != "layer_styles"] == names
    for name in names:
        a, b = gpd.read_file(out, layer=name), gpd.read_file(ref, layer=name)
        pd.testing.assert_frame_equal(pd.DataFrame(a.drop(columns="geometry", errors="ignore")),
                                      pd.DataFrame(b.drop(columns="geometry", errors="ignore")))
        if "geometry" in b:
            assert a.crs == b.crs and list(a.geometry.to_wkb()) == list(b.geometry.to_wkb())
    sa, sb = (json.loads(p.with_suffix(".json").read_text()) for p in (out, ref))
    assert sa["solutions"] == sb["solutions"] and sa["classification"] == sb["classification"]
    assert out.with_suffix(".geojson").is_file()
    spatial = [n for n, g in pyogrio.list_layers(out) if g is not None]
    infos = qgis.layers(*[(f"{out}|layername={n}", "vector") for n in spatial])
    assert all(i["valid"] and i["crs"] == "EPSG:5186" for i in infos), infos


def test_shadowmatch_equals_the_cli(qgis, sample_dir, tmp_path):
    d = sample_dir / "sessions" / SESSION
    dsm = sample_dir / "campus_dsm.tif"
    score, point = tmp_path / "score.tif", tmp_path / "estimate.gpkg"
    qgis.run("gisvis:shadowmatch", LOG=d / "gnss_log.txt.gz", NAV=d / "nav.rnx.gz", DSM=dsm,
             HALF_WIDTH_M=10, SPACING_M=2, OUTPUT=score, OUTPUT_POINT=point)
    ref = tmp_path / "cli_score.tif"
    printed = _cli("shadow-match", d / "gnss_log.txt.gz", "--nav", d / "nav.rnx.gz", "--dsm", dsm,
                   "--half-width-m", "10", "--spacing-m", "2", "-o", ref, "--quiet")
    a, ga = read_raster(score)
    b, gb = read_raster(ref)
    assert ga == gb and np.array_equal(a, b, equal_nan=True)
    x, y = (float(v) for v in re.search(r"position (\S+) (\S+)", printed).groups())
    est = _layer(point)
    assert len(est) == 1 and est.crs.to_epsg() == 5186
    assert (est.geometry[0].x, est.geometry[0].y) == (x, y) == (est["x_m"][0], est["y_m"][0])
    infos = qgis.layers((score, "raster"), (point, "vector"))
    assert all(i["valid"] and i["crs"] == "EPSG:5186" for i in infos)
    assert infos[0]["renderer"] == "singlebandpseudocolor"  # the score style beside it
    assert score.with_suffix(".qml").is_file()


def test_a_cli_error_is_the_processing_error(qgis, sample_dir, stations, tmp_path):
    dsm = sample_dir / "campus_dsm.tif"
    r = CliRunner().invoke(cli, ["horizon", "batch", str(dsm), str(stations["5186"]), "-o",
                                 str(tmp_path / "cli.gpkg"), "--step-deg", "7", "--quiet"])
    assert r.exit_code == 1
    (line,) = [ln for ln in r.output.splitlines() if ln.startswith("Error:")]
    fp = tmp_path / "fp.gpkg"
    p = qgis.process("run", "gisvis:skymask", "--", f"DSM={dsm}", f"STATIONS={stations['5186']}",
                     "AZ_STEP=7", f"OUTPUT={fp}", f"OUTPUT_GLYPHS={tmp_path / 'gl.gpkg'}",
                     check=False)
    assert p.returncode != 0
    assert line[len("Error:"):].strip() in p.stdout + p.stderr
    assert not fp.exists() and not (tmp_path / "gl.gpkg").exists()


def test_progress_reaches_the_feedback(qgis, sample_dir, tmp_path):
    d = sample_dir / "sessions" / SESSION
    params = {"LOG": str(d / "gnss_log.txt.gz"), "NAV": [str(d / "nav.rnx.gz")],
              "OUTPUT": str(tmp_path / "p.gpkg")}
    rec = qgis.helper("run", qgis.plugins_dir, "gisvis:position", json.dumps(params))
    assert rec["ok"], rec["errors"]
    p = rec["progress"]
    # the CLI's tqdm stages (8 of them) arrive as percentages, in order, ending at 100
    assert len({v for v in p if 0 < v < 100}) >= 3, p
    assert p == sorted(p) and p[-1] == 100


def test_cancel_kills_the_command_and_leaves_nothing(qgis, sample_dir, tmp_path):
    out = tmp_path / "dsm.tif"
    params = {"INPUT": str(sample_dir / "campus.laz"), "RES_M": 0.25, "OUTPUT": str(out)}
    rec = qgis.helper("run", qgis.plugins_dir, "gisvis:dembuild", json.dumps(params), "cancel")
    assert not rec["ok"]
    assert any("cancelled" in e for e in rec["errors"]), rec["errors"]
    assert not out.exists() and not list(tmp_path.iterdir())
    # the command's private folder is gone, and no process is left working in it
    work = Path(re.search(r"-o (\S+)", rec["commands"][0]).group(1)).parent
    assert work.name.startswith("gisvis_") and not work.exists()
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            assert str(work) not in cmdline.read_bytes().decode(errors="replace")
        except OSError:
            continue  # the process ended meanwhile


def test_the_executable_is_the_recorded_one_and_the_setting_changes_it(qgis_tools, sample_dir,
                                                                       tmp_path):
    # a profile of its own: the changed setting persists in it
    install_plugin("default", profiles_dir=tmp_path / "config" / "profiles",
                   executable=gisvis_command())
    qgis = Qgis(*qgis_tools, tmp_path / "config")
    params = {"INPUT": str(sample_dir / "campus.laz"), "RES_M": 5.0,
              "OUTPUT": str(tmp_path / "out" / "dsm.tif")}
    other = tmp_path / "other-gisvis"  # another command, set in the options page
    other.write_text('#!/bin/sh\necho "Error: other command ran: $1 $2" >&2\nexit 3\n')
    other.chmod(0o755)
    rec = qgis.helper("run", qgis.plugins_dir, "gisvis:dembuild", json.dumps(params),
                      f"exe={other}")
    # the setting's default is what install-plugin recorded: this environment's gisvis
    recorded = json.loads((qgis.plugins_dir / "gisvis_processing" / "gisvis.json").read_text())
    assert rec["setting"] == recorded["executable"] == gisvis_command()
    # changed, it is the command the algorithm runs, and its error line is the message
    assert rec["commands"][0].startswith(f"{other} dem build ")
    assert not rec["ok"] and "other command ran: dem build" in " ".join(rec["errors"])
    assert not (tmp_path / "out").exists()
    rec = qgis.helper("run", qgis.plugins_dir, "gisvis:dembuild", json.dumps(params))
    assert rec["setting"] == str(other)  # kept, as Processing's options keep it


def test_the_model_of_two_steps(qgis, sample_dir, stations, tmp_path):
    fp, gl = tmp_path / "footprints.gpkg", tmp_path / "glyphs.gpkg"
    r = qgis.process("--json", "run", MODEL, "--", f"cloud={sample_dir / 'campus.laz'}",
                     f"stations={stations['5186']}", f"skymask:footprints={fp}",
                     f"skymask:glyphs={gl}")
    assert set(json.loads(r.stdout)["results"]) >= {"skymask:footprints", "skymask:glyphs"}
    # the model's dembuild step is `gisvis dem build --res-m 2`, its skymask step the
    # default horizon batch: the same two commands run by hand
    dsm = tmp_path / "dsm.tif"
    _cli("dem", "build", sample_dir / "campus.laz", "-o", dsm, "--res-m", "2", "--quiet")
    ref = tmp_path / "cli.gpkg"
    _cli("horizon", "batch", dsm, stations["5186"], "-o", ref, "--quiet", *_both_layers())
    _same_features(_layer(fp), _layer(ref, "skymask_footprint"))
    _same_features(_layer(gl), _layer(ref, "skymask_glyph"))


def test_the_zip_installs_like_qgis_install_from_zip(qgis_tools, tmp_path):
    zip_path = package_plugin(tmp_path / "gisvis_processing.zip", executable=gisvis_command())
    q = Qgis(*qgis_tools, tmp_path / "config")
    got = q.helper("unzip", zip_path, q.plugins_dir)
    assert got["plugin"] == "gisvis_processing"
    assert {"__init__.py", "metadata.txt", "gisvis.json"} <= set(got["files"])
    q.process("plugins", "enable", "gisvis_processing")
    listing = json.loads(q.process("--json", "list").stdout)
    assert set(listing["providers"]["gisvis"]["algorithms"]) == ALGORITHMS
