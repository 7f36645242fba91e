"""RINEX navigation parsing against the files' own text and known header values."""

import re
import shutil

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import InputFormatError, InputNotFoundError
from gisvis.gnss import timesys as ts
from gisvis.gnss.readers.nav import read_nav

NAV_FILES = [
    "BRDC00WRD_S_20230730000_01D_MN.rnx", "BRDM00DLR_R_20130010000_01D_MN.rnx",
    "BRDM00DLR_S_20230730000_01D_MN.rnx", "GOLD00USA_R_20201370000_01D_EN.rnx",
    "VOIM00MDG_R_20140010000_01D_MN.rnx", "WTZS00DEU_R_20230800000_01D_MN.rnx",
    "ZIM200CHE_R_20201390000_01D_GN.rnx", "ZIM200CHE_R_20201390000_01D_RN.rnx",
    "brdc0730.17n", "brdc1190.21n", "brdc1370.20g", "brdc1370.20n", "zim21380.20g", "zim21380.20n",
]


@pytest.fixture(scope="module")
def nav_dir(shared_data):
    d = shared_data / "gnss" / "rinex" / "nav"
    if not d.is_dir():
        pytest.skip(f"{d} missing")
    return d


def _count_records(path):
    """Independent count: record first lines per system, by regex on the raw text."""
    text = path.read_text().splitlines()
    body = next(i for i, line in enumerate(text) if "END OF HEADER" in line) + 1
    v3 = float(text[0][:9]) >= 3
    counts = {}
    for line in text[body:]:
        if v3 and re.match(r"^[GRECJSI]\d\d \d{4}", line):
            counts[line[0]] = counts.get(line[0], 0) + 1
        elif not v3 and re.match(r"^[ \d]\d [ \d]\d ", line):
            sysc = "R" if text[0][20] == "G" else "G"
            counts[sysc] = counts.get(sysc, 0) + 1
    return counts


@pytest.mark.parametrize("name", NAV_FILES)
def test_every_record_read_or_counted_as_skipped(nav_dir, name):
    path = nav_dir / name
    nav = read_nav(path)
    expected = _count_records(path)
    got = nav.records["constellation"].value_counts().to_dict()
    # Dropped exact duplicates are the only allowed difference.
    for sysc, n in expected.items():
        if sysc in "SI":
            assert nav.skipped.get(sysc) == n
        else:
            assert 0 < got.get(sysc, 0) <= n
    assert set(got) <= set(expected)


def test_rinex2_fortran_d_fields_exact(nav_dir):
    # Values typed from the first record of brdc1190.21n (PRN 6, 2021-04-29 17:59:44).
    rec = read_nav(nav_dir / "brdc1190.21n").records
    r = rec[(rec.sv == "G6")].iloc[0]
    assert r.af0_s == 0.112163834274e-04
    assert r.af1_sps == 0.329691829393e-11
    assert r.m0_rad == 0.291016870089e00
    assert r.sqrt_a_sqrtm == 0.515375577545e04
    assert r.toe_sow_s == 0.410384e06
    assert r.tgd_s == 0.419095158577e-08
    assert r.week == 2155
    assert r.toe_gps_s == 2155 * 604800 + 410384.0
    assert r.toc_gps_s == ts.civil_to_seconds(2021, 4, 29, 17, 59, 44.0)


def test_glued_negative_fields_split_by_column(nav_dir):
    # Fields glued without spaces ("44.0-0.193258747458D-04-0.147792889038D-11") split by column.
    rec = read_nav(nav_dir / "brdc1190.21n").records
    r = rec[rec.sv == "G8"].iloc[0]  # line " 8 21  4 29 17 59 44.0-0.193258747458D-04-0.147792889038D-11 ..."
    assert r.af0_s == -0.193258747458e-04
    assert r.af1_sps == -0.147792889038e-11


def test_headers_iono_and_leap_seconds(nav_dir):
    n2 = read_nav(nav_dir / "brdc1190.21n")
    np.testing.assert_array_equal(n2.iono_alpha, [0.9313e-08, 0.1490e-07, -0.5960e-07, -0.1192e-06])
    np.testing.assert_array_equal(n2.iono_beta, [0.8806e05, 0.4915e05, -0.1311e06, -0.3277e06])
    assert n2.leap_seconds == 18
    n3 = read_nav(nav_dir / "BRDM00DLR_S_20230730000_01D_MN.rnx")
    np.testing.assert_array_equal(n3.iono_alpha, [2.6077e-08, 7.4506e-09, -1.1921e-07, 0.0])
    np.testing.assert_array_equal(n3.iono["GAL"][:3], [1.3875e02, 1.2891e-01, 1.8494e-02])
    assert n3.leap_seconds == 18
    assert n3.skipped == {"S": 6, "I": 6}
    assert read_nav(nav_dir / "brdc1370_no_leapseconds.20n").leap_seconds is None


def test_glonass_km_to_m_and_utc_to_gps(nav_dir):
    rec = read_nav(nav_dir / "brdc1370.20g").records
    r = rec[rec.sv == "R1"].iloc[0]  # " 1 20  5 16  0 15  0.0 ..."
    assert r.x_m == pytest.approx(0.692037744141e04 * 1e3, abs=1e-6)
    assert r.vy_mps == pytest.approx(0.203045272827e01 * 1e3, abs=1e-9)
    assert r.clock_bias_s == 0.615818426013e-04
    assert r.toe_gps_s == ts.civil_to_seconds(2020, 5, 16, 0, 15, 0) + 18


def test_beidou_week_and_bdt_offset(nav_dir):
    rec = read_nav(nav_dir / "BRDM00DLR_S_20230730000_01D_MN.rnx").records
    r = rec[rec.sv == "C1"].iloc[0]
    assert r.week == 897  # BDT week in the file
    assert r.toe_gps_s == (897 + 1356) * 604800 + 172800 + 14
    assert r.toc_gps_s == ts.civil_to_seconds(2023, 3, 14) + 14


def test_galileo_group_delay_matches_data_source(nav_dir):
    rec = read_nav(nav_dir / "BRDM00DLR_S_20230730000_01D_MN.rnx").records
    gal = rec[rec.constellation == "E"]
    src = gal.data_source.astype(int)
    want = np.where(src & 256, gal.bgd_e5a_e1_s, gal.bgd_e5b_e1_s)
    np.testing.assert_array_equal(gal.group_delay_s, want)


def test_merge_drops_duplicates(nav_dir):
    one = read_nav(nav_dir / "brdc1190.21n")
    two = read_nav([nav_dir / "brdc1190.21n", nav_dir / "brdc1190.21n"])
    assert len(two) == len(one)
    both = read_nav([nav_dir / "brdc1180.21n", nav_dir / "brdc1190.21n"])
    assert len(one) < len(both) <= len(one) + len(read_nav(nav_dir / "brdc1180.21n"))
    assert both.records.groupby("sv").toe_gps_s.apply(lambda s: s.is_monotonic_increasing).all()


def test_garbled_field_names_file_and_line(tmp_path, nav_dir):
    src = nav_dir / "brdc1190.21n"
    lines = src.read_text().splitlines()
    body = next(i for i, line in enumerate(lines) if "END OF HEADER" in line) + 1
    k = body + 3  # 4th line of the first record
    lines[k] = lines[k][:25] + "X.Y" + lines[k][28:]
    bad = tmp_path / "bad.21n"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFormatError, match=rf"bad\.21n:{k + 1}:"):
        read_nav(bad)


def test_truncated_record_names_its_first_line(tmp_path, nav_dir):
    src = nav_dir / "brdc1190.21n"
    lines = src.read_text().splitlines()
    starts = [i for i, line in enumerate(lines) if re.match(r"^[ \d]\d [ \d]\d ", line)]
    last = starts[-1]
    cut = tmp_path / "cut.21n"
    cut.write_text("\n".join(lines[: last + 3]) + "\n")  # last record keeps 3 of 8 lines
    with pytest.raises(InputFormatError, match=rf"cut\.21n:{last + 1}: truncated"):
        read_nav(cut)


def test_not_a_nav_file_and_missing(tmp_path, nav_dir):
    obs = tmp_path / "x.rnx"
    obs.write_text("     3.04           OBSERVATION DATA    M                   RINEX VERSION / TYPE\n")
    with pytest.raises(InputFormatError, match="not a navigation file"):
        read_nav(obs)
    with pytest.raises(InputNotFoundError):
        read_nav(tmp_path / "nope.rnx")
    shutil.copy(nav_dir / "brdc1190.21n", tmp_path / "ok.21n")
    assert len(read_nav(tmp_path / "ok.21n")) == len(read_nav(nav_dir / "brdc1190.21n"))


# --------------------------------------------------------------------------- issue 21

def _galileo_bgd_line(lines):
    """(first line, BGD line) indices of the last Galileo record of a RINEX 3 file."""
    i0 = max(i for i, line in enumerate(lines) if line.startswith("E"))
    return i0, i0 + 6  # line 7 holds SISA, health, BGD E5a/E1, BGD E5b/E1


def test_galileo_record_cut_before_exponent_is_refused(tmp_path, nav_dir):
    # Issue 21 defect 6: the file ends inside the BGD field, "4.656612873077" without
    # "e-09"; the record used to be kept with a BGD of 4.66 s.
    src = nav_dir / "BRDC00WRD_S_20230730000_01D_MN.rnx"
    lines = src.read_text().splitlines()
    i0, k = _galileo_bgd_line(lines)
    exp = lines[k].rstrip().rindex("e")
    cut = tmp_path / "cut.rnx"
    cut.write_text("\n".join(lines[:k] + [lines[k][:exp]]))
    with pytest.raises(InputFormatError, match=rf"cut\.rnx:{i0 + 1}: truncated"):
        read_nav(cut)
    # The same line shortened in the middle of the file (the record keeps its 8 lines):
    mid = tmp_path / "mid.rnx"
    mid.write_text("\n".join(lines[:k] + [lines[k][:exp]] + lines[k + 1:]) + "\n")
    with pytest.raises(InputFormatError, match=rf"mid\.rnx:{k + 1}: value .* ends before"):
        read_nav(mid)
    # skip: exactly that record goes, every other record is the original's.
    full = read_nav(src).records
    got = read_nav(mid, on_bad_lines="skip")
    assert [line for line, _ in got.bad_lines] == [i0 + 1]
    keep = full[full["line"] != i0 + 1].drop(columns="file").reset_index(drop=True)
    pd.testing.assert_frame_equal(got.records.drop(columns="file"), keep)
    assert np.all(np.abs(got.records["group_delay_s"]) < 1e-6)


@pytest.mark.parametrize("value", ["nan", "inf", "1e309", "-INF"])
def test_non_finite_week_or_field_is_refused(tmp_path, nav_dir, value):
    # A NaN week made toe NaN, and the "no valid ephemeris" message then crashed (defect 5).
    src = nav_dir / "brdc1190.21n"
    lines = src.read_text().splitlines()
    body = next(i for i, line in enumerate(lines) if "END OF HEADER" in line) + 1
    k = body + 5  # 6th line of the first record: IDOT, L2 codes, week, L2P flag
    lines[k] = lines[k][:41] + value.rjust(19) + lines[k][60:]
    bad = tmp_path / "bad.21n"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFormatError, match=rf"bad\.21n:{k + 1}: value .* not a finite number"):
        read_nav(bad)
    got = read_nav(bad, on_bad_lines="skip")
    assert len(got) == len(read_nav(src)) - 1 and got.bad_lines[0][0] == body + 1
    assert np.isfinite(got.records["toe_gps_s"]).all()


def test_implausible_eccentricity_is_refused(tmp_path, nav_dir):
    src = nav_dir / "brdc1190.21n"
    lines = src.read_text().splitlines()
    body = next(i for i, line in enumerate(lines) if "END OF HEADER" in line) + 1
    k = body + 2  # 3rd line: Cuc, e, Cus, sqrt(A)
    lines[k] = lines[k][:22] + " 1.500000000000D+00" + lines[k][41:]
    bad = tmp_path / "ecc.21n"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFormatError, match=rf"ecc\.21n:{body + 1}: G\d+ e = 1.5 outside"):
        read_nav(bad)


def test_on_bad_lines_checked(nav_dir):
    from gisvis.errors import ParameterError

    with pytest.raises(ParameterError, match="on_bad_lines"):
        read_nav(nav_dir / "brdc1190.21n", on_bad_lines="ignore")


def test_nan_toe_no_ephemeris_message_does_not_crash(shared_data, nav_dir):
    # Defect 5 at the other end: products that hold a NaN time (built in memory, as a
    # caller may) still give the EphemerisError with readable times, not a ValueError.
    from gisvis.errors import EphemerisError
    from gisvis.gnss.observables import compute_observables

    log = shared_data / "gnss" / "android" / "measurements" / "pixel6.txt"
    nav = read_nav(nav_dir / "brdc1190.21n")  # 2021: two years before the log
    nav.records.loc[0, "toe_gps_s"] = np.nan
    with pytest.raises(EphemerisError, match="no measurement has a valid ephemeris") as e:
        compute_observables(log, nav=nav)
    assert "2023-11-07" in str(e.value)
