"""Satellite naming: one canonical convention, against hand-written tables of the standards."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gisvis.gnss.signals import normalize_sv, rinex_sv, sv_names, sv_sort_key, svid_from_rinex_prn

# (spelling, canonical, RINEX 3): RINEX 3.04 section 3.5 (QZSS J01-J10 = PRN 193-202,
# SBAS Snn = PRN 100+nn), Android GnssStatus.getSvid (QZSS 193-202, SBAS 120-158,
# GLONASS slot or FCN + 100), the paper's aliases B16 = C16, Q193 = J193.
TABLE = [
    ("G05", "G5", "G05"),
    ("G5", "G5", "G05"),
    ("G10", "G10", "G10"),
    ("R07", "R7", "R07"),
    ("R7", "R7", "R07"),
    ("R93", "R93", "R93"),      # GLONASS slot unknown (FCN -7 + 100): kept, matches nothing
    ("E21", "E21", "E21"),
    ("C16", "C16", "C16"),
    ("B16", "C16", "C16"),      # paper letter for BeiDou
    ("C01", "C1", "C01"),
    ("J01", "J193", "J01"),     # RINEX QZSS number
    ("J193", "J193", "J01"),    # Android svid
    ("Q193", "J193", "J01"),    # paper letter for QZSS
    ("J07", "J199", "J07"),
    ("J10", "J202", "J10"),
    ("S31", "S131", "S31"),     # RINEX SBAS number
    ("S131", "S131", "S31"),    # Android svid / PRN
    ("I05", "I5", "I05"),
    (" 5", "G5", "G05"),        # SP3-a: GPS without letter
    ("g05 ", "G5", "G05"),
    ("", "", ""),
]


def test_normalize_and_rinex_against_table():
    names, canon, rinex = (list(c) for c in zip(*TABLE))
    assert normalize_sv(names).tolist() == canon
    assert rinex_sv(names).tolist() == rinex
    # scalars stay scalars
    assert normalize_sv("J01") == "J193" and rinex_sv("J193") == "J01"


def test_round_trips_and_idempotence():
    names, canon, rinex = (np.array(c, dtype=object) for c in zip(*TABLE))
    np.testing.assert_array_equal(normalize_sv(normalize_sv(names)), canon)   # idempotent
    np.testing.assert_array_equal(normalize_sv(rinex_sv(canon)), canon)       # canonical -> RINEX -> canonical
    np.testing.assert_array_equal(rinex_sv(normalize_sv(rinex)), rinex)       # RINEX -> canonical -> RINEX


def test_shapes_missing_and_junk():
    assert normalize_sv([]).shape == (0,)
    got = normalize_sv(np.array([["G01", None], [np.nan, "xx"]], dtype=object))
    assert got.shape == (2, 2) and got.tolist() == [["G1", ""], ["", "xx"]]


def test_agrees_with_the_readers_conventions():
    # the Android reader's names (constellation + svid) are already canonical
    c = np.array(["G", "J", "S", "R", "C"])
    svid = np.array([5, 193, 131, 7, 16])
    assert normalize_sv(sv_names(c, svid)).tolist() == sv_names(c, svid).tolist()
    # the RINEX obs reader's svid mapping agrees with normalize_sv of the RINEX name
    prn = np.array([5, 1, 31, 7, 16])
    rin = [f"{a}{p:02d}" for a, p in zip(c, prn)]
    assert sv_names(c, svid_from_rinex_prn(c, prn)).tolist() == normalize_sv(rin).tolist()


@given(st.sampled_from("GRECJSI"), st.integers(1, 99), st.booleans())
def test_rinex_numbers_round_trip(letter, n, pad):
    name = f"{letter}{n:02d}" if pad else f"{letter}{n}"
    canon = normalize_sv(name)
    assert normalize_sv(rinex_sv(canon)) == canon
    want = n + (192 if letter == "J" and n <= 10 else 100 if letter == "S" else 0)
    assert canon == f"{letter}{want}"


def test_sort_key_paper_order():
    names = ["E21", "G10", "C16", "J193", "G2", "R7", "B6", "S131", "I5", "Q194"]
    assert sorted(names, key=sv_sort_key) == ["G2", "G10", "R7", "J193", "Q194", "B6", "C16", "E21", "I5",
                                             "S131"]


@pytest.mark.parametrize("bad", ["X", "GX1"])
def test_non_names_pass_through(bad):
    assert normalize_sv(bad) == bad and rinex_sv(bad) == bad
