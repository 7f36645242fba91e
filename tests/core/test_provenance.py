import hashlib
import json
import os

import pytest

from gisvis.errors import OutputExistsError, OutputWriteError
from gisvis.provenance import atomic_output, file_sha256, provenance


def test_sha256_matches_hashlib(tmp_path):
    p = tmp_path / "a.bin"
    data = os.urandom(3 * (1 << 20) + 17)
    p.write_bytes(data)
    assert file_sha256(p) == hashlib.sha256(data).hexdigest()


def test_provenance_records_version_params_and_hashes(tmp_path):
    import gisvis

    p = tmp_path / "in.txt"
    p.write_text("hello")
    rec = provenance({"res_m": 0.5, "path": tmp_path}, [p])
    assert rec["software"] == f"gisvis {gisvis.__version__}"
    assert rec["params"]["res_m"] == 0.5 and rec["params"]["path"] == str(tmp_path)
    assert rec["inputs"] == [{"name": "in.txt", "sha256": hashlib.sha256(b"hello").hexdigest()}]
    json.dumps(rec)


def test_atomic_output_renames_only_on_success(tmp_path):
    out = tmp_path / "r.txt"
    with atomic_output(out) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".txt"
        tmp.write_text("done")
        assert not out.exists()
    assert out.read_text() == "done"
    assert [p.name for p in tmp_path.iterdir()] == ["r.txt"]


def test_atomic_output_failure_leaves_nothing(tmp_path):
    out = tmp_path / "r.txt"
    with pytest.raises(RuntimeError):
        with atomic_output(out) as tmp:
            tmp.write_text("half")
            raise RuntimeError("crash")
    assert list(tmp_path.iterdir()) == []


def test_atomic_output_refuses_overwrite(tmp_path):
    out = tmp_path / "r.txt"
    out.write_text("old")
    with pytest.raises(OutputExistsError):
        with atomic_output(out):
            pass
    with atomic_output(out, overwrite=True) as tmp:
        tmp.write_text("new")
    assert out.read_text() == "new"


def test_unwritable_destination(tmp_path):
    with pytest.raises(OutputWriteError):
        with atomic_output(tmp_path / "missing_dir" / "r.txt"):
            pass
