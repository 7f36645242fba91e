"""HTML report: embedded figures, the paper's table layouts, no external links, CLI, Chromium."""

import base64
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from gisvis.cli.main import cli
from gisvis.errors import InputFormatError, OutputExistsError
from gisvis.gnss.accuracy import rate_of_improvement
from gisvis.report import accuracy_table, build_report, scan_run
from report_html import parse_report

# Paper, YU1 (Table 18)

def _yu1_accuracy():
    acc = pd.DataFrame({"x_m": [358877.308, 358874.492], "y_m": [177813.031, 177812.228],
                        "dx_m": [2.373, -0.443], "dy_m": [0.509, -0.294],
                        "dd_m": [2.427, 0.532]}, index=["wls_all", "selected"])
    acc["rate_of_improvement_pct"] = [np.nan, rate_of_improvement(2.427, 0.532)]
    acc.index.name = "solution"
    return acc


SESSION = Path(__file__).resolve().parents[1] / "sample_dem" / "sessions" / "tall_buildings"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A run folder: DSM, a two-station sky-mask batch and one positioning session."""
    import pyogrio  # noqa: F401  (the session layers are read with it)

    from gisvis.gnss.observables import compute_observables, write_observables
    from gisvis.pipelines.position import run_position
    from gisvis.batch.horizons import horizon_batch
    from gisvis.sample import campus_stations, sample_paths

    run = tmp_path_factory.mktemp("run")
    dsm = run / "campus_dsm.tif"
    shutil.copy(sample_paths()["dsm"], dsm)
    st = pd.DataFrame([s for s in campus_stations() if s["station_id"] in ("TB1", "HR2")])
    horizon_batch(dsm, st, run / "skymasks.gpkg", crs="EPSG:5186", mode="sector",
                  progress=False)
    truth = pd.read_csv(SESSION / "truth.csv")
    sess = run / "tall_buildings"
    sess.mkdir()
    res = run_position(SESSION / "gnss_log.txt.gz", nav=SESSION / "nav.rnx.gz", dsm=dsm,
                       truth=(truth["x_m"].mean(), truth["y_m"].mean(), truth["h_m"].mean()),
                       truth_crs="EPSG:5186", output=sess / "position.gpkg", quiet=True,
                       station_id="TB1")
    obs = compute_observables(SESSION / "gnss_log.txt.gz", nav=SESSION / "nav.rnx.gz")
    write_observables(obs, sess / "observables.csv")
    try:
        from gisvis.shadow import shadow_match
    except ImportError:
        shadow_match = None
    if shadow_match is not None:
        sm = shadow_match(res.obs, dsm, (res.initial["x_m"], res.initial["y_m"]),
                          half_width_m=4.0, max_distance_m=100.0)
        sm.write_geotiff(sess / "shadow_score.tif")
    return run


def _layer(run, name):
    import pyogrio
    return pyogrio.read_dataframe(run / "tall_buildings" / "position.gpkg", layer=name)


def test_accuracy_table_layout():
    t = accuracy_table(_yu1_accuracy())
    assert t[""].tolist() == ["Truth", "WLS", "SM technique"]
    assert t.loc[0, "X"] == pytest.approx(358874.935) and t.loc[0, "Y"] == pytest.approx(177812.522)
    assert t["Rate of improvement"].tolist() == ["", "", "356%"]


def test_accuracy_table_from_the_geopackage_layer_layout():
    """The ``accuracy`` layer: a truth row, ``solution`` and ``rate_pct`` columns."""
    acc = _yu1_accuracy().rename(columns={"rate_of_improvement_pct": "rate_pct"}).reset_index()
    layer = pd.concat([pd.DataFrame({"solution": ["truth"], "x_m": [358874.935],
                                     "y_m": [177812.522]}), acc], ignore_index=True)
    t = accuracy_table(layer, extra={"shadow": {"x_m": 358875.935, "y_m": 177812.522}})
    assert t[""].tolist() == ["Truth", "WLS", "SM technique", "Shadow matching"]
    assert t.loc[2, "ΔD"] == pytest.approx(0.532) and t.loc[2, "Rate of improvement"] == "356%"
    assert t.loc[3, "ΔX"] == pytest.approx(1.0) and t.loc[3, "ΔD"] == pytest.approx(1.0)


def test_report_contents(run_dir, tmp_path):
    out = build_report(run_dir, tmp_path / "report.html")
    text = out.read_text(encoding="utf-8")
    doc = parse_report(out)
    # overview map + the HR2 sky plot + the session's sky plot, map and 4 signal figures
    assert len(doc.imgs) == 1 + 1 + 1 + 1 + 4
    for src in doc.imgs:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert all(link.startswith("data:") for link in doc.links)
    assert "http://" not in text and "https://" not in text and "<link" not in text
    assert "<script" not in text
    sv = _layer(run_dir, "sv_classes")
    selected = sv.loc[sv["final_class"] == "selected", "sv"].tolist()
    final = [t for c, t, _ in doc.tables if "final" in c.split()]
    assert len(final) == 1
    head, *rows = final[0]
    assert head == ["GPS", "GLO", "QZS", "BDS", "GAL"]
    assert sorted(c for r in rows for c in r if c) == sorted(selected)
    ft = _layer(run_dir, "classification").fillna("")
    assert rows == ft[head].astype(str).values.tolist()  # the layer, cell by cell
    classes = [t for c, t, _ in doc.tables if "classes" in c.split()][0]
    assert [r[0] for r in classes[1:]] == sv["sv"].tolist()
    acc = [t for c, t, _ in doc.tables if "accuracy" in c.split()][0]
    layer = _layer(run_dir, "accuracy").set_index("solution")
    labels = [r[0] for r in acc[1:]]
    assert labels[:3] == ["Truth", "WLS", "SM technique"]
    for row, sol in zip(acc[2:4], ("wls_all", "selected")):
        assert row[5] == f"{layer.loc[sol, 'dd_m']:.3f}"
        assert row[3] == f"{layer.loc[sol, 'dx_m']:.3f}"
    assert acc[3][6] == f"{layer.loc['selected', 'rate_pct']:.0f}%"
    if (run_dir / "tall_buildings" / "shadow_score.tif").is_file():
        assert labels[3] == "Shadow matching"


def test_report_needs_overwrite_and_content(run_dir, tmp_path):
    out = build_report(run_dir, tmp_path / "r.html")
    with pytest.raises(OutputExistsError):
        build_report(run_dir, out)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputFormatError, match="nothing to report"):
        build_report(empty, tmp_path / "e.html")


def test_scan_run_finds_outputs(run_dir):
    info = scan_run(run_dir)
    assert info["dsm"].name == "campus_dsm.tif" and info["score"] is None
    # station masks only from the batch; the session's own mask stays with the session
    assert sorted(m.station_id for m in info["masks"]) == ["HR2", "TB1"]
    (sess,) = info["sessions"]
    assert sess["name"] == "tall_buildings" and sess["station_id"] == "TB1"
    assert sess["observables"].name == "observables.csv"
    assert sess["mask"] is not None
    assert set(sess["layers"]) == {"sv_classes", "classification", "accuracy", "fixes", "means",
                                   "truth", "satellites"}
    assert len(sess["layers"]["fixes"]) == len(_layer(run_dir, "fixes"))


def test_session_skyplot_colours_tracks_by_final_class(run_dir):
    from matplotlib.colors import to_hex

    from gisvis.report import _run_figures
    from gisvis.viz.figure import CLASS_COLORS
    from gisvis.viz.skyplot import final_classes

    info = scan_run(run_dir)
    draw = {n: d for _, _, n, _, d in _run_figures(info)}["skyplot_tall_buildings"]
    fig = draw()
    sv = _layer(run_dir, "sv_classes")
    want = final_classes(sv)
    # independent: the class of each satellite from the layer's fields
    for _, r in sv.iterrows():
        if r["category"] == "common":
            assert want[r["sv"]] == "selected"
        elif r["category"] == "candidate":
            assert want[r["sv"]] == ("candidate accepted" if r["final_class"] == "selected"
                                     else "candidate rejected")
        else:
            assert want[r["sv"]] in ("excluded by signal", "below the mask")
    labels = {t.get_text(): to_hex(t.get_color()) for t in fig.axes[0].texts}
    for s, c in want.items():
        if s in labels:
            assert labels[s] == to_hex(CLASS_COLORS[c])
    assert len(labels) == _layer(run_dir, "satellites").query("el_deg >= 0")["sv"].nunique()


def test_cli_report(run_dir, tmp_path):
    out = tmp_path / "cli.html"
    runner = CliRunner()
    res = runner.invoke(cli, ["report", str(run_dir), "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert out.is_file() and "report:" in res.output
    res = runner.invoke(cli, ["report", str(run_dir), "-o", str(out)])
    assert res.exit_code == 1 and "Error:" in res.output and "exists" in res.output
    res = runner.invoke(cli, ["report", str(tmp_path / "nope"), "-o", str(tmp_path / "x.html")])
    assert res.exit_code == 1 and "Error:" in res.output


def test_run_figures_embedded_in_report_and_3d_scene(run_dir, tmp_path):
    import pyvista as pv

    from gisvis.report import write_run_figures
    run = tmp_path / "run"
    shutil.copytree(run_dir, run)
    written = write_run_figures(run, screenshot=False)
    assert {"map", "skyplot_HR2", "skyplot_tall_buildings", "map_tall_buildings",
            "signals_prc_std_tall_buildings", "signals_cn0_elevation_tall_buildings"} \
        <= set(written)
    for name, paths in written.items():
        for p in paths:
            assert p.is_file() and (p.suffix == ".vtm" or p.stat().st_size > 1000), p
    vtm = written["scene3d_TB1"][0]  # the session's station
    scene = pv.read(vtm)
    assert list(scene.keys()) == ["surface", "observer", "fan", "rays"]
    sats = _layer(run, "satellites")
    assert scene["rays"].n_cells == sats["sv"].nunique()  # one ray per tracked satellite
    # the report embeds the written PNGs byte for byte
    out = build_report(run, tmp_path / "r.html", figures=written)
    srcs = parse_report(out).imgs
    png = written["map_tall_buildings"][0].read_bytes()
    assert "data:image/png;base64," + base64.b64encode(png).decode("ascii") in srcs


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


@pytest.mark.slow
def test_chromium_renders_report(run_dir, tmp_path):
    exe = _chromium()
    if exe is None:
        pytest.skip("chromium not installed (apt-get install chromium)")
    out = build_report(run_dir, tmp_path / "report.html")
    png = tmp_path / "shot.png"
    with tempfile.TemporaryDirectory() as prof:
        subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                        "--no-first-run", "--disable-background-networking",
                        "--disable-component-update", "--disable-sync",
                        f"--user-data-dir={prof}", f"--screenshot={png}",
                        "--window-size=1280,2000", out.resolve().as_uri()],
                       capture_output=True, timeout=180)
    if not png.is_file():
        pytest.skip("chromium ran but wrote no screenshot (no usable headless mode)")
    import matplotlib.image as mpimg
    img = mpimg.imread(png)[..., :3]
    assert img.shape[:2] == (2000, 1280)
    assert img.std() > 0.1
    # the report's own blue heading rule and headings are on the page (not an error page)
    blue = np.all(np.abs(img - np.array([0, 114, 178]) / 255) < 0.08, axis=-1)
    assert blue.sum() > 500
    # and the embedded figures drew: many distinct colours
    q = (img[::4, ::4] * 31).astype(int)
    assert len(np.unique(q.reshape(-1, 3), axis=0)) > 200
