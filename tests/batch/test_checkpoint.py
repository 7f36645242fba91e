"""Checkpoint manifest + journal: hashes detect missing/partial parts; other keys refused;
a torn journal line (a kill mid-append) loses only that partition.

Truth: the partitions recorded (and the bytes written) by the test itself.
"""

import hashlib
import json

import pytest

from gisvis.errors import CheckpointError
from gisvis.batch.checkpoint import (Checkpoint, CorruptPartError, append_line, read_state,
                                     run_key, write_part)


def _fill(ck, names):
    data = {n: f"part {n}".encode() * 100 for n in names}
    for n, d in data.items():
        sha = write_part(ck.part_path(n), d)
        assert sha == hashlib.sha256(d).hexdigest()
        ck.record(n, [f"{n}-a", f"{n}-b"], sha, keys=[[1.5, None], [2.0, 3.25]])
    return data


def test_record_verify_and_corruption(tmp_path):
    work = tmp_path / "out.gpkg.work"
    ck = Checkpoint.open(work, key="k1", meta={"params": {"a": 1}})
    data = _fill(ck, ("00000", "00001", "00002"))
    man = read_state(work)
    assert man["hashes"]["00001"] == hashlib.sha256(data["00001"]).hexdigest()
    assert set(man["stations"]) == {f"{n}-{s}" for n in data for s in "ab"}
    assert man["stations"]["00002-b"] == [2.0, 3.25] and man["params"] == {"a": 1}
    assert man["chunks"] == ck.chunks and man["stations"] == ck.stations
    # recording appends to the journal; the base manifest is not rewritten
    base = json.loads((work / "manifest.json").read_text())
    assert base["chunks"] == {} and len(ck.journal_path.read_bytes().splitlines()) == 3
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


def test_torn_journal_line_drops_only_that_partition(tmp_path):
    work = tmp_path / "w"
    ck = Checkpoint.open(work, key="k")
    data = _fill(ck, ("00000", "00001", "00002"))
    journal = ck.journal_path
    raw = journal.read_bytes()
    lines = raw.splitlines(keepends=True)
    # a kill in the middle of the 3rd append: half a line, no newline
    journal.write_bytes(b"".join(lines[:2]) + lines[2][: len(lines[2]) // 2])
    assert sorted(read_state(work)["chunks"]) == ["00000", "00001"]
    ck2 = Checkpoint.open(work, key="k")
    assert sorted(ck2.chunks) == ["00000", "00001"]
    assert set(ck2.stations) == {"00000-a", "00000-b", "00001-a", "00001-b"}
    # the torn tail is gone, so new lines are readable after it
    ck2.record("00002", ["00002-a", "00002-b"], hashlib.sha256(data["00002"]).hexdigest())
    ck3 = Checkpoint.open(work, key="k")
    assert sorted(ck3.chunks) == ["00000", "00001", "00002"]
    assert ck3.verify() == [] and ck3.read_part("00002") == data["00002"]
    # a complete line with a damaged byte fails its checksum: it and later lines are ignored
    ck3.record("00003", ["x"], write_part(ck3.part_path("00003"), b"three"))
    ck3.record("00004", ["y"], write_part(ck3.part_path("00004"), b"four"))
    lines = ck3.journal_path.read_bytes().splitlines(keepends=True)
    assert len(lines) == 2
    bad = lines[0].replace(b'"x"', b'"z"')
    assert bad != lines[0]
    ck3.journal_path.write_bytes(bad + lines[1])
    assert sorted(Checkpoint.open(work, key="k").chunks) == ["00000", "00001", "00002"]


def test_journal_replay_after_crash_mid_compaction(tmp_path):
    """Base of generation g+1 written, old journal not yet deleted: state unchanged."""
    work = tmp_path / "w"
    ck = Checkpoint.open(work, key="k")
    _fill(ck, ("00000", "00001"))
    ck.drop(["00000"])
    old = ck.journal_path.read_bytes()
    want = read_state(work)
    assert sorted(want["chunks"]) == ["00001"]
    ck.compact()
    (work / "journal.0.jsonl").write_bytes(old)  # the stale journal survived the crash
    assert read_state(work)["chunks"] == want["chunks"]
    assert read_state(work)["stations"] == want["stations"]
    assert not ck.journal_path.exists()


def test_appender_crash_leaves_partition_unrecorded(tmp_path):
    work = tmp_path / "w"
    calls = []

    def dies(path, line):
        calls.append(line)
        if len(calls) == 2:
            raise KeyboardInterrupt("killed before the journal line")
        append_line(path, line)
    ck = Checkpoint.open(work, key="k", appender=dies)
    ck.record("00000", ["a"], write_part(ck.part_path("00000"), b"0"))
    with pytest.raises(KeyboardInterrupt):
        ck.record("00001", ["b"], write_part(ck.part_path("00001"), b"1"))
    ck2 = Checkpoint.open(work, key="k")
    assert list(ck2.chunks) == ["00000"] and list(ck2.stations) == ["a"]
    assert ck2.next_index() == 1  # the orphaned part 00001 is overwritten by the rerun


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
