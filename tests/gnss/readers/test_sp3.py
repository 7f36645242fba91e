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
