"""HTML report: embedded figures, the paper's table layouts, no external links, CLI, Chromium."""

import base64
import shutil
import subprocess
import tempfile
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from gisvis.cli.main import cli
from gisvis.errors import InputFormatError, OutputExistsError
from gisvis.gnss.accuracy import rate_of_improvement
from gisvis.gnss.classify import combine_with_skymask
from gisvis.report import accuracy_table, build_report, scan_run

# Paper, YU1 (Tables 17 and 18)
YU1_SELECTED = {"GPS": ["G10", "G12", "G15", "G20", "G23", "G24"], "GLO": ["R7"],
                "QZS": ["Q193", "Q194"], "BDS": ["B6", "B9", "B16", "B19", "B37"],
                "GAL": ["E19", "E21"]}
YU1_CANDIDATES = {"R7": 0.98, "B19": 0.99, "E19": 0.98}
YU1_EXCLUDED = ["G25", "B32"]  # sky-visible but not common


def _yu1_classes():
    svs = [s for col in YU1_SELECTED.values() for s in col] + YU1_EXCLUDED
    cl = pd.DataFrame({"sv": svs, "signal_visible": [s not in YU1_EXCLUDED for s in svs],
                       "signal_reason": ["" if s not in YU1_EXCLUDED else "Prc+C/N0"
                                         for s in svs]})
    predicted = [s for s in svs if s not in YU1_CANDIDATES]
    return combine_with_skymask(cl, predicted, candidate_corr=YU1_CANDIDATES)


def _yu1_accuracy():
    acc = pd.DataFrame({"x_m": [358877.308, 358874.492], "y_m": [177813.031, 177812.228],
                        "dx_m": [2.373, -0.443], "dy_m": [0.509, -0.294],
                        "dd_m": [2.427, 0.532]}, index=["wls_all", "selected"])
    acc["rate_of_improvement_pct"] = [np.nan, rate_of_improvement(2.427, 0.532)]
    acc.index.name = "solution"
    return acc


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    from gisvis.demo import run_demo

    run = tmp_path_factory.mktemp("run")
    run_demo(run, overwrite=True, quiet=True)
    comb = _yu1_classes()
    comb.to_csv(run / "classes_HR1.csv", index=False)
    _yu1_accuracy().to_csv(run / "accuracy_HR1.csv")
    rng = np.random.default_rng(0)
    rows = []
    for i, sv in enumerate(comb["sv"]):
        for t in range(10):
            rows.append({"sv": sv, "gps_time_ns": 10**18 + t * 10**9,
                         "az_deg": (i * 20.0 + t) % 360, "el_deg": 15.0 + 3 * i,
                         "cn0_dbhz": 40 + rng.normal(), "prc_mps": rng.normal(0, 0.1)})
    obs = pd.DataFrame(rows)
    obs[["sv", "gps_time_ns", "az_deg", "el_deg"]].to_csv(run / "tracks_HR1.csv", index=False)
    obs.drop(columns="az_deg").to_csv(run / "signals_HR1.csv", index=False)
    return run


class _Doc(HTMLParser):
    def __init__(self):
        super().__init__()
        self.imgs, self.links, self.tables = [], [], []
        self._table = None
        self._row = None
        self._cell = None
        self._cls = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for k in ("src", "href"):
            if k in a:
                self.links.append(a[k])
        if tag == "img":
            self.imgs.append(a.get("src", ""))
        elif tag == "table":
            self._table, self._cls = [], a.get("class", "")
        elif tag == "tr" and self._table is not None:
            self._row = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = ""

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append(self._cell)
            self._cell = None
        elif tag == "tr" and self._row is not None:
            self._table.append(self._row)
            self._row = None
        elif tag == "table" and self._table is not None:
            self.tables.append((self._cls, self._table))
            self._table = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data


def _parse(path):
    d = _Doc()
    d.feed(Path(path).read_text(encoding="utf-8"))
    return d


def test_accuracy_table_layout():
    t = accuracy_table(_yu1_accuracy())
    assert t[""].tolist() == ["Truth", "WLS", "SM technique"]
    assert t.loc[0, "X"] == pytest.approx(358874.935) and t.loc[0, "Y"] == pytest.approx(177812.522)
    assert t["Rate of improvement"].tolist() == ["", "", "356%"]


def test_report_contents(run_dir, tmp_path):
    out = build_report(run_dir, tmp_path / "report.html")
    text = out.read_text(encoding="utf-8")
    doc = _parse(out)
    # overview map + 6 sky plots + the HR1 fixes map + 4 signal figures
    assert len(doc.imgs) == 1 + 6 + 1 + 4
    for src in doc.imgs:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert all(link.startswith("data:") for link in doc.links)
    assert "http://" not in text and "https://" not in text and "<link" not in text
    assert "<script" not in text
    final = [t for c, t in doc.tables if "final" in c]
    assert len(final) == 1
    head, *rows = final[0]
    assert head == ["GPS", "GLO", "QZS", "BDS", "GAL"]
    assert len(rows) == 6  # the longest column (GPS) of Table 17, YU1
    for j, col in enumerate(head):
        assert [r[j] for r in rows if r[j]] == YU1_SELECTED[col]
    classes = [t for c, t in doc.tables if "classes" in c][0]
    assert len(classes) - 1 == 18  # 16 selected + G25, B32
    acc = [t for c, t in doc.tables if "accuracy" in c][0]
    assert [r[0] for r in acc[1:]] == ["Truth", "WLS", "SM technique"]
    assert acc[2][5] == "2.427" and acc[3][5] == "0.532" and acc[3][6] == "356%"
    # the demo summary's stations table
    stations = [t for c, t in doc.tables if t and t[0][:1] == ["station_id"]][0]
    assert len(stations) - 1 == 6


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
    assert sorted(m.station_id for m in info["masks"]) == \
        ["HR1", "HR2", "LR1", "LR2", "OF1", "TB1"]
    assert set(info["classes"]) == {"HR1"} and set(info["tracks"]) == {"HR1"}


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


def test_run_figures_and_3d_scene_in_report(run_dir, tmp_path):
    import pyvista as pv

    from gisvis.report import write_run_figures
    run = tmp_path / "run"
    shutil.copytree(run_dir, run)
    written = write_run_figures(run, screenshot=False)
    assert {"map", "skyplot_HR1", "map_HR1", "signals_prc_std_HR1"} <= set(written)
    for name, paths in written.items():
        for p in paths:
            assert p.is_file() and (p.suffix == ".vtm" or p.stat().st_size > 1000), p
    vtm = written["scene3d_HR1"][0]  # the station with tracks
    scene = pv.read(vtm)
    assert list(scene.keys()) == ["surface", "observer", "fan", "rays"]
    assert scene["rays"].n_cells == 18  # one ray per tracked satellite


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
