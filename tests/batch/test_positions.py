"""``position_batch``: identical to per-session run_position on every executor; crash-safe.

Truth: :func:`gisvis.pipelines.position.run_position` run on each session by itself
(its numbers are tested against the simulator's truth in tests/gnss/); the
batch must reproduce its ``OUT.json`` numbers and ``fixes`` layer exactly, and
its merged summary must carry the same means and the truth.csv mean.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyogrio
import pytest

import gisvis.batch.positions as SP
from gisvis.errors import (CheckpointError, InputNotFoundError, OutputExistsError,
                           ParameterError)
from gisvis.pipelines.position import run_position
from gisvis.batch.checkpoint import read_state
from gisvis.batch.positions import read_sessions, position_batch, work_dir_for

from scale_synth import SESSIONS, KillFirstTask

pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parents[2]
_VOLATILE = ("timings_s",)


def _numbers(js_path):
    d = json.loads(Path(js_path).read_text())
    for k in _VOLATILE:
        d.pop(k)
    return d


def _fixes(gpkg):
    return pyogrio.read_dataframe(gpkg, layer="fixes")


@pytest.fixture(scope="module")
def reference(tmp_path_factory, sessions_dir, dsm):
    """run_position on each session alone, with the truth from its truth.csv."""
    out = tmp_path_factory.mktemp("ref")
    ref = {}
    for s in SESSIONS:
        d = sessions_dir / s
        t = pd.read_csv(d / "truth.csv")
        truth = (t["x_m"].mean(), t["y_m"].mean(), t["h_m"].mean())
        g = out / f"{s}.gpkg"
        run_position(d / "gnss_log.txt.gz", nav=d / "nav.rnx.gz", dsm=dsm, truth=truth,
                     truth_crs="EPSG:5186", station_id=s, output=g, quiet=True)
        ref[s] = {"json": _numbers(g.with_suffix(".json")), "fixes": _fixes(g), "truth": truth}
    return ref


def assert_matches_reference(out_dir, reference):
    for s, ref in reference.items():
        got = _numbers(out_dir / f"{s}.json")
        assert got == ref["json"], s
        pd.testing.assert_frame_equal(_fixes(out_dir / f"{s}.gpkg"), ref["fixes"])
    summ = pd.read_csv(out_dir / "sessions_summary.csv").set_index("session_id")
    assert sorted(summ.index) == sorted(reference)  # each session exactly once
    for s, ref in reference.items():
        sol = ref["json"]["solutions"]
        assert summ.loc[s, "wls_all_mean_x_m"] == pytest.approx(sol["wls_all"]["mean_x_m"], abs=1e-9)
        assert summ.loc[s, "wls_all_dd_m"] == pytest.approx(sol["wls_all"]["dd_m"], abs=1e-9)
        assert (summ.loc[s, "truth_x_m"], summ.loc[s, "truth_y_m"]) == pytest.approx(
            ref["truth"][:2], abs=1e-6)
        if sol["selected"] is None:
            assert np.isnan(summ.loc[s, "selected_mean_x_m"])
    layer = pyogrio.read_dataframe(out_dir / "sessions_summary.gpkg", layer="wls_all")
    xy = {r.session_id: (r.geometry.x, r.geometry.y) for r in layer.itertuples()}
    for s, ref in reference.items():
        w = ref["json"]["solutions"]["wls_all"]
        assert xy[s] == pytest.approx((w["mean_x_m"], w["mean_y_m"]), abs=1e-6)
    assert not work_dir_for(out_dir).exists()


def run(sessions, out, dsm, **kw):
    kw.setdefault("progress", False)
    return position_batch(sessions, out, dsm=dsm, **kw)


def test_read_sessions_folder_and_csv(tmp_path, sessions_dir, reference):
    recs = {r["session_id"]: r for r in read_sessions(sessions_dir)}
    assert sorted(recs) == sorted(SESSIONS)
    for s in SESSIONS:
        assert recs[s]["truth"] == pytest.approx(reference[s]["truth"])
        assert recs[s]["truth_crs"] == "EPSG:5186" and recs[s]["nav"][0].endswith("nav.rnx.gz")
    csv = tmp_path / "s.csv"
    pd.DataFrame({"session_id": ["a", "b"], "log": [f"{SESSIONS[0]}/gnss_log.txt.gz"] * 2,
                  "nav": [f"{SESSIONS[0]}/nav.rnx.gz;extra.rnx", ""],
                  "truth_x": [1.0, None], "truth_y": [2.0, None]}).to_csv(csv, index=False)
    (tmp_path / SESSIONS[0]).symlink_to(sessions_dir / SESSIONS[0])
    a, b = read_sessions(csv)
    assert a["log"] == str(tmp_path / SESSIONS[0] / "gnss_log.txt.gz")  # relative to the CSV
    assert a["nav"] == [str(tmp_path / SESSIONS[0] / "nav.rnx.gz"), str(tmp_path / "extra.rnx")]
    assert a["truth"] == [1.0, 2.0] and b["truth"] is None and b["nav"] is None
    pd.DataFrame({"session_id": ["a", "a"], "log": ["x", "y"]}).to_csv(csv, index=False)
    with pytest.raises(Exception, match="duplicate session ids: a"):
        read_sessions(csv)


def test_in_process_equals_per_session_runs(tmp_path, sessions_dir, dsm, reference):
    s, table = run(sessions_dir, tmp_path / "out", dsm)
    assert list(table["status"]) == ["done", "done"] and s.executor == "in-process"
    assert s.n_items == s.n_partitions == s.n_computed == 2
    assert_matches_reference(tmp_path / "out", reference)


def test_dask_client_and_scheduler_equal_per_session_runs(tmp_path, sessions_dir, dsm, reference,
                                                          client, cluster):
    s, table = run(sessions_dir, tmp_path / "c", dsm, executor=client)
    assert set(table["status"]) == {"done"} and s.n_workers == 2
    assert os.getpid() not in s.worker_peak_rss_mb  # the workers ran the sessions
    assert_matches_reference(tmp_path / "c", reference)
    s, _ = run(sessions_dir, tmp_path / "a", dsm, executor=cluster.scheduler_address)
    assert s.executor == cluster.scheduler_address
    assert_matches_reference(tmp_path / "a", reference)


def test_worker_killed_mid_run(tmp_path, sessions_dir, dsm, reference, client):
    from distributed.diagnostics.plugin import WorkerPlugin

    marker = tmp_path / "killed"
    plugin = type("KillFirst", (KillFirstTask, WorkerPlugin), {})(str(marker))
    client.register_plugin(plugin, name=KillFirstTask.name)
    try:
        s, table = run(sessions_dir, tmp_path / "w", dsm, executor=client)
    finally:
        client.unregister_worker_plugin(KillFirstTask.name)
    assert marker.exists()  # a worker really died; dask ran its session elsewhere
    assert set(table["status"]) == {"done"} and s.n_computed == 2
    assert_matches_reference(tmp_path / "w", reference)
    client.wait_for_workers(2, timeout=60)


def _counting(monkeypatch, crash_on=None, write_then_crash=False):
    """Count _run_session calls; the ``crash_on``-th one is 'killed' (KeyboardInterrupt)."""
    calls = []
    orig = SP._run_session

    def wrapped(spec, gpkg, params):
        calls.append(spec["session_id"])
        if len(calls) == crash_on:
            if write_then_crash:  # killed after writing its outputs, before the manifest
                orig(spec, gpkg, params)
            raise KeyboardInterrupt("killed")
        return orig(spec, gpkg, params)
    monkeypatch.setattr(SP, "_run_session", wrapped)
    return calls


@pytest.mark.parametrize("write_then_crash", [False, True])
def test_crash_then_rerun_resumes(tmp_path, sessions_dir, dsm, reference, monkeypatch,
                                  write_then_crash):
    out = tmp_path / "o"
    calls = _counting(monkeypatch, crash_on=2, write_then_crash=write_then_crash)
    with pytest.raises(KeyboardInterrupt):
        run(sessions_dir, out, dsm)
    first = calls[0]
    man = read_state(work_dir_for(out))
    assert list(man["stations"]) == [first] and not (out / "sessions_summary.csv").exists()
    mtime = (out / f"{first}.json").stat().st_mtime_ns
    calls.clear()
    calls_after = _counting(monkeypatch)
    s, table = run(sessions_dir, out, dsm)
    assert calls_after == [c for c in SESSIONS if c != first]   # finished work not redone
    assert (out / f"{first}.json").stat().st_mtime_ns == mtime
    assert dict(zip(table["session_id"], table["status"])) == {
        first: "resumed", **{c: "done" for c in SESSIONS if c != first}}
    assert s.resumed_partitions == 1 and s.n_computed == 1
    assert_matches_reference(out, reference)


def test_client_killed_by_sigkill_then_rerun(tmp_path, sessions_dir, dsm, reference):
    out = tmp_path / "k"
    script = (
        "import sys, time\n"
        "from gisvis.batch import checkpoint as C\n"
        "orig = C.Checkpoint.record\n"
        "def slow(self, *a, **k):\n"
        "    orig(self, *a, **k); time.sleep(30)\n"
        "C.Checkpoint.record = slow\n"
        "from gisvis.batch.positions import position_batch\n"
        "position_batch(sys.argv[1], sys.argv[2], dsm=sys.argv[3], progress=False)\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen([sys.executable, "-c", script, str(sessions_dir), str(out), str(dsm)],
                         env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    work = work_dir_for(out)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and p.poll() is None:
            try:
                if read_state(work)["stations"]:
                    break
            except CheckpointError:
                pass
            time.sleep(0.05)
        assert p.poll() is None, "the batch ended before it could be killed"
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()
    done = list(read_state(work)["stations"])
    assert len(done) == 1
    mtime = (out / f"{done[0]}.json").stat().st_mtime_ns
    s, table = run(sessions_dir, out, dsm)
    assert s.resumed_partitions == 1 and s.n_computed == 1
    assert (out / f"{done[0]}.json").stat().st_mtime_ns == mtime
    assert_matches_reference(out, reference)


@pytest.mark.parametrize("damage", ["truncate_part", "edit_session_json"])
def test_corrupt_part_is_recomputed(tmp_path, sessions_dir, dsm, reference, monkeypatch, damage):
    out = tmp_path / "p"
    calls = _counting(monkeypatch, crash_on=2)
    with pytest.raises(KeyboardInterrupt):
        run(sessions_dir, out, dsm)
    first = calls[0]
    if damage == "truncate_part":
        part = next(work_dir_for(out).glob("session_*.json"))
        part.write_bytes(part.read_bytes()[:50])
    else:  # the session's own summary changed after it was recorded
        js = out / f"{first}.json"
        js.write_text(js.read_text().replace('"station_id"', '"station_id" ', 1))
    calls = _counting(monkeypatch)
    s, _ = run(sessions_dir, out, dsm)
    assert s.recomputed_partitions == 1 and sorted(calls) == sorted(SESSIONS)
    assert_matches_reference(out, reference)


def test_changed_parameters_invalidate_checkpoint(tmp_path, sessions_dir, dsm, monkeypatch):
    out = tmp_path / "x"
    _counting(monkeypatch, crash_on=2)
    with pytest.raises(KeyboardInterrupt):
        run(sessions_dir, out, dsm)
    monkeypatch.undo()
    with pytest.raises(CheckpointError, match="other parameters"):
        run(sessions_dir, out, dsm, mask_deg=10.0)
    s, table = run(sessions_dir, out, dsm, mask_deg=10.0, overwrite=True)
    assert s.resumed_partitions == 0 and s.n_computed == 2
    for sid in SESSIONS:
        assert json.loads((out / f"{sid}.json").read_text())["provenance"]["params"]["mask_deg"] == 10.0


def test_failing_session_recorded_and_retried(tmp_path, sessions_dir, dsm, reference, monkeypatch):
    sess = [{"session_id": SESSIONS[0], "log": sessions_dir / SESSIONS[0] / "gnss_log.txt.gz",
             "nav": sessions_dir / SESSIONS[0] / "nav.rnx.gz",
             "truth_x": reference[SESSIONS[0]]["truth"][0],
             "truth_y": reference[SESSIONS[0]]["truth"][1],
             "truth_z": reference[SESSIONS[0]]["truth"][2], "truth_crs": "EPSG:5186"},
            {"session_id": "broken", "log": tmp_path / "missing_log.txt"}]
    out = tmp_path / "f"
    s, table = run(sess, out, dsm, on_error="skip")
    t = table.set_index("session_id")
    assert t.loc[SESSIONS[0], "status"] == "done" and t.loc["broken", "status"] == "failed"
    assert "missing_log.txt" in t.loc["broken", "error"] and "\n" not in t.loc["broken", "error"]
    assert _numbers(out / f"{SESSIONS[0]}.json") == reference[SESSIONS[0]]["json"]
    summ = pd.read_csv(out / "sessions_summary.csv").set_index("session_id")
    assert summ.loc["broken", "status"] == "failed" and np.isnan(summ.loc["broken", "wls_all_mean_x_m"])
    assert work_dir_for(out).exists()              # kept: the failed session is not finished
    assert t.loc["broken", "error_type"] == "InputNotFoundError"
    # the failures table of the summary GeoPackage: the failed session and its reason
    fails = pyogrio.read_dataframe(out / "sessions_summary.gpkg", layer="failures")
    assert list(fails["item_id"]) == ["broken"] and "missing_log.txt" in fails["message"][0]
    assert list(fails["error_type"]) == ["InputNotFoundError"]
    calls = _counting(monkeypatch)
    s, table = run(sess, out, dsm, on_error="skip")  # the rerun tries only the failed one
    assert calls == ["broken"] and list(table["status"]) == ["resumed", "failed"]
    # the default, on_error="fail": the first failure stops the batch and names the session
    with pytest.raises(FileNotFoundError, match="session broken failed: .*--on-error skip"):
        run(sess, tmp_path / "g", dsm)
    assert (tmp_path / "g" / f"{SESSIONS[0]}.json").is_file()  # finished before it: kept


def test_existing_outputs_and_bad_arguments(tmp_path, sessions_dir, dsm):
    out = tmp_path / "e"
    out.mkdir()
    (out / f"{SESSIONS[1]}.json").write_text("{}")
    with pytest.raises(OutputExistsError, match="overwrite"):
        run(sessions_dir, out, dsm)
    assert sorted(p.name for p in out.iterdir()) == [f"{SESSIONS[1]}.json"]  # no work done
    with pytest.raises(ParameterError, match="executor must be"):
        run(sessions_dir, out, dsm, executor="127.0.0.1:8786")  # an address needs tcp://
    with pytest.raises(ParameterError, match="truth"):
        run(sessions_dir, out, dsm, truth=(1, 2))
    with pytest.raises(ParameterError, match="unknown"):
        run(sessions_dir, out, dsm, mask=3)
    with pytest.raises(ParameterError, match="on_error"):
        run(sessions_dir, out, dsm, on_error="ignore")
    with pytest.raises(InputNotFoundError, match="no_dsm.tif"):  # shared input: before any work
        run(sessions_dir, tmp_path / "n", tmp_path / "no_dsm.tif")
    assert not (tmp_path / "n").exists()


# -- moved from tests/pipelines/test_position.py with the in-process position_batch it tested --
CRS = "EPSG:5186"


@pytest.fixture(scope="module")
def ideal_session(sample_dir, tmp_path_factory):
    """A 6 s zero-noise, LOS-only simulated session at OF1 (the open field)."""
    from gisvis.simulate import simulate_session, write_session

    s = simulate_session(sample_dir / "campus_dsm.tif", (358770.0, 177665.0), phone="ideal",
                         reflections=False, duration_s=6, seed=3)
    d = tmp_path_factory.mktemp("sessions") / "of1"
    return s, write_session(s, d)


def test_batch_is_resumable(ideal_session, tmp_path, monkeypatch):
    """A rerun of an interrupted batch skips the finished session, recomputes one whose
    summary is gone, and a failing session is reported (or raised)."""
    s, p = ideal_session
    sessions = p["log"].parent.parent
    out = tmp_path / "out"

    def batch(src, dst, **kw):
        return position_batch(src, dst, output_crs=CRS, progress=False, **kw).table

    def interrupted_run():  # killed while merging the summary: the checkpoint stays
        with monkeypatch.context() as m:
            m.setattr(SP, "_write_summary", lambda *a, **k: (_ for _ in ()).throw(
                KeyboardInterrupt("killed")))
            with pytest.raises(KeyboardInterrupt):
                batch(sessions, out, overwrite=True)
        assert work_dir_for(out).exists()

    a = batch(sessions, out)
    assert list(a["status"]) == ["done"], a["error"].tolist()
    js = json.loads((out / "of1.json").read_text())
    assert js["truth"]["x_m"] == pytest.approx(s.truth["x_m"].mean())  # from the session's truth.csv
    assert js["crs"] == CRS
    assert js["solutions"]["wls_all"]["dd_m"] < 0.01
    interrupted_run()
    b = batch(sessions, out)
    assert list(b["status"]) == ["resumed"]                # finished: not run again
    interrupted_run()
    (out / "of1.json").unlink()                            # an interrupted session: no summary
    c = batch(sessions, out)
    assert list(c["status"]) == ["done"]
    bad = pd.DataFrame({"session_id": ["x"], "log": [str(tmp_path / "missing.txt")],
                        "nav": [str(p["nav"])]})
    bad.to_csv(tmp_path / "s.csv", index=False)
    f = batch(tmp_path / "s.csv", tmp_path / "bad", on_error="skip")
    assert list(f["status"]) == ["failed"] and "no such file" in f["error"].iloc[0]
    with pytest.raises(Exception, match="no such file"):
        batch(tmp_path / "s.csv", tmp_path / "bad2")
