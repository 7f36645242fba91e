"""``gisvis simulate`` CLI: thin wrapper, same result as the Python API."""

from click.testing import CliRunner

from gisvis.cli.main import cli
from gisvis.sample import campus_stations
from gisvis.gnss.readers.android import read_android
from gisvis.simulate.scenario import simulate_session


def test_cli_writes_the_api_session(sample_dir, tmp_path):
    st = {s["station_id"]: s for s in campus_stations()}["HR1"]
    dsm = str(sample_dir / "campus_dsm.tif")
    args = ["simulate", dsm, "--x", str(st["x_m"]), "--y", str(st["y_m"]), "--duration-s", "3", "--seed", "2",
            "-o", str(tmp_path / "out"), "--quiet"]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output
    api = simulate_session(dsm, (st["x_m"], st["y_m"]), duration_s=3, seed=2)
    assert (tmp_path / "out" / "gnss_log.txt").read_text() == api.log_text
    assert len(read_android(tmp_path / "out" / "gnss_log.txt").raw) == len(api.raw)
    # existing outputs: one-line error, exit 1
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 1 and "Error:" in r.output and "--overwrite" in r.output
    assert CliRunner().invoke(cli, args + ["--overwrite"]).exit_code == 0


def test_cli_bad_input(sample_dir, tmp_path):
    r = CliRunner().invoke(cli, ["simulate", str(sample_dir / "campus_dsm.tif"), "--x", "0", "--y", "0",
                                 "--duration-s", "2", "-o", str(tmp_path / "o"), "--quiet"])
    assert r.exit_code == 1 and "outside the DSM" in r.output
