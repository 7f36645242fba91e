"""Batch commands: ``gisvis position batch``, ``gisvis shadow-match batch``, ``gisvis dem build --streamed``.

Each compares its output with an independent run (the per-session API /
single-session command / the in-memory DEM build), in-process and on a
dask cluster, and checks exit codes and one-line errors.
"""

import json
import logging

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from gisvis.cli.main import cli
from gisvis.pipelines.position import run_position
from gisvis.io.raster import read_raster

distributed = pytest.importorskip("distributed")

SESSION = "tall_buildings"


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0", silence_logs=logging.ERROR,
                                  env={"NUMBA_NUM_THREADS": "1"}) as c:
        yield c


@pytest.fixture(scope="module")
def session(sample_dir):
    d = sample_dir / "sessions" / SESSION
    t = pd.read_csv(d / "truth.csv")
    return d, sample_dir / "campus_dsm.tif", (t["x_m"].mean(), t["y_m"].mean(), t["h_m"].mean())


@pytest.fixture(scope="module")
def reference(tmp_path_factory, session):
    """run_position on the session alone (the truth the batch must reproduce)."""
    d, dsm, truth = session
    out = tmp_path_factory.mktemp("cli_ref") / f"{SESSION}.gpkg"
    run_position(d / "gnss_log.txt.gz", nav=d / "nav.rnx.gz", dsm=dsm, truth=truth,
                 truth_crs="EPSG:5186", station_id=SESSION, output=out, quiet=True)
    return _numbers(out.with_suffix(".json"))


def _numbers(path):
    d = json.loads(path.read_text())
    d.pop("timings_s")
    d.pop("provenance")  # names the log path, which differs between folder and CSV
    return d


def _one_error_line(res):
    lines = res.output.strip().splitlines()
    assert res.exit_code == 1 and lines[-1].startswith("Error: ") and "Traceback" not in res.output
    return lines[-1]


def test_position_batch_csv_with_a_failing_session(tmp_path, session, reference):
    d, dsm, (tx, ty, tz) = session
    csv = tmp_path / "sessions.csv"
    pd.DataFrame({"session_id": [SESSION, "broken"],
                  "log": [d / "gnss_log.txt.gz", "no_such_log.txt"],
                  "nav": [d / "nav.rnx.gz", ""], "truth_x": [tx, None], "truth_y": [ty, None],
                  "truth_z": [tz, None], "truth_crs": ["EPSG:5186", ""]}).to_csv(csv, index=False)
    out = tmp_path / "out"
    # the default --on-error fail: one error line that names the session and the option
    res = CliRunner().invoke(cli, ["position", "batch", str(csv), "--dsm", str(dsm), "-o",
                                   str(tmp_path / "stop")])
    err = _one_error_line(res)
    assert "session broken failed" in err and "no_such_log.txt" in err and "--on-error skip" in err
    res = CliRunner().invoke(cli, ["position", "batch", str(csv), "--dsm", str(dsm), "-o", str(out),
                                   "--on-error", "skip"])
    assert res.exit_code == 0, res.output
    assert "1 of 2 session(s) failed and were skipped" in res.output
    assert "failed broken: " in res.output and "no_such_log.txt" in res.output
    assert _numbers(out / f"{SESSION}.json") == reference
    summ = pd.read_csv(out / "sessions_summary.csv").set_index("session_id")
    assert list(summ["status"]) == ["done", "failed"]
    w = reference["solutions"]["wls_all"]
    assert summ.loc[SESSION, "wls_all_dd_m"] == pytest.approx(w["dd_m"], abs=1e-9)
    # --quiet: only the closing warning
    res = CliRunner().invoke(cli, ["position", "batch", str(csv), "--dsm", str(dsm), "-o", str(out),
                                   "--on-error", "skip", "--quiet"])
    assert res.exit_code == 0
    assert res.output.strip().splitlines() == [
        l for l in res.output.strip().splitlines() if l.startswith("Warning: 1 of 2")]
    # the old spelling still works, with one deprecation line
    res = CliRunner().invoke(cli, ["position", "batch", str(csv), "--dsm", str(dsm), "-o", str(out),
                                   "--errors", "continue", "--quiet"])
    assert res.exit_code == 0 and "--errors is deprecated; use --on-error" in res.output


def test_position_batch_on_scheduler_then_rerun_refused(tmp_path, sample_dir, session, reference,
                                                        cluster):
    d, dsm, _ = session
    folder = tmp_path / "sessions"
    folder.mkdir()
    (folder / SESSION).symlink_to(d, target_is_directory=True)
    out = tmp_path / "out"
    args = ["position", "batch", str(folder), "--dsm", str(dsm), "-o", str(out)]
    res = CliRunner().invoke(cli, [*args, "--executor", cluster.scheduler_address])
    assert res.exit_code == 0, res.output
    assert "deprecated" not in res.output
    assert "dask dashboard: http" in res.output and "1 sessions in 1 partitions" in res.output
    assert _numbers(out / f"{SESSION}.json") == reference
    # the batch is complete: a rerun without --overwrite would replace its outputs
    line = _one_error_line(CliRunner().invoke(cli, args))
    assert "already holds outputs" in line and "--overwrite" in line
    line = _one_error_line(CliRunner().invoke(cli, [*args, "--overwrite", "--workers", "2",
                                                    "--scheduler", "tcp://127.0.0.1:1"]))
    assert "at most one" in line


def test_position_single_session_still_a_command(tmp_path, session):
    d, dsm, _ = session
    res = CliRunner().invoke(cli, ["position", "--nav", str(d / "nav.rnx.gz"), str(d / "gnss_log.txt.gz"),
                                   "-o", str(tmp_path / "a.gpkg"), "--quiet"])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "a.json").read_text())["solutions"]["selected"] is None  # no DSM
    res = CliRunner().invoke(cli, ["position", "--help"])
    assert res.exit_code == 0 and "batch" in res.output


def test_shadow_match_batch_equals_single_command(tmp_path, session, cluster):
    d, dsm, _ = session
    fast = ["--half-width-m", "8", "--spacing-m", "2"]
    one = tmp_path / "one.tif"
    res = CliRunner().invoke(cli, ["shadow-match", str(d / "gnss_log.txt.gz"), "--nav",
                                   str(d / "nav.rnx.gz"), "--dsm", str(dsm), "-o", str(one), *fast])
    assert res.exit_code == 0, res.output
    csv = tmp_path / "s.csv"
    pd.DataFrame({"session_id": [SESSION], "log": [d / "gnss_log.txt.gz"],
                  "nav": [d / "nav.rnx.gz"]}).to_csv(csv, index=False)
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["shadow-match", "batch", str(csv), "--dsm", str(dsm), "-o", str(out),
                                   "--executor", cluster.scheduler_address, *fast])
    assert res.exit_code == 0, res.output
    a, ga = read_raster(one)
    b, gb = read_raster(out / f"{SESSION}.tif")
    assert ga == gb and np.array_equal(a, b, equal_nan=True)
    js = json.loads((out / f"{SESSION}.json").read_text())
    printed = res.output  # noqa: F841 (summary line)
    assert f"position {js['position']['x_m']:.3f} {js['position']['y_m']:.3f}" in \
        CliRunner().invoke(cli, ["shadow-match", str(d / "gnss_log.txt.gz"), "--nav",
                                 str(d / "nav.rnx.gz"), "--dsm", str(dsm), "-o", str(one),
                                 "--overwrite", *fast]).output
    line = _one_error_line(CliRunner().invoke(cli, ["shadow-match", "batch", str(csv), "-o",
                                                    str(tmp_path / "x")]))
    assert "no DSM" in line


def test_dem_build_streamed_equals_in_memory_build(tmp_path, sample_dir, cluster):
    laz = sample_dir / "campus.laz"
    ref = tmp_path / "ref.tif"
    assert CliRunner().invoke(cli, ["dem", "build", str(laz), "-o", str(ref), "--quiet"]).exit_code == 0
    a, ga = read_raster(ref)
    for extra in ([], ["--executor", cluster.scheduler_address]):
        out = tmp_path / f"s{len(extra)}.tif"
        res = CliRunner().invoke(cli, ["dem", "build", str(laz), "-o", str(out), "--streamed",
                                       "--tile-size-m", "50", "--buffer-m", "10", *extra])
        assert res.exit_code == 0, res.output
        assert "36 partitions" in res.output and ("dask dashboard" in res.output) == bool(extra)
        b, gb = read_raster(out)
        assert ga == gb and np.array_equal(a, b, equal_nan=True)
    line = _one_error_line(CliRunner().invoke(cli, ["dem", "build", str(laz), "-o",
                                                    str(tmp_path / "x.tif"), "--buffer-m", "5"]))
    assert "--buffer-m needs --streamed" in line
    line = _one_error_line(CliRunner().invoke(cli, ["dem", "build", str(laz), "-o",
                                                    str(tmp_path / "x.tif"), "--streamed",
                                                    "--workers", "1", "--scheduler", "tcp://h:1"]))
    assert "at most one" in line and not (tmp_path / "x.tif").exists()


def test_deprecated_executor_flags_warn_and_still_work(tmp_path, sample_dir):
    """--workers N is --executor processes:N (and --scheduler ADDR is --executor ADDR, see
    tests/batch/test_cli_distributed.py): one deprecation line on stderr, same result."""
    laz = sample_dir / "campus.laz"
    common = ["dem", "build", str(laz), "--streamed", "--tile-size-m", "100", "--quiet"]
    new = CliRunner().invoke(cli, [*common, "-o", str(tmp_path / "new.tif"),
                                   "--executor", "processes:1"])
    assert new.exit_code == 0, new.output
    assert "is deprecated; use --executor" not in new.stderr
    old = CliRunner().invoke(cli, [*common, "-o", str(tmp_path / "old.tif"), "--workers", "1"])
    assert old.exit_code == 0, old.output
    assert "--workers is deprecated; use --executor processes:N" in old.stderr
    a, ga = read_raster(tmp_path / "new.tif")
    b, gb = read_raster(tmp_path / "old.tif")
    assert ga == gb and np.array_equal(a, b, equal_nan=True)
    # without --streamed, --workers is build_dem's own process count: no warning
    res = CliRunner().invoke(cli, ["dem", "build", str(laz), "-o", str(tmp_path / "w.tif"),
                                   "--workers", "1", "--quiet"])
    assert res.exit_code == 0 and "is deprecated; use --executor" not in res.output
    line = _one_error_line(CliRunner().invoke(cli, ["dem", "build", str(laz), "-o",
                                                    str(tmp_path / "x.tif"), "--executor",
                                                    "processes:1"]))
    assert "--executor needs --streamed" in line
    line = _one_error_line(CliRunner().invoke(cli, ["dem", "build", str(laz), "-o",
                                                    str(tmp_path / "x.tif"), "--no-resume"]))
    assert "--no-resume needs --streamed" in line and not (tmp_path / "x.tif").exists()


def test_executor_flag_in_every_batch_help():
    for cmd in (["horizon", "batch"], ["position", "batch"], ["shadow-match", "batch"],
                ["dem", "build"]):
        res = CliRunner().invoke(cli, [*cmd, "--help"])
        assert res.exit_code == 0, res.output
        assert "--executor" in res.output and "in-process (default), processes:N, or" in \
            " ".join(res.output.split())
        assert "--scheduler" not in res.output  # the old spellings are hidden
        if cmd[0] != "dem":
            assert "--workers" not in res.output
