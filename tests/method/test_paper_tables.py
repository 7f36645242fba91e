"""Reproduce the paper's decision chain from its printed tables (independent truth).

Transcriptions: tests/gnss/paper_tables.py (Tables 8, 12, 16 per-satellite
values and marks; Tables 6/7/10/11/14/15 sky-mask predictions; section 3.2
correlations; Tables 17, 19, 21 final satellites; Tables 18, 20, 22 accuracy).
"""

import math

import pandas as pd
import pytest

from gisvis.gnss.accuracy import rate_of_improvement
from gisvis.method.classify import classify_signals
from gisvis.method.combine import combine_with_skymask, final_table

import paper_tables as P

STATIONS = list(P.TABLES)


def chars_of(station, extra=()):
    rows = list(P.TABLES[station]) + list(extra)
    return pd.DataFrame({
        "sv": [r[0] for r in rows],
        # "**" rows: an EA of 15 deg or less (paper); any value below the mask does.
        "el_deg": [10.0 if r[3] == "**" else 45.0 for r in rows],
        "prc_std_mps": [r[1] for r in rows],
        "cn0_std_dbhz": [r[2] for r in rows],
        "mark": [r[3] for r in rows],
    })


def _invisible(cl):
    return set(cl.loc[cl["signal_reason"] == "Prc+C/N0", "sv"])


@pytest.mark.parametrize("station", STATIONS)
def test_printed_averages_are_means_of_printed_values(station):
    """The "Average" rows are the plain means over the satellites above the EA
    mask (the "**" rows are not in them), rounded to 3 decimals -- for 6 of 7
    stations.  YU2 is the exception: the mean of its 20 printed rows is
    (0.269, 2.379), not (0.264, 2.399).  Adding one satellite with
    Prc std in [0.1475, 0.1685] and C/N0 std in [2.7945, 2.8155] reproduces
    both: G32, received at YU2 (Table 7(a)) and finally selected (Table 17)
    but printed "—" in Table 8.  Averaging over the "—" rows is impossible
    (no values) and including "**" rows impossible (no values printed)."""
    cl = classify_signals(chars_of(station), mask_deg=15)
    prc, cn0 = P.PRINTED_AVERAGES[station]
    got = (round(cl.attrs["prc_avg_mps"], 3), round(cl.attrs["cn0_avg_dbhz"], 3))
    if station != "YU2":
        assert got == pytest.approx((prc, cn0), abs=5e-4 + 1e-12)
        return
    assert got == (0.269, 2.379)            # documented discrepancy of the printed table
    # The reconstruction reproduces the printed averages.
    cl2 = classify_signals(chars_of("YU2", [P.YU2_G32_RECONSTRUCTED]), mask_deg=15)
    assert round(cl2.attrs["prc_avg_mps"], 3) == prc
    assert round(cl2.attrs["cn0_avg_dbhz"], 3) == cn0
    # ... and the interval: sum of 20 printed values fixed, 21st value bounded.
    sp, sc = sum(r[1] for r in P.TABLES["YU2"] if r[3] != "**"), sum(r[2] for r in P.TABLES["YU2"] if r[3] != "**")
    assert 21 * (prc - 5e-4) - sp == pytest.approx(0.1475, abs=2e-4)
    assert 21 * (cn0 + 5e-4) - sc == pytest.approx(2.8155, abs=2e-4)


@pytest.mark.parametrize("station", STATIONS)
def test_rule_reproduces_invisible_marks(station):
    """Prc std >= avg AND C/N0 std >= avg reproduces every "*" of Tables 8, 12, 16,
    with the printed averages and with recomputed ones; "**" rows are "EA"."""
    ch = chars_of(station)
    marked = set(ch.loc[ch["mark"] == "*", "sv"])
    low = set(ch.loc[ch["mark"] == "**", "sv"])
    prc, cn0 = P.PRINTED_AVERAGES[station]
    for cl in (classify_signals(ch, mask_deg=15, prc_avg=prc, cn0_avg=cn0), classify_signals(ch, mask_deg=15)):
        assert set(cl.loc[cl["signal_reason"] == "EA", "sv"]) == low
        if station == "YU2":
            # Documented inconsistency: G15 (0.913 >= 0.264, 3.909 >= 2.399) is
            # invisible in the text but unmarked in Table 8; G23 (0.289, 4.534)
            # is above both averages and unmarked.  The rule marks both.
            assert _invisible(cl) == marked | {"G15", "G23"}
        else:
            assert _invisible(cl) == marked
    assert low >= P.TEXT_LOW_EA.get(station, set())


@pytest.mark.parametrize("station", STATIONS)
def test_text_examples_are_invisible(station):
    cl = classify_signals(chars_of(station), mask_deg=15)
    assert P.TEXT_INVISIBLE_EXAMPLES.get(station, set()) <= _invisible(cl)


def test_a1_text_average_typo_does_not_change_marks():
    """Text: A1 Prc average 0.227; Table 12: 0.277 (and the mean of the printed
    values is 0.2771, so the table is right and the text has a digit swap).
    No A1 satellite has a Prc std between the two, so the marks are the same."""
    ch = chars_of("A1")
    assert P.TEXT_AVERAGES["A1"][0] == 0.227 and P.PRINTED_AVERAGES["A1"][0] == 0.277
    a = classify_signals(ch, prc_avg=0.227, cn0_avg=3.213)
    b = classify_signals(ch, prc_avg=0.277, cn0_avg=3.213)
    assert _invisible(a) == _invisible(b) == set(ch.loc[ch["mark"] == "*", "sv"])
    p = ch["prc_std_mps"].to_numpy()
    assert not ((p > 0.227) & (p < 0.277)).any()


@pytest.mark.parametrize("station", STATIONS)
def test_table1_combination_reproduces_final_tables(station):
    """Signal classes (recomputed averages, YU2 with G32 reconstructed) +
    sky-mask predictions + the text's candidate correlations -> Tables 17/19/21,
    with the common-satellite counts quoted in section 3.2."""
    extra = [P.YU2_G32_RECONSTRUCTED] if station == "YU2" else []
    cl = classify_signals(chars_of(station, extra), mask_deg=15)
    comb = combine_with_skymask(cl, P.PREDICTED_VISIBLE[station], candidate_corr=P.CANDIDATE_CORR[station])
    assert comb.attrs["n_common"] == P.N_COMMON[station]
    cands = set(comb.loc[comb["category"] == "candidate", "sv"])
    assert cands == set(P.CANDIDATE_CORR[station])
    assert set(comb.loc[comb["final"] == "selected", "sv"]) == P.FINAL[station]
    # unobserved predicted satellites are excluded as such
    unobs = P.PREDICTED_VISIBLE[station] - set(cl["sv"])
    assert set(comb.loc[comb["category"] == "not observed", "sv"]) == unobs
    assert (comb.loc[comb["sv"].isin(unobs), "final"] == "excluded").all()
    tab = final_table(comb)
    assert list(tab.columns) == ["GPS", "GLO", "QZS", "BDS", "GAL"]
    listed = {s for col in tab.columns for s in tab[col] if s}
    assert listed == P.FINAL[station]


def test_a3_g20_at_exactly_corr_min_is_selected():
    """A3's G20 has a mean correlation of exactly 0.40 and is selected: the rule is >=."""
    cl = classify_signals(chars_of("A3"))
    comb = combine_with_skymask(cl, P.PREDICTED_VISIBLE["A3"], candidate_corr={"G20": 0.40})
    assert comb.set_index("sv").loc["G20", "final"] == "selected"
    comb = combine_with_skymask(cl, P.PREDICTED_VISIBLE["A3"], candidate_corr={"G20": 0.3999})
    assert comb.set_index("sv").loc["G20", "final"] == "excluded"


@pytest.mark.parametrize("station", STATIONS)
def test_accuracy_tables_rate_of_improvement(station):
    """Tables 18, 20, 22: dX, dY from the coordinates, dD = hypot(dX, dY), and
    Eq. 7 from the printed dD values reproduces the printed rate to the
    printed integer (all seven: 356, 285, 880, 33, 356, 6, 5 %)."""
    (te, tn), wls, sm, rate = P.ACCURACY[station]
    for e, n, dx, dy, dd in (wls, sm):
        assert e - te == pytest.approx(dx, abs=1.5e-3)
        assert n - tn == pytest.approx(dy, abs=1.5e-3)
        assert math.hypot(dx, dy) == pytest.approx(dd, abs=1.5e-3)
    r = rate_of_improvement(wls[4], sm[4])
    assert round(r) == rate
    assert abs(r - rate) < 0.5
