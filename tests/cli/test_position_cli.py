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
