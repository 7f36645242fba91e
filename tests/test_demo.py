"""``gisvis demo`` end to end on the bundled sample, checked against independent recomputations.

The demo runs once (through the CLI, module-scoped); every test reads its outputs.
"""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from gisvis.cli.main import cli
from gisvis.demo import SESSION_ENVIRONMENTS, demo_outputs, run_demo
from gisvis.errors import OutputExistsError
from gisvis.sample import sample_paths
from gisvis.simulate.scenario import SCENARIOS
from report_html import parse_report

SESSIONS = Path(sample_paths()["laz"]).parent / "sessions"


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "out"
    res = CliRunner().invoke(cli, ["demo", "-o", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture(scope="module")
def summary(demo_dir):
    return json.loads((demo_dir / "demo_summary.json").read_text())


def _truth(env):
    t = pd.read_csv(SESSIONS / env / "truth.csv")
    return float(t["x_m"].mean()), float(t["y_m"].mean())


def test_every_listed_output_exists_and_summary_lists_them(demo_dir, summary):
    paths = demo_outputs(demo_dir)
    assert all(p.exists() for p in paths.values()), [str(p) for p in paths.values()
                                                     if not p.exists()]
    assert {k: Path(v) for k, v in summary["outputs"].items()} == \
        {k: p for k, p in paths.items() if k != "summary"}
    assert set(summary["sessions"]) == set(SESSION_ENVIRONMENTS)


def test_dsm_equals_build_dem_on_the_laz(demo_dir, tmp_path):
    from gisvis.dem.build import build_dem
    from gisvis.io.raster import read_raster

    ref = build_dem(sample_paths()["laz"], tmp_path / "ref.tif", res_m=0.5, method="tin",
                    max_edge_m=5.0, quiet=True)
    a, ga = read_raster(demo_dir / "campus_dsm.tif")
    b, gb = read_raster(ref)
    assert ga == gb
    np.testing.assert_array_equal(a, b)


def test_skymasks_equal_compute_horizon_at_the_stations(demo_dir, summary):
    from gisvis.horizon.sweep import compute_horizon
    from gisvis.sample import campus_stations
    from gisvis.skymask import read_skymasks

    masks = {m.station_id: m for m in read_skymasks(demo_dir / "skymasks.gpkg")}
    stations = campus_stations()
    assert set(masks) == {s["station_id"] for s in stations}
    svf = {s["station_id"]: s["svf"] for s in summary["stations"]}
    for s in stations:
        ref = compute_horizon(demo_dir / "campus_dsm.tif", s["x_m"], s["y_m"],
                              observer_height_m=s["height_m"], step_deg=1.0,
                              max_distance_m=300.0, mode="sector")
        m = masks[s["station_id"]]
        np.testing.assert_allclose(m.az_deg, ref.az_deg)
        np.testing.assert_allclose(m.el_deg, ref.el_deg, atol=1e-9, equal_nan=True)
        assert svf[s["station_id"]] == pytest.approx(ref.sky_view_factor(), abs=1e-9)


def _session_mean_xy(f):
    """The paper's session mean with pyproj alone: mean ECEF of the epochs -> map x, y.

    (Averaging in ECEF, not in the map plane, matters for fixes with large
    height errors: tens of centimetres in the tall-buildings session.)
    """
    from pyproj import Transformer

    to_ecef = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    to_map = Transformer.from_crs("EPSG:4978", "EPSG:5186", always_xy=True)
    ex, ey, ez = to_ecef.transform(f["lon_deg"].to_numpy(), f["lat_deg"].to_numpy(),
                                   f["h_m"].to_numpy())
    mx, my, _ = to_map.transform(np.mean(ex), np.mean(ey), np.mean(ez))
    return float(mx), float(my)


@pytest.mark.parametrize("env", SESSION_ENVIRONMENTS)
def test_session_accuracy_equals_recomputation_from_fixes(demo_dir, summary, env):
    import pyogrio

    e = summary["sessions"][env]
    assert e["station_id"] == SCENARIOS[env]
    fx = pyogrio.read_dataframe(demo_dir / env / "position.gpkg", layer="fixes")
    tx, ty = _truth(env)
    assert e["truth"]["x_m"] == pytest.approx(tx) and e["truth"]["y_m"] == pytest.approx(ty)
    dd = {}
    for sol in ("wls_all", "selected"):
        f = fx[fx["solution"] == sol]
        s = e["solutions"][sol]
        if not len(f):
            assert s is None  # e.g. too few selected satellites for any fix
            continue
        x, y = f["x_m"].to_numpy(), f["y_m"].to_numpy()
        err = np.hypot(x - tx, y - ty)
        mx, my = _session_mean_xy(f[~f["outlier"].astype(bool)])  # means leave outliers out
        assert s["dx_m"] == pytest.approx(mx - tx, abs=1e-3)
        assert s["dy_m"] == pytest.approx(my - ty, abs=1e-3)
        assert s["dd_m"] == pytest.approx(np.hypot(mx - tx, my - ty), abs=1e-3)
        assert s["err_2d_median_m"] == pytest.approx(np.median(err), abs=1e-3)
        assert s["err_2d_p95_m"] == pytest.approx(np.percentile(err, 95), abs=1e-3)
        assert s["n_epochs"] == len(f)
        dd[sol] = s["dd_m"]
    if len(dd) == 2:
        want = (dd["wls_all"] - dd["selected"]) / dd["selected"] * 100.0
        assert e["rate_of_improvement_pct"] == pytest.approx(want, rel=1e-9)
    else:
        assert e["rate_of_improvement_pct"] is None
    sv = pyogrio.read_dataframe(demo_dir / env / "position.gpkg", layer="sv_classes")
    assert e["selected"] == sv.loc[sv["final_class"] == "selected", "sv"].tolist()


@pytest.mark.parametrize("env", SESSION_ENVIRONMENTS)
def test_shadow_position_is_the_mean_of_the_max_score_nodes(demo_dir, summary, env):
    from gisvis.io.raster import read_raster

    sh = summary["sessions"][env].get("shadow")
    if sh is None:
        pytest.skip("gisvis.shadow not available")
    score, g = read_raster(demo_dir / env / "shadow_score.tif")
    best = np.isfinite(score) & (score >= np.nanmax(score) - 1e-3)  # float32 raster
    rows, cols = np.nonzero(best)
    x, y = g.xy(rows, cols)
    assert best.sum() == sh["n_best"]
    # Open sky leaves every candidate equally likely; the built-up scenes must not.
    assert sh["fallback"] == (env == "open_field")
    if sh["fallback"]:  # flat score surface: the initial position itself
        ini = summary["sessions"][env]["initial"]
        assert (sh["x_m"], sh["y_m"]) == (ini["x_m"], ini["y_m"])
        assert sh["fallback_reason"].startswith("flat score surface")
    else:
        assert sh["x_m"] == pytest.approx(np.mean(x), abs=1e-6)
        assert sh["y_m"] == pytest.approx(np.mean(y), abs=1e-6)
    tx, ty = _truth(env)
    assert sh["dd_m"] == pytest.approx(np.hypot(sh["x_m"] - tx, sh["y_m"] - ty))
    assert int(np.isfinite(score).sum()) == sh["n_candidates"]


def test_report_figures_and_tables_follow_the_geopackages(demo_dir, summary):
    import pyogrio

    doc = parse_report(demo_dir / "report.html")
    with_session = set(SCENARIOS.values())
    n_station_only = len([s for s in summary["stations"] if s["station_id"] not in with_session])
    # overview map + station-only sky plots + per session: sky plot, map, 4 signal figures
    assert len(doc.imgs) == 1 + n_station_only + 6 * len(SESSION_ENVIRONMENTS)
    assert all(s.startswith("data:image/png;base64,") for s in doc.imgs)
    finals = [(t, h) for c, t, h in doc.tables if "final" in c.split()]
    classes = [(t, h) for c, t, h in doc.tables if "classes" in c.split()]
    accs = [(t, h) for c, t, h in doc.tables if "accuracy" in c.split()]
    assert len(finals) == len(classes) == len(SESSION_ENVIRONMENTS)
    for env, (ft, fh), (ct, ch) in zip(SESSION_ENVIRONMENTS, finals, classes):
        assert env in fh and env in ch
        gpkg = demo_dir / env / "position.gpkg"
        sv = pyogrio.read_dataframe(gpkg, layer="sv_classes")
        selected = sv.loc[sv["final_class"] == "selected", "sv"].tolist()
        head, *rows = ft
        assert head == ["GPS", "GLO", "QZS", "BDS", "GAL"]
        cells = [c for r in rows for c in r if c]
        assert sorted(cells) == sorted(selected)  # each selected satellite once
        const = {"GPS": "G", "GLO": "R", "QZS": "J", "BDS": "C", "GAL": "E"}
        for j, col in enumerate(head):
            assert all(r[j].startswith(const[col]) for r in rows if r[j])
        # per-satellite table: one row per satellite, final classes as in the GeoPackage
        chead, *crows = ct
        assert [r[chead.index("sv")] for r in crows] == sv["sv"].tolist()
        assert [r[chead.index("final_class")] for r in crows] == sv["final_class"].tolist()
    assert len(accs) == len(SESSION_ENVIRONMENTS)
    for env, (t, h) in zip(SESSION_ENVIRONMENTS, accs):
        e = summary["sessions"][env]
        head, *rows = t
        assert head == ["", "X", "Y", "ΔX", "ΔY", "ΔD", "Rate of improvement"]
        by = {r[0]: r for r in rows}
        assert float(by["Truth"][1]) == pytest.approx(e["truth"]["x_m"], abs=1e-3)
        for sol, label in (("wls_all", "WLS"), ("selected", "SM technique")):
            if e["solutions"][sol] is None:
                assert label not in by or by[label][5] == ""
                continue
            assert float(by[label][5]) == pytest.approx(e["solutions"][sol]["dd_m"], abs=1e-3)
        if e["rate_of_improvement_pct"] is not None:
            assert by["SM technique"][6] == f"{e['rate_of_improvement_pct']:.0f}%"
        if e.get("shadow"):
            assert float(by["Shadow matching"][5]) == pytest.approx(e["shadow"]["dd_m"],
                                                                    abs=1e-3)


def test_rerun_without_overwrite_changes_nothing(demo_dir):
    before = {p: (p.stat().st_mtime_ns, p.stat().st_size) for p in demo_dir.rglob("*")}
    with pytest.raises(OutputExistsError, match="overwrite"):
        run_demo(demo_dir, quiet=True)
    after = {p: (p.stat().st_mtime_ns, p.stat().st_size) for p in demo_dir.rglob("*")}
    assert after == before


def test_cli_rerun_is_a_one_line_error(demo_dir):
    res = CliRunner().invoke(cli, ["demo", "-o", str(demo_dir), "--quiet"])
    assert res.exit_code == 1
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error:") and "overwrite" in lines[0]


def test_styles_match_the_position_layers(demo_dir):
    """Every styled GNSS layer has the field its QGIS style categorises by."""
    import sqlite3
    import xml.etree.ElementTree as ET

    import pyogrio

    gpkg = demo_dir / SESSION_ENVIRONMENTS[0] / "position.gpkg"
    con = sqlite3.connect(gpkg)
    try:
        rows = dict(con.execute("SELECT f_table_name, styleQML FROM layer_styles"))
    finally:
        con.close()
    spatial = {n for n, g in pyogrio.list_layers(gpkg) if g is not None}
    assert spatial <= set(rows)  # every map layer of the session is styled
    for table, qml in rows.items():
        attr = ET.fromstring(qml).find("renderer-v2").get("attr")
        if attr:
            cols = pyogrio.read_info(gpkg, layer=table)["fields"].tolist()
            assert attr in cols, (table, attr)
            values = set(pyogrio.read_dataframe(gpkg, layer=table, read_geometry=False)[attr])
            cats = {c.get("value") for c in ET.fromstring(qml).iter("category")}
            assert values <= cats, (table, values - cats)
    assert (demo_dir / SESSION_ENVIRONMENTS[0] / "shadow_score.qml").is_file() or \
        not (demo_dir / SESSION_ENVIRONMENTS[0] / "shadow_score.tif").is_file()


def test_skymask_geojson_is_named_and_holds_the_stations(demo_dir):
    """The README's promise: footprint, glyph and station features, the collection named
    ``skymasks`` (it carried the temporary file's name), the stations of the GeoPackage."""
    import pyogrio

    fc = json.loads((demo_dir / "skymasks.geojson").read_text())
    assert fc["name"] == "skymasks" and "partial" not in (demo_dir / "skymasks.geojson").read_text()
    layers = pd.Series([f["properties"]["layer"] for f in fc["features"]])
    gpkg_ids = pyogrio.read_dataframe(demo_dir / "skymasks.gpkg", layer="station",
                                      read_geometry=False)["station_id"].tolist()
    assert set(layers) == {"skymask_footprint", "skymask_glyph", "station"}
    assert [f["properties"]["station_id"] for f in fc["features"]
            if f["properties"]["layer"] == "station"] == gpkg_ids
    assert (layers == "skymask_footprint").sum() == len(gpkg_ids)
    assert (demo_dir / "skymasks.qml").is_file()  # style_outputs still styles it
