"""``gisvis position``: a thin wrapper; failures are one line, exit 1, no partial output."""

import json

import pandas as pd
import pytest
from click.testing import CliRunner

from gisvis.cli.main import cli


@pytest.fixture(scope="module")
def session(sample_dir):
    d = sample_dir / "sessions" / "tall_buildings"
    t = pd.read_csv(d / "truth.csv")
    return d, sample_dir / "campus_dsm.tif", (t["x_m"].mean(), t["y_m"].mean(), t["h_m"].mean())


def _outputs(out):
    return [out, out.with_suffix(".geojson"), out.with_suffix(".json")]


def test_position_writes_three_outputs_with_the_truth_errors(session, tmp_path):
    d, dsm, (tx, ty, th) = session
    out = tmp_path / "tb.gpkg"
    res = CliRunner().invoke(cli, ["position", str(d / "gnss_log.txt.gz"), "--nav", str(d / "nav.rnx.gz"),
                                   "--dsm", str(dsm), "--truth", f"{tx},{ty},{th}", "--mode", "sector",
                                   "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert all(p.is_file() for p in _outputs(out))
    js = json.loads(out.with_suffix(".json").read_text())
    w = js["solutions"]["wls_all"]
    assert w["dx_m"] == pytest.approx(w["mean_x_m"] - tx) and w["dy_m"] == pytest.approx(w["mean_y_m"] - ty)
    assert js["crs"] == "EPSG:5186" and js["provenance"]["params"]["mode"] == "sector"
    assert f"dD {w['dd_m']:.3f} m" in res.output                 # the report line
    # --quiet prints nothing; an existing output without --overwrite fails before any work
    res = CliRunner().invoke(cli, ["position", str(d / "gnss_log.txt.gz"), "--nav", str(d / "nav.rnx.gz"),
                                   "-o", str(out), "--quiet"])
    assert res.exit_code == 1 and "exists" in res.output and len(res.output.strip().splitlines()) == 1


@pytest.mark.parametrize("extra, message", [
    (["--initial", "350000,170000"], "outside"),          # station outside the DSM -> CoverageError
    (["--initial", "north"], "--initial"),
    (["--truth", "1,2,3,4"], "--truth"),
])
def test_failure_is_one_line_exit_1_and_leaves_no_output(session, tmp_path, extra, message):
    d, dsm, _ = session
    out = tmp_path / "bad.gpkg"
    res = CliRunner().invoke(cli, ["position", str(d / "gnss_log.txt.gz"), "--nav", str(d / "nav.rnx.gz"),
                                   "--dsm", str(dsm), "-o", str(out), "--quiet", *extra])
    assert res.exit_code == 1
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error:") and message in lines[0]
    assert "Traceback" not in res.output
    assert not any(p.exists() for p in _outputs(out))
    assert list(tmp_path.iterdir()) == []                         # no temporary leftovers either


# -- issue #17: filter flags, the drop line, bad lines, coordinates at the door ----------------
@pytest.fixture(scope="module")
def edited(sample_dir, tmp_path_factory):
    """low_rise with BiasUncertaintyNanos 500 ns in every 4th epoch, and a copy with a line cut."""
    from android_edit import edit_raw, raw_records, read_lines, write_lines

    d = sample_dir / "sessions" / "low_rise"
    lines = read_lines(d / "gnss_log.txt.gz")
    tmp = tmp_path_factory.mktemp("edited")
    raised = write_lines(tmp / "raised.txt", edit_raw(
        lines, "BiasUncertaintyNanos", lambda ep, f: 500.0 if ep % 4 == 0 else None))
    cut = list(lines)
    i = raw_records(lines)[1000][0]
    cut[i] = cut[i][:40]
    return d, raised, write_lines(tmp / "cut.txt", cut), i + 1


def test_filter_flag_warning_and_drop_line(edited, tmp_path):
    d, raised, _, _ = edited
    out = tmp_path / "r.gpkg"
    res = CliRunner().invoke(cli, ["position", str(raised), "--nav", str(d / "nav.rnx.gz"),
                                   "--max-bias-sigma-ns", "40", "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert "Warning: 75 of the log's 300 epochs" in res.output and "--max-bias-sigma-ns" in res.output
    assert "225/300 epochs kept" in res.output
    js = json.loads(out.with_suffix(".json").read_text())
    bias = next(f for f in js["drop_report"]["filters"] if f["parameter"] == "max_bias_sigma_ns")
    assert bias["epochs"] == 75 and bias["value"] == 40.0
    # the default keeps them all, silently
    res = CliRunner().invoke(cli, ["position", str(raised), "--nav", str(d / "nav.rnx.gz"),
                                   "-o", str(tmp_path / "d.gpkg")])
    assert res.exit_code == 0 and "Warning" not in res.output and "300/300 epochs kept" in res.output


def test_on_bad_lines(edited, tmp_path):
    d, _, cut, line = edited
    out = tmp_path / "c.gpkg"
    res = CliRunner().invoke(cli, ["position", str(cut), "--nav", str(d / "nav.rnx.gz"), "-o", str(out),
                                   "--quiet"])
    assert res.exit_code == 1 and f"cut.txt:{line}:" in res.output
    assert len(res.output.strip().splitlines()) == 1 and not out.exists()
    res = CliRunner().invoke(cli, ["position", str(cut), "--nav", str(d / "nav.rnx.gz"), "-o", str(out),
                                   "--on-bad-lines", "skip"])
    assert res.exit_code == 0, res.output
    assert "1 bad line(s) skipped" in res.output
    js = json.loads(out.with_suffix(".json").read_text())
    assert js["drop_report"]["bad_lines_skipped"] == 1
    assert js["provenance"]["params"]["on_bad_lines"] == "skip"


def test_truth_lat_lon_is_refused_in_one_line(session, tmp_path):
    from gisvis.geo import transform_xy

    d, dsm, (tx, ty, th) = session
    lon, lat = transform_xy(tx, ty, "EPSG:5186", "EPSG:4326")
    out = tmp_path / "t.gpkg"
    res = CliRunner().invoke(cli, ["position", str(d / "gnss_log.txt.gz"), "--nav", str(d / "nav.rnx.gz"),
                                   "--truth", f"{lat},{lon}", "--truth-crs", "EPSG:4326", "-o", str(out)])
    assert res.exit_code == 1
    assert "X,Y = lon,lat" in res.output and f"{lon:g},{lat:g} is inside" in res.output
    assert len(res.output.strip().splitlines()) == 1 and "Traceback" not in res.output
    assert not any(p.exists() for p in _outputs(out))
