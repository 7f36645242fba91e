"""``gisvis horizon batch --executor`` (and the old --scheduler/--workers): same output as the API."""

import pytest
from click.testing import CliRunner

from gisvis.cli.main import cli
from gisvis.batch.horizons import horizon_batch
from gisvis.skymask import read_skymasks

from scale_synth import MAXD, RD

pytest.importorskip("distributed")


def test_batch_on_scheduler_equals_api(tmp_path, dsm_path, stations_csv, cluster):
    out = tmp_path / "cli.gpkg"
    r = CliRunner().invoke(cli, ["horizon", "batch", str(dsm_path), str(stations_csv), "--crs",
                                 RD, "--max-distance-m", str(MAXD), "--chunk-size", "5",
                                 "--scheduler", cluster.scheduler_address, "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "dask dashboard: http" in r.output and "48 stations" in r.output
    # --scheduler is the old spelling of --executor ADDRESS: it warns and still works
    assert "--scheduler is deprecated; use --executor tcp://HOST:PORT" in r.stderr
    api = horizon_batch(dsm_path, stations_csv, tmp_path / "api.gpkg", crs=RD,
                        max_distance_m=MAXD, progress=False)
    got = {m.station_id: m for m in read_skymasks(out)}
    assert got == {m.station_id: m for m in read_skymasks(api)}


def test_workers_and_scheduler_together_is_an_error(tmp_path, dsm_path, stations_csv):
    out = tmp_path / "x.gpkg"
    r = CliRunner().invoke(cli, ["horizon", "batch", str(dsm_path), str(stations_csv), "--crs",
                                 RD, "--workers", "2", "--scheduler", "tcp://127.0.0.1:1",
                                 "-o", str(out)])
    # the deprecation lines of the two old spellings, then the one error line
    lines = r.output.strip().splitlines()
    assert r.exit_code == 1 and lines[-1].startswith("Error: ") and "at most one" in lines[-1]
    assert lines[:-1] == ["--workers is deprecated; use --executor processes:N",
                          "--scheduler is deprecated; use --executor tcp://HOST:PORT"]
    assert not out.exists()
    for args in (["--executor", "processes:2", "--workers", "2"], ["--executor", "bogus"],
                 ["--executor", "processes:0"]):
        r = CliRunner().invoke(cli, ["horizon", "batch", str(dsm_path), str(stations_csv),
                                     "--crs", RD, *args, "-o", str(out)])
        assert r.exit_code == 1 and r.output.strip().splitlines()[-1].startswith("Error: ")
        assert "Traceback" not in r.output and not out.exists()
        assert ("at most one" if "--workers" in args else "processes") in r.output

