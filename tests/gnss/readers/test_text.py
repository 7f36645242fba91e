"""Plain/gzip text reading shared by the GNSS readers (content-sniffed, never by name)."""

import gzip

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import InputFormatError, InputNotFoundError
from gisvis.gnss.readers.text import (
    head_bytes,
    is_gzip_file,
    logical_suffix,
    open_text,
    read_bytes,
)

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


def test_utf8_bom_is_dropped(shared_data, tmp_path):
    # An editor's byte-order mark in front of a RINEX/SP3/GnssLogger file (issue 21 fuzz
    # kind "BOM"): the files read exactly as without it.
    from gisvis.gnss.readers import read_android, read_nav, read_rinex_obs, read_sp3

    cases = [(read_nav, "gnss/rinex/nav/brdc1370.20n", lambda d: d.records),
             (read_rinex_obs, "gnss/android/rinex_obs/pixel6.23o", lambda d: d),
             (read_sp3, "gnss/sp3/com19402.sp3", lambda d: d.pos_m),
             (read_android, "gnss/android/measurements/pixel6.txt", lambda d: d.raw)]
    for reader, rel, part in cases:
        src = shared_data / rel
        bom = tmp_path / src.name
        bom.write_bytes(b"\xef\xbb\xbf" + src.read_bytes())
        a, b = part(reader(src)), part(reader(bom))
        if hasattr(a, "columns"):
            a, b = a.drop(columns=[c for c in ("file",) if c in a]), b.drop(
                columns=[c for c in ("file",) if c in b])
            pd.testing.assert_frame_equal(a, b)
        else:
            np.testing.assert_array_equal(a, b)
