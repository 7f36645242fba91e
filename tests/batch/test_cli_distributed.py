"""``gisvis horizon batch --scheduler/--workers``: same output as the API; one-line errors."""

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
                                 RD, "--max-distance", str(MAXD), "--chunk-size", "5",
                                 "--scheduler", cluster.scheduler_address, "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "dask dashboard: http" in r.output and "48 stations" in r.output
    api = horizon_batch(dsm_path, stations_csv, tmp_path / "api.gpkg", crs=RD,
                        max_distance_m=MAXD, progress=False)
    got = {m.station_id: m for m in read_skymasks(out)}
    assert got == {m.station_id: m for m in read_skymasks(api)}


def test_workers_and_scheduler_together_is_an_error(tmp_path, dsm_path, stations_csv):
    out = tmp_path / "x.gpkg"
    r = CliRunner().invoke(cli, ["horizon", "batch", str(dsm_path), str(stations_csv), "--crs",
                                 RD, "--workers", "2", "--scheduler", "tcp://127.0.0.1:1",
                                 "-o", str(out)])
    assert r.exit_code == 1 and r.output.startswith("Error: ") and "at most one" in r.output
    assert not out.exists()
