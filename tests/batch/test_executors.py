"""Generic map_partitions: same results in-process and on dask; checkpoint skips done parts."""

import numpy as np
import pytest

from gisvis.errors import ParameterError
from gisvis.batch.checkpoint import Checkpoint
from gisvis.batch.executors import InProcessExecutor, check_executor, get_executor, map_partitions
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
    for label, kw in (("inproc", {}), ("dask", {"executor": client})):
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
                               executor=client)) == []


def test_map_partitions_without_checkpoint_returns_results(client):
    values = np.arange(40.0)
    parts = _parts()
    with get_executor(client) as ex:
        res = {p.name: r for p, r in map_partitions(_sum_squares, parts, args=(values,),
                                                    executor=ex)}
    assert ex.kind == "dask"
    for p in parts:
        assert np.array_equal(np.frombuffer(res[p.name][0], "<f8"), values[p.rows] ** 2)


def test_task_error_propagates(client):
    with pytest.raises(IndexError):
        list(map_partitions(_sum_squares, _parts(), args=(np.arange(3.0),), executor=client))


def test_bad_executor_arguments():
    # the old keyword forms are gone: an integer, a bare address, a zero count
    for bad in (2, True, "processes:0", "processes:-1", "processes:two", "threads:2",
                "127.0.0.1:8786", "tcp://", "", 8786, ["tcp://h:1"]):
        with pytest.raises(ParameterError, match="processes|executor"):
            with get_executor(bad):
                pass


def test_executor_forms_parse():
    assert check_executor(None) == ("in-process", None)
    assert check_executor("processes:3") == ("processes", 3)
    assert check_executor(" tcp://10.0.0.5:8786 ") == ("address", "tcp://10.0.0.5:8786")
    ex = InProcessExecutor()
    assert check_executor(ex) == ("executor", ex)
    with get_executor(ex) as got:  # an opened executor is reused as it is
        assert got is ex
