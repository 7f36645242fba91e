"""``shadow_batch``: identical to the single-session ``gisvis shadow-match`` on every executor.

Truth: the ``gisvis shadow-match LOG`` command run on each session by itself
(its scores are tested against a brute-force reference in tests/test_shadow.py);
the batch must write the same score GeoTIFF (bit for bit) and position.
"""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import rasterio
from click.testing import CliRunner

import gisvis.batch.shadow_matches as SS
from gisvis.cli.main import cli
from gisvis.errors import CheckpointError, ParameterError
from gisvis.io.raster import read_raster
from gisvis.batch.shadow_matches import shadow_batch, work_dir_for

from scale_synth import SESSIONS

pytest.importorskip("distributed")

FAST = {"half_width_m": 8.0, "spacing_m": 2.0}   # 9 x 9 nodes: quick, still discriminating
FAST_CLI = ["--half-width-m", "8", "--spacing-m", "2"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory, sessions_dir, dsm):
    """The single-session CLI on each session: score array, tags, printed position."""
    out = tmp_path_factory.mktemp("shadow_ref")
    ref = {}
    for s in SESSIONS:
        d = sessions_dir / s
        tif = out / f"{s}.tif"
        r = CliRunner().invoke(cli, ["shadow-match", str(d / "gnss_log.txt.gz"), "--nav",
                                     str(d / "nav.rnx.gz"), "--dsm", str(dsm), "-o", str(tif),
                                     "--quiet", *FAST_CLI])
        assert r.exit_code == 0, r.output
        arr, grid = read_raster(tif)
        with rasterio.open(tif) as src:
            tags = src.tags()
        xy = [float(v) for v in r.output.split("position")[1].split()[:2]]
        t = pd.read_csv(d / "truth.csv")
        ref[s] = {"score": arr, "grid": grid, "tags": tags, "xy": xy,
                  "truth": (t["x_m"].mean(), t["y_m"].mean())}
    return ref


def assert_matches_reference(out_dir, reference):
    summ = pd.read_csv(out_dir / "shadow_summary.csv").set_index("session_id")
    assert sorted(summ.index) == sorted(reference)
    for s, ref in reference.items():
        arr, grid = read_raster(out_dir / f"{s}.tif")
        assert grid == ref["grid"] and np.array_equal(arr, ref["score"], equal_nan=True), s
        with rasterio.open(out_dir / f"{s}.tif") as src:
            assert src.tags()["x_m"] == ref["tags"]["x_m"] and src.tags()["y_m"] == ref["tags"]["y_m"]
        js = json.loads((out_dir / f"{s}.json").read_text())
        assert (js["position"]["x_m"], js["position"]["y_m"]) == pytest.approx(ref["xy"], abs=5e-4)
        assert js["n_best"] == int(ref["tags"]["n_best"])
        tx, ty = ref["truth"]
        assert js["error"]["dd_m"] == pytest.approx(np.hypot(js["position"]["x_m"] - tx,
                                                             js["position"]["y_m"] - ty))
        assert summ.loc[s, "x_m"] == js["position"]["x_m"] and summ.loc[s, "dd_m"] == pytest.approx(
            js["error"]["dd_m"])
    assert not work_dir_for(out_dir).exists()


def run(sessions, out, dsm, **kw):
    kw.setdefault("progress", False)
    return shadow_batch(sessions, out, dsm=dsm, **{**FAST, **kw})


def test_three_executors_equal_single_session_command(tmp_path, sessions_dir, dsm, reference,
                                                      client, cluster):
    s, table = run(sessions_dir, tmp_path / "inproc", dsm)
    assert list(table["status"]) == ["done", "done"] and s.n_computed == 2
    assert_matches_reference(tmp_path / "inproc", reference)
    s, _ = run(sessions_dir, tmp_path / "client", dsm, executor=client)
    assert s.n_workers == 2
    assert_matches_reference(tmp_path / "client", reference)
    run(sessions_dir, tmp_path / "addr", dsm, executor=cluster.scheduler_address)
    assert_matches_reference(tmp_path / "addr", reference)


def test_crash_then_rerun_and_changed_parameters(tmp_path, sessions_dir, dsm, reference,
                                                 monkeypatch):
    calls = []
    orig = SS._run_session

    def wrapped(spec, tif, params):
        calls.append(spec["session_id"])
        if len(calls) == 2 and crash[0]:
            raise KeyboardInterrupt("killed")
        return orig(spec, tif, params)
    crash = [True]
    monkeypatch.setattr(SS, "_run_session", wrapped)
    out = tmp_path / "o"
    with pytest.raises(KeyboardInterrupt):
        run(sessions_dir, out, dsm)
    first = calls[0]
    mtime = (out / f"{first}.tif").stat().st_mtime_ns
    with pytest.raises(CheckpointError, match="other parameters"):
        run(sessions_dir, out, dsm, mask_deg=20.0)
    crash[0] = False
    calls.clear()
    s, table = run(sessions_dir, out, dsm)
    assert calls == [c for c in SESSIONS if c != first] and s.resumed_partitions == 1
    assert (out / f"{first}.tif").stat().st_mtime_ns == mtime
    assert_matches_reference(out, reference)


def test_bad_arguments(tmp_path, sessions_dir, dsm):
    with pytest.raises(ParameterError, match="no DSM"):
        shadow_batch(sessions_dir, tmp_path / "x", progress=False)
    with pytest.raises(ParameterError, match="hgrid"):
        run(sessions_dir, tmp_path / "x", dsm, hgrid=1)
    with pytest.raises(ParameterError, match="unknown"):
        run(sessions_dir, tmp_path / "x", dsm, half_width=3)
    assert not Path(tmp_path / "x").exists()
