"""Generic map_partitions: same results in-process and on dask; checkpoint skips done parts."""

import numpy as np
import pytest

from gisvis.errors import ParameterError
from gisvis.batch.checkpoint import Checkpoint
from gisvis.batch.executors import get_executor, map_partitions
from gisvis.batch.partition import partition_stations


def _sum_squares(part, values):
    """A task: bytes of the partition's squared values (plus meta)."""
    v = np.asarray(values)[part.rows] ** 2
    return v.astype("<f8").tobytes(), {"n": int(part.n)}


def _parts(n=40):
    rng = np.random.default_rng(0)
    return partition_stations(rng.uniform(0, 100, n), rng.uniform(0, 100, n),
                              tile_size_m=30.0, max_per_partition=4)


def _collect(ck, parts):
    out = {}
    for p in parts:
        out.update(zip(p.rows.tolist(), np.frombuffer(ck.read_part(p.name), "<f8")))
    return out


def test_map_partitions_in_process_and_dask_identical(tmp_path, client):
    values = np.arange(40.0) * 1.5
    parts = _parts()
    truth = {i: values[i] ** 2 for i in range(40)}
    for label, kw in (("inproc", {}), ("dask", {"client": client})):
        ck = Checkpoint.open(tmp_path / label, key="k")
        got = list(map_partitions(_sum_squares, parts, args=(values,), checkpoint=ck,
                                  keys=lambda p: ([str(r) for r in p.rows], None), **kw))
        assert sorted(p.name for p, _ in got) == sorted(p.name for p in parts)
        assert all(meta["n"] == p.n and meta["nbytes"] == 8 * p.n for p, meta in got)
        assert _collect(ck, parts) == truth
        assert len(ck.stations) == 40
    # a rerun with the same checkpoint computes nothing
    ck = Checkpoint.open(tmp_path / "dask", key="k")
    assert list(map_partitions(_sum_squares, parts, args=(values,), checkpoint=ck,
                               client=client)) == []


def test_map_partitions_without_checkpoint_returns_results(client):
    values = np.arange(40.0)
    parts = _parts()
    with get_executor(client=client) as ex:
        res = {p.name: r for p, r in map_partitions(_sum_squares, parts, args=(values,),
                                                    executor=ex)}
    assert ex.kind == "dask"
    for p in parts:
        assert np.array_equal(np.frombuffer(res[p.name][0], "<f8"), values[p.rows] ** 2)


def test_task_error_propagates(client):
    with pytest.raises(IndexError):
        list(map_partitions(_sum_squares, _parts(), args=(np.arange(3.0),), client=client))


def test_bad_executor_arguments():
    with pytest.raises(ParameterError, match="at most one"):
        with get_executor(workers=2, scheduler="tcp://127.0.0.1:1"):
            pass
    with pytest.raises(ParameterError):
        with get_executor(workers=-1):
            pass
    with pytest.raises(ParameterError, match="scheduler"):
        with get_executor(scheduler=8786):
            pass
