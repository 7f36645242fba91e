"""``gisvis gnss to-rinex``: the file equals the Python API's; errors are one line, exit 1."""

import pytest
from click.testing import CliRunner

from gisvis.cli.main import cli
from gisvis.gnss.readers.rinex_obs import read_rinex_obs
from gisvis.gnss.rinex_writer import rinex_obs_text


def invoke(*args):
    return CliRunner().invoke(cli, ["gnss", "to-rinex", *map(str, args)])


@pytest.fixture(scope="module")
def pixel6(shared_data):
    p = shared_data / "gnss" / "android" / "measurements" / "pixel6.txt"
    if not p.is_file():
        pytest.skip(f"{p} missing")
    return p


def _body(text):
    return [ln for ln in text.splitlines() if "PGM / RUN BY / DATE" not in ln]


def test_file_equals_api_and_the_line_says_what_was_written(pixel6, tmp_path):
    out = tmp_path / "p6.23o"
    r = invoke(pixel6, "-o", out, "--marker-name", "STAN")
    assert r.exit_code == 0, r.output
    text, res = rinex_obs_text(pixel6, marker_name="STAN")
    assert _body(out.read_text()) == _body(text)
    assert f"{res.n_epochs} epochs, {res.n_records} satellite records" in r.output
    assert "STAN" in next(ln for ln in text.splitlines() if "MARKER NAME" in ln)
    assert len(read_rinex_obs(out)) > 0


def test_filter_flag_reaches_the_reader(pixel6, tmp_path):
    out = tmp_path / "strong.obs"
    r = invoke(pixel6, "-o", out, "--min-cn0-dbhz", "35", "--quiet")
    assert r.exit_code == 0 and r.output == ""
    assert _body(out.read_text()) == _body(rinex_obs_text(pixel6, min_cn0_dbhz=35.0)[0])
    assert read_rinex_obs(out)["cn0_dbhz"].min() >= 35.0


def test_errors_are_one_line(pixel6, tmp_path):
    out = tmp_path / "x.obs"
    out.write_text("old")
    r = invoke(pixel6, "-o", out)
    assert r.exit_code == 1 and "exists" in r.output and "--overwrite" in r.output
    assert "Traceback" not in r.output and len(r.output.strip().splitlines()) == 1
    assert out.read_text() == "old"
    r = invoke(tmp_path / "missing.txt", "-o", tmp_path / "y.obs")
    assert r.exit_code == 1 and "not found" in r.output and "Traceback" not in r.output
    r = invoke(pixel6, "-o", tmp_path / "z.obs", "--min-cn0-dbhz", "99")
    assert r.exit_code == 1 and "no measurement row" in r.output
    assert not (tmp_path / "z.obs").exists()
