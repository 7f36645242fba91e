"""Checkpoint manifest: hashes detect missing/partial parts; other keys refused."""

import hashlib
import json

import pytest

from gisvis.errors import CheckpointError
from gisvis.scale.checkpoint import Checkpoint, CorruptPartError, run_key, write_part


def test_record_verify_and_corruption(tmp_path):
    work = tmp_path / "out.gpkg.work"
    ck = Checkpoint.open(work, key="k1", meta={"params": {"a": 1}})
    data = {n: f"part {n}".encode() * 100 for n in ("00000", "00001", "00002")}
    for n, d in data.items():
        sha = write_part(ck.part_path(n), d)
        assert sha == hashlib.sha256(d).hexdigest()
        ck.record(n, [f"{n}-a", f"{n}-b"], sha)
    man = json.loads((work / "manifest.json").read_text())
    assert man["hashes"]["00001"] == hashlib.sha256(data["00001"]).hexdigest()
    assert set(man["stations"]) == {f"{n}-{s}" for n in data for s in "ab"}
    # truncated, missing, altered
    p = ck.part_path("00000")
    p.write_bytes(p.read_bytes()[:50])
    ck.part_path("00001").unlink()
    ck2 = Checkpoint.open(work, key="k1")
    assert ck2.read_part("00002") == data["00002"]
    with pytest.raises(CorruptPartError, match="corrupt"):
        ck2.read_part("00000")
    assert ck2.verify() == ["00000", "00001"]
    assert list(ck2.chunks) == ["00002"] and set(ck2.stations) == {"00002-a", "00002-b"}
    assert ck2.next_index() == 3
    assert list(Checkpoint.open(work, key="k1").chunks) == ["00002"]  # drop was saved


def test_other_key_refused_unless_fresh(tmp_path):
    work = tmp_path / "w"
    ck = Checkpoint.open(work, key=run_key({"step": 1}), meta={"params": {"step": 1}})
    ck.record("00000", ["a"], write_part(ck.part_path("00000"), b"x"))
    with pytest.raises(CheckpointError, match="other parameters.*'step': 1"):
        Checkpoint.open(work, key=run_key({"step": 2}))
    assert list(Checkpoint.open(work, key=run_key({"step": 2}), overwrite=True).chunks) == []
    ck = Checkpoint.open(work, key="z", overwrite=True)
    ck.record("00000", ["a"], write_part(ck.part_path("00000"), b"x"))
    assert list(Checkpoint.open(work, key="z", resume=False).chunks) == []
    (work / "manifest.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="unreadable"):
        Checkpoint.open(work, key="z")


def test_write_part_is_atomic_on_error(tmp_path):
    target = tmp_path / "p.bin"
    with pytest.raises(TypeError):
        write_part(target, object())  # not bytes: nothing left behind
    assert list(tmp_path.iterdir()) == []
