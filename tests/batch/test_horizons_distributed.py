"""Distributed horizon batch: identical across executors; survives killed workers/clients.

Truth: a clean in-process run (itself tested against whole-DSM single-station
sweeps in tests/horizon/test_batch.py) and, for the first test, compute_horizon
on the whole DSM in memory.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import gisvis.batch.horizons as B
from gisvis.errors import CheckpointError, ParameterError
from gisvis.grid import Grid, to_crs
from gisvis.horizon import compute_horizon
from gisvis.batch.horizons import horizon_batch, work_dir_for
from gisvis.io.raster import raster_window_writer
from gisvis.batch.checkpoint import read_state
from gisvis.skymask import read_skymasks

from scale_synth import GRID, MAXD, RD, KillFirstTask, scene

pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parents[2]
N_PARTS = []  # partitions of the clean run (filled by the `clean` fixture)


def run(dsm, stations, out, **kw):
    kw.setdefault("layers", "all")  # the full masks read back exactly
    kw.setdefault("crs", RD)
    kw.setdefault("max_distance_m", MAXD)
    kw.setdefault("chunk_size", 3)
    kw.setdefault("progress", False)
    return horizon_batch(dsm, stations, out, **kw)


def by_id(path):
    masks = read_skymasks(path)
    ids = [m.station_id for m in masks]
    assert len(ids) == len(set(ids)), "a station appears twice"
    return {m.station_id: m for m in masks}


def assert_same(got, ref):
    assert sorted(got) == sorted(ref)
    for sid, m in ref.items():
        g = got[sid]
        for k in ("az_deg", "el_deg", "dist_m", "x_m", "y_m", "z_m", "edge"):
            assert np.array_equal(getattr(g, k), getattr(m, k), equal_nan=True), (sid, k)
        assert g.observer == m.observer


@pytest.fixture(scope="module")
def clean(tmp_path_factory, dsm_path, stations_csv):
    out = tmp_path_factory.mktemp("clean") / "clean.gpkg"
    s = run(dsm_path, stations_csv, out)
    assert s.executor == "in-process" and s.n_computed == 48
    N_PARTS.append(s.n_partitions)
    return by_id(out)


def test_three_executors_identical(tmp_path, dsm_path, stations_csv, clean, client, cluster):
    st = pd.read_csv(stations_csv)
    whole = (scene(), GRID)
    for _, r in st.iloc[::12].iterrows():  # independent truth: whole DSM, one station
        ref = compute_horizon(whole, r.x, r.y, max_distance_m=MAXD, station_id=r.id)
        assert clean[r.id] == ref
    s1 = run(dsm_path, stations_csv, tmp_path / "client.gpkg", executor=client)
    assert_same(by_id(tmp_path / "client.gpkg"), clean)
    s2 = run(dsm_path, stations_csv, tmp_path / "addr.gpkg", executor=cluster.scheduler_address)
    assert_same(by_id(tmp_path / "addr.gpkg"), clean)
    # both workers did work, each one numba thread, windows small
    assert s1.n_partitions == s2.n_partitions == N_PARTS[0] > 2 and s1.n_workers == 2
    assert len(s1.worker_peak_rss_mb) == 2 and os.getpid() not in s1.worker_peak_rss_mb
    assert client.run(lambda: __import__("numba").get_num_threads()) and all(
        v == 1 for v in client.run(lambda: __import__("numba").get_num_threads()).values())
    assert s2.max_window_cells < GRID.width * GRID.height
    # in-memory DSM is scattered to the workers
    run((scene(), GRID), stations_csv, tmp_path / "mem.gpkg", executor=client)
    assert_same(by_id(tmp_path / "mem.gpkg"), clean)


def test_bad_executor_rejected_before_work(tmp_path, dsm_path, stations_csv):
    with pytest.raises(ParameterError, match="executor must be"):
        run(dsm_path, stations_csv, tmp_path / "x.gpkg", executor=2)
    with pytest.raises(ParameterError, match="processes"):
        run(dsm_path, stations_csv, tmp_path / "x.gpkg", executor="processes:0")
    assert not (tmp_path / "x.gpkg").exists() and not work_dir_for(tmp_path / "x.gpkg").exists()


def test_worker_killed_mid_run(tmp_path, dsm_path, stations_csv, clean, client):
    from distributed.diagnostics.plugin import WorkerPlugin

    plugin_cls = type("KillFirst", (KillFirstTask, WorkerPlugin), {})
    marker = tmp_path / "killed"
    client.register_plugin(plugin_cls(str(marker)), name=KillFirstTask.name)
    try:
        s = run(dsm_path, stations_csv, tmp_path / "k.gpkg", executor=client)
    finally:
        client.unregister_worker_plugin(KillFirstTask.name)
    assert marker.exists()  # a worker really died
    assert s.n_computed == 48
    assert_same(by_id(tmp_path / "k.gpkg"), clean)
    client.wait_for_workers(2, timeout=60)


_SCRIPT = r"""
import sys, time
from gisvis.batch import checkpoint as C
orig = C.Checkpoint.record
def slow(self, *a, **k):  # a slow client, so the kill lands mid-run
    orig(self, *a, **k)
    time.sleep(0.3)
C.Checkpoint.record = slow
from gisvis.batch.horizons import horizon_batch
dsm, st, out, mode, arg = sys.argv[1:6]
kw = {"executor": arg if mode == "scheduler" else f"processes:{arg}"}
horizon_batch(dsm, st, out, crs="EPSG:28992", max_distance_m=%r, chunk_size=3,
              progress=False, layers="all", **kw)
""" % MAXD


def _kill_mid_run(dsm_path, stations_csv, out, mode, arg, group):
    work = work_dir_for(out)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen([sys.executable, "-c", _SCRIPT, str(dsm_path), str(stations_csv),
                          str(out), mode, str(arg)], env=env, start_new_session=True,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        n = 0
        while time.time() < deadline and p.poll() is None:
            try:
                n = len(read_state(work)["chunks"])
            except CheckpointError:
                n = 0
            if n >= 1:
                break
            time.sleep(0.05)
        assert p.poll() is None, "the batch ended before it could be killed"
        assert n >= 1
    finally:
        if group:  # the whole machine: client, scheduler and worker processes
            os.killpg(p.pid, signal.SIGKILL)
        else:
            p.send_signal(signal.SIGKILL)
        p.wait()
    done = read_state(work)["chunks"]
    assert 1 <= len(done) < N_PARTS[0] and not out.exists()
    return sum(len(v) for v in done.values())


def test_client_killed_mid_run_then_rerun(tmp_path, dsm_path, stations_csv, clean, client,
                                          cluster):
    out = tmp_path / "c.gpkg"
    n_done = _kill_mid_run(dsm_path, stations_csv, out, "scheduler", cluster.scheduler_address,
                           group=False)
    s = run(dsm_path, stations_csv, out, executor=client)
    assert s.resumed_items == n_done and s.n_computed == 48 - n_done  # finished work kept
    assert_same(by_id(out), clean)
    assert not work_dir_for(out).exists()
    # the killed run's temporary output (streamed into while computing) is gone too
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.gpkg"]


def test_machine_killed_mid_run_then_rerun(tmp_path, dsm_path, stations_csv, clean):
    """processes:2 (a LocalCluster inside the killed process group), resumed in-process."""
    out = tmp_path / "m.gpkg"
    n_done = _kill_mid_run(dsm_path, stations_csv, out, "workers", 2, group=True)
    s = run(dsm_path, stations_csv, out)  # resumed in-process: same checkpoint
    assert s.resumed_items == n_done and s.n_computed == 48 - n_done
    assert_same(by_id(out), clean)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.gpkg"]  # no orphaned partial


def crash_after(monkeypatch, n_ok):
    calls = {"n": 0}
    orig = B._compute_chunk

    def flaky(dsm, stations, kw, *rest):
        calls["n"] += 1
        if calls["n"] > n_ok:
            raise KeyboardInterrupt("killed")
        return orig(dsm, stations, kw, *rest)
    monkeypatch.setattr(B, "_compute_chunk", flaky)


@pytest.mark.parametrize("damage", ["truncate", "flip", "delete"])
def test_partial_part_file_recomputed(tmp_path, dsm_path, stations_csv, clean, client,
                                      monkeypatch, damage):
    out = tmp_path / "p.gpkg"
    crash_after(monkeypatch, 4)
    with pytest.raises(KeyboardInterrupt):
        run(dsm_path, stations_csv, out)
    monkeypatch.undo()
    work = work_dir_for(out)
    man = read_state(work)
    assert len(man["chunks"]) == 4 and len(man["hashes"]) == 4
    part = work / "chunk_00001.npz"
    data = part.read_bytes()
    if damage == "truncate":
        part.write_bytes(data[: len(data) // 2])
    elif damage == "flip":
        part.write_bytes(data[:100] + bytes([data[100] ^ 1]) + data[101:])
    else:
        part.unlink()
    n_bad = len(man["chunks"]["00001"])
    n_done = sum(len(v) for v in man["chunks"].values())
    # resumed on the cluster: the damaged part is detected by its hash and recomputed
    s = run(dsm_path, stations_csv, out, executor=client)
    assert s.recomputed_partitions == 1
    assert s.n_computed == 48 - n_done + n_bad
    assert_same(by_id(out), clean)


def test_changed_parameters_invalidate_checkpoint(tmp_path, dsm_path, stations_csv, client,
                                                  monkeypatch):
    out = tmp_path / "x.gpkg"
    crash_after(monkeypatch, 2)
    with pytest.raises(KeyboardInterrupt):
        run(dsm_path, stations_csv, out)
    monkeypatch.undo()
    with pytest.raises(CheckpointError, match="other parameters"):
        run(dsm_path, stations_csv, out, executor=client, max_distance_m=MAXD + 5)
    s = run(dsm_path, stations_csv, out, executor=client, max_distance_m=MAXD + 5, resume=False)
    assert s.resumed_partitions == 0
    assert {m.params["max_distance_m"] for m in by_id(out).values()} == {MAXD + 5}


def test_big_dsm_windowed_reads(tmp_path, client, monkeypatch):
    """An 8000 x 8000 DSM (256 MB as float32): no task reads more than its window."""
    g = Grid(0.0, 4000.0, 0.5, 8000, 8000, to_crs(RD))
    p = tmp_path / "big.tif"
    rng = np.random.default_rng(5)
    with raster_window_writer(p, g, blocksize=512) as dst:
        for r0 in range(0, 8000, 1000):
            a = np.zeros((1000, 8000), np.float32)
            for _ in range(200):
                r, c = rng.integers(0, 980), rng.integers(0, 7980)
                a[r:r + 20, c:c + 20] = 12.0
            a[:, ::400] = 0.0  # free streets for the stations
            dst.write_window(a, r0, 0)
    xs = np.repeat([100.0, 1500.0, 3900.0], 4) + 0.1
    ys = np.tile([100.0, 1200.0, 2600.0, 3900.0], 3)
    st = pd.DataFrame({"id": [f"b{i}" for i in range(12)], "x": xs, "y": ys})
    limit = 500 * 500  # cells; the DSM has 64e6
    seen = []
    import gisvis.io.raster as rio
    orig = rio.read_raster

    def guarded(path, window=None):
        assert window is not None and window[2] * window[3] <= limit
        seen.append(window[2] * window[3])
        return orig(path, window=window)
    monkeypatch.setattr(rio, "read_raster", guarded)
    ref = by_id(run(p, st, tmp_path / "in.gpkg", max_distance_m=50.0, chunk_size=2).output)
    assert len(seen) == 12  # one window per station block
    monkeypatch.undo()
    # Warm the workers first: the per-task peak (VmHWM, reset at each task start) then
    # measures this DSM's windows, not numba's one-off compilation.
    run(p, st, tmp_path / "warm.gpkg", max_distance_m=50.0, chunk_size=2, executor=client)
    s = run(p, st, tmp_path / "d.gpkg", max_distance_m=50.0, chunk_size=2, executor=client)
    assert 0 < s.max_window_cells <= limit
    assert max(s.worker_peak_rss_mb.values()) < 1024  # the per-worker bound
    assert_same(by_id(tmp_path / "d.gpkg"), ref)
    r = st.iloc[5]
    assert ref["b5"] == compute_horizon(p, r.x, r.y, max_distance_m=50.0, station_id="b5")


def test_auto_tiling_same_result_fewer_reads(tmp_path, dsm_path, stations_csv, clean,
                                            monkeypatch):
    """Without chunk_size/block_size_m: 4 x max-distance tiles, identical sky masks."""
    import gisvis.io.raster as rio

    cells = []
    orig = rio.read_raster

    def counting(path, window=None):
        a, g = orig(path, window=window)
        cells.append(a.size)
        return a, g
    monkeypatch.setattr(rio, "read_raster", counting)
    s = horizon_batch(dsm_path, stations_csv, tmp_path / "auto.gpkg", crs=RD,
                      max_distance_m=MAXD, progress=False, layers="all")
    auto_cells = sum(cells)
    cells.clear()
    # the former horizon_batch default: 2 x max-distance blocks of at most 256 stations
    legacy = horizon_batch(dsm_path, stations_csv, tmp_path / "legacy.gpkg", crs=RD,
                           max_distance_m=MAXD, progress=False, block_size_m=2 * MAXD,
                           chunk_size=256, layers="all")
    assert_same(by_id(tmp_path / "auto.gpkg"), clean)
    assert_same(by_id(tmp_path / "legacy.gpkg"), clean)
    assert s.n_partitions <= legacy.n_partitions and auto_cells <= sum(cells)
