"""Plain/gzip text reading shared by the GNSS readers (content-sniffed, never by name)."""

import gzip

import pytest

from gisvis.errors import InputFormatError, InputNotFoundError
from gisvis.gnss.readers.text import head_bytes, is_gzip_file, logical_suffix, open_text, read_bytes

TEXT = "     3.04           N: GNSS NAV DATA    M: MIXED            RINEX VERSION / TYPE\nline 2\n"


def test_plain_and_gzip_give_the_same_text(tmp_path):
    plain = tmp_path / "a.rnx"
    plain.write_text(TEXT)
    gz = tmp_path / "a.rnx.gz"
    gz.write_bytes(gzip.compress(TEXT.encode()))
    odd = tmp_path / "renamed.txt"  # gzip content under a plain name
    odd.write_bytes(gz.read_bytes())
    for p in (plain, gz, odd):
        assert open_text(p) == TEXT
        assert read_bytes(p) == TEXT.encode()
        assert head_bytes(p, 10) == TEXT.encode()[:10]
    assert [is_gzip_file(p) for p in (plain, gz, odd)] == [False, True, True]


def test_errors(tmp_path):
    with pytest.raises(InputNotFoundError, match="SP3 file not found"):
        read_bytes(tmp_path / "missing.sp3", what="SP3 file")
    cut = tmp_path / "cut.gz"
    cut.write_bytes(gzip.compress(TEXT.encode() * 50)[:40])
    with pytest.raises(InputFormatError, match="gzip"):
        read_bytes(cut)
    bad = tmp_path / "latin.txt"
    bad.write_bytes(b"caf\xe9\n")
    with pytest.raises(InputFormatError, match="ASCII"):
        open_text(bad, errors="strict")
    assert open_text(bad) == "caf\ufffd\n"  # default: replace


def test_logical_suffix():
    assert logical_suffix("x/gnss_log.txt.gz") == ".txt"
    assert logical_suffix("obs.23O") == ".23o"
    assert logical_suffix("obs.23o.gz") == ".23o"
