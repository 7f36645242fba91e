"""SP3 and RINEX clock files: parsing, line-numbered errors, gzip and satellite naming."""

import gzip

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import InputFormatError
from gisvis.gnss.readers.sp3 import read_clk, read_sp3
from gisvis.gnss.timesys import civil_to_seconds


def test_read_sp3_epochs_and_units(gnss_dir):
    sp3 = read_sp3(gnss_dir / "sp3" / "COD0OPSRAP_20230730000_01D_05M_ORB.SP3")
    assert len(sp3.epochs_gps_s) == 3 and len(sp3.svs) == 78  # header: 78 satellites
    assert sp3.epochs_gps_s[0] == civil_to_seconds(2023, 3, 14)  # GPS time system
    i = sp3.svs.index("G1")
    # "PG01  21831.572967  14746.989380  -4963.026791    203.089254"
    np.testing.assert_allclose(sp3.pos_m[0, i], [21831572.967, 14746989.380, -4963026.791], atol=1e-6)
    assert sp3.clock_s[0, i] == pytest.approx(203.089254e-6, abs=1e-15)


def test_sp3_bad_input(tmp_path, gnss_dir):
    src = (gnss_dir / "sp3" / "COD0OPSRAP_20230730000_01D_05M_ORB.SP3").read_text().splitlines()
    k = next(i for i, line in enumerate(src) if line.startswith("PG05"))
    src[k] = src[k][:20] + "abc" + src[k][23:]
    bad = tmp_path / "bad.sp3"
    bad.write_text("\n".join(src) + "\n")
    with pytest.raises(InputFormatError, match=rf"bad\.sp3:{k + 1}:"):
        read_sp3(bad)


def test_gzip_products_and_any_name_spelling(gnss_dir, tmp_path):
    """gzip SP3/CLK read like the plain files; names are canonical (J193, C1)
    (any spelling of a query: tests/gnss/test_precise.py)."""
    names = {}
    for kind, src in (("sp3", gnss_dir / "sp3" / "COD0MGXFIN_20211180000_01D_05M_ORB.SP3"),
                      ("clk", gnss_dir / "clk" / "COD0OPSRAP_20230730000_01D_30S_CLK.CLK")):
        gz = tmp_path / (src.name + ".gz")
        gz.write_bytes(gzip.compress(src.read_bytes()))
        names[kind] = (src, gz)
    sp3, sp3_gz = (read_sp3(p) for p in names["sp3"])
    np.testing.assert_array_equal(sp3_gz.pos_m, sp3.pos_m)
    assert sp3_gz.svs == sp3.svs
    assert "J193" in sp3.svs and "C6" in sp3.svs and not any(s[1:].startswith("0") for s in sp3.svs)
    clk, clk_gz = (read_clk(p) for p in names["clk"])
    pd.testing.assert_frame_equal(clk_gz.records, clk.records)


# --------------------------------------------------------------------------- issue 21

def _mutate_lines(src, tmp_path, name, edits):
    """Copy ``src`` with ``edits`` {line index: function(line) -> line} applied."""
    lines = src.read_text().splitlines()
    for k, f in edits.items():
        lines[k] = f(lines[k])
    out = tmp_path / name
    out.write_text("\n".join(lines) + "\n")
    return out


@pytest.mark.parametrize("value", ["inf", "-inf", "nan", "1e309"])
def test_sp3_non_finite_position_refused_or_skipped(tmp_path, gnss_dir, value):
    # Issue 21 defect 7: +-inf positions were accepted.
    src = gnss_dir / "sp3" / "COD0OPSRAP_20230730000_01D_05M_ORB.SP3"
    lines = src.read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if line.startswith("PG05"))
    bad = _mutate_lines(src, tmp_path, "inf.sp3", {k: lambda s: s[:18] + value.rjust(14) + s[32:]})
    with pytest.raises(InputFormatError, match=rf"inf\.sp3:{k + 1}: bad SP3 position .*finite"):
        read_sp3(bad)
    good, got = read_sp3(src), read_sp3(bad, on_bad_lines="skip")
    assert [line for line, _ in got.bad_lines] == [k + 1]
    i = got.svs.index("G5")
    assert np.isnan(got.pos_m[0, i]).all() and np.isfinite(good.pos_m[0, i]).all()
    got.pos_m[0, i] = good.pos_m[0, i]
    np.testing.assert_array_equal(got.pos_m, good.pos_m)


def test_sp3_position_beyond_orbit_refused(tmp_path, gnss_dir):
    src = gnss_dir / "sp3" / "COD0OPSRAP_20230730000_01D_05M_ORB.SP3"
    lines = src.read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if line.startswith("PG05"))
    bad = _mutate_lines(src, tmp_path, "far.sp3", {k: lambda s: s[:18] + " 1.000000e+300" + s[32:]})
    with pytest.raises(InputFormatError, match=rf"far\.sp3:{k + 1}: G5 position .* km"):
        read_sp3(bad)


def test_clk_corrupt_as_records(tmp_path, gnss_dir):
    # Issue 21 defect 3: a huge integer in an AS epoch raised OverflowError; an inf
    # bias and NaN epoch seconds were accepted.
    src = gnss_dir / "clk" / "COD0OPSRAP_20230730000_01D_30S_CLK.CLK"
    lines = src.read_text().splitlines()
    ks = [i for i, line in enumerate(lines) if line.startswith("AS ")][:3]
    edits = {
        ks[0]: lambda s: s.replace(" 2023 ", " 99999999999999999999999 ", 1),
        ks[1]: lambda s: s[:40] + "inf".rjust(19) + s[59:],
        ks[2]: lambda s: s[:25] + "nan".rjust(9) + s[34:],
    }
    for k, f in edits.items():
        one = _mutate_lines(src, tmp_path, f"one{k}.clk", {k: f})
        with pytest.raises(InputFormatError, match=rf"one{k}\.clk:{k + 1}:"):
            read_clk(one)
    bad = _mutate_lines(src, tmp_path, "bad.clk", edits)
    good, got = read_clk(src), read_clk(bad, on_bad_lines="skip")
    assert [line for line, _ in got.bad_lines] == [k + 1 for k in ks]
    assert len(got.records) == len(good.records) - 3
    assert np.isfinite(got.records[["gps_time_s", "clock_s"]].to_numpy()).all()
    merged = good.records.merge(got.records, on=["sv", "gps_time_s"], suffixes=("", "_got"))
    np.testing.assert_array_equal(merged["clock_s"], merged["clock_s_got"])
