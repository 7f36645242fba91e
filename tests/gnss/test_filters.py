"""gisvis.gnss.filters: every filter a parameter, and a drop report that adds up (issue #17).

Real GnssLogger log (pixel6.txt, Pixel 7 / Android 14) rewritten by the test: its
``BiasUncertaintyNanos`` raised in chosen epochs, its GLONASS ``State`` cleared, one
line cut in the middle.  The expected counts are read off the written file with plain
string handling (tests/helpers/android_edit.py), not through gisvis's reader.
"""

import inspect
from collections import Counter

import numpy as np
import pytest

from android_edit import constellation_of, edit_raw, raw_records, read_lines, write_lines
from gisvis.errors import InputFormatError, ParameterError
from gisvis.gnss import filters as FL
from gisvis.gnss.readers.android import read_android

RAISED = {0, 3, 4, 5, 9, 17, 30}  # epochs whose BiasUncertaintyNanos goes to 500 ns


@pytest.fixture(scope="module")
def pixel6(shared_data):
    p = shared_data / "gnss/android/measurements/pixel6.txt"
    if not p.is_file():
        pytest.skip(f"{p} missing")
    return p


@pytest.fixture(scope="module")
def raised(pixel6, tmp_path_factory):
    lines = read_lines(pixel6)
    out = edit_raw(lines, "BiasUncertaintyNanos", lambda ep, f: 500.0 if ep in RAISED else None)
    return write_lines(tmp_path_factory.mktemp("f") / "raised.txt", out), out


def test_defaults_are_one_set_everywhere():
    # the same defaults in every function that takes a filter (the CLI's are checked against
    # these functions by tests/cli/test_twins.py)
    from gisvis.gnss.observables import compute_observables
    from gisvis.pipelines.position import run_position, run_position_table
    from gisvis.pipelines.shadow import shadow_match_log

    for fn in (read_android, compute_observables, run_position, run_position_table, shadow_match_log):
        sig = inspect.signature(fn).parameters
        for name, default in FL.FILTER_DEFAULTS.items():
            if fn is run_position_table and name == "check_state":
                continue  # a table's State bits were checked by its reader
            assert sig[name].default == default, (fn.__name__, name)
    # Google's thresholds (GnssThresholds.m MAXTOWUNCNS = 500 ns; SetDataFilter.m fine time
    # BiasUncertaintyNanos < 1e7 ns)
    assert FL.FILTER_DEFAULTS["max_sv_time_sigma_ns"] == 500.0
    assert FL.FILTER_DEFAULTS["max_bias_sigma_ns"] == 1e7


def test_raised_bias_uncertainty_drops_exactly_those_epochs(raised):
    path, lines = raised
    recs = raw_records(lines)
    n_rows = len(recs)
    n_epochs = len({ep for _, ep, _ in recs})
    want_rows = Counter(constellation_of(lines, f) for _, ep, f in recs if ep in RAISED)
    # the default (1e7 ns) keeps every epoch: the uncertainty is common to all satellites
    kept = read_android(path)
    assert kept.drop_report["n_epochs_kept"] == n_epochs == 31
    assert not [f for f in kept.drop_report["filters"] if f["filter"].startswith("Bias")]
    # the old 40 ns default drops the raised epochs, and only them
    strict = read_android(path, max_bias_sigma_ns=40.0)
    rep = strict.drop_report
    bias = next(f for f in rep["filters"] if f["filter"] == "BiasUncertaintyNanos too large")
    assert bias["rows"] == sum(want_rows.values())
    assert bias["epochs"] == len(RAISED)
    assert bias["parameter"] == "max_bias_sigma_ns" and bias["flag"] == "--max-bias-sigma-ns"
    assert bias["value"] == 40.0
    assert {k: v["rows"] for k, v in bias["by_constellation"].items()} == dict(want_rows)
    assert all(v["epochs"] == len(RAISED) for v in bias["by_constellation"].values())
    # the stages add up to what the log lost
    assert rep["n_rows"] == n_rows and rep["n_epochs"] == n_epochs
    assert sum(f["rows"] for f in rep["filters"]) == n_rows - rep["n_rows_kept"] == n_rows - len(strict.raw)
    assert sum(f["epochs"] for f in rep["filters"]) == n_epochs - rep["n_epochs_kept"]
    assert rep["n_epochs_kept"] == strict.raw["epoch"].nunique() == n_epochs - len(RAISED)
    # 7 of 31 epochs (23 %) lost: warned, naming the filter and the flag
    msgs = FL.drop_warnings(rep)
    assert len(msgs) == 1 and "--max-bias-sigma-ns" in msgs[0] and "7 of the log's 31" in msgs[0]
    assert "7" in FL.drop_line(rep) and "BiasUncertaintyNanos too large" in FL.drop_line(rep)


def test_a_constellation_lost_is_named(pixel6, tmp_path):
    lines = read_lines(pixel6)
    glo = edit_raw(lines, "State", lambda ep, f: 0 if constellation_of(lines, f) == "R" else None)
    p = write_lines(tmp_path / "noglo.txt", glo)
    n_r = sum(constellation_of(lines, f) == "R" for _, _, f in raw_records(lines))
    a = read_android(p)
    rep = a.drop_report
    assert rep["by_constellation"]["R"] == {"rows": n_r, "epochs": 31, "rows_kept": 0, "epochs_kept": 0}
    assert "R" not in set(a.raw["constellation"])
    msgs = FL.drop_warnings(rep)
    assert any("constellation R" in m and "--no-check-state" in m for m in msgs)
    # --no-check-state keeps them (their pseudoranges are then the ambiguous ones)
    loose = read_android(p, check_state=False)
    assert loose.drop_report["by_constellation"]["R"]["rows_kept"] > 0


@pytest.mark.parametrize("kw, reason", [
    ({"min_cn0_dbhz": 25.0}, "C/N0 below the floor"),
    ({"drop_multipath": True}, "multipath indicator set"),
    ({"max_sv_time_sigma_ns": 5.0}, "ReceivedSvTimeUncertaintyNanos too large"),
    ({"min_pseudorange_m": 2.2e7}, "implausible pseudorange"),
])
def test_each_filter_removes_what_its_column_says(pixel6, kw, reason):
    base = read_android(pixel6, keep_invalid=True)
    raw = base.raw[base.raw["valid"]]
    col = {"min_cn0_dbhz": raw["cn0_dbhz"] < kw.get("min_cn0_dbhz", 0),
           "drop_multipath": raw["multipath"] == 1,
           "max_sv_time_sigma_ns": raw["received_sv_time_sigma_ns"] > kw.get("max_sv_time_sigma_ns", 0),
           "min_pseudorange_m": raw["pseudorange_m"] < kw.get("min_pseudorange_m", 0)}[next(iter(kw))]
    want = int(np.asarray(col, bool).sum())
    assert want > 0
    got = read_android(pixel6, **kw)
    f = next(x for x in got.drop_report["filters"] if x["filter"] == reason)
    assert f["rows"] == want and len(got.raw) == len(raw) - want
    assert f["flag"] == FL.flag_of(next(iter(kw)))


def test_bad_thresholds_are_parameter_errors(pixel6):
    for kw in ({"max_bias_sigma_ns": 0}, {"max_bias_sigma_ns": "x"}, {"min_cn0_dbhz": float("nan")},
               {"min_pseudorange_m": 5e7}):
        with pytest.raises(ParameterError):
            read_android(pixel6, **kw)
    # inf turns a maximum off, and is written as "inf" (JSON has no infinity)
    a = read_android(pixel6, max_bias_sigma_ns=float("inf"), min_cn0_dbhz=25.0)
    assert FL.json_value(float("inf")) == "inf"
    assert a.drop_report["n_rows"] == 930


def test_truncated_line_error_names_it_and_skip_counts_it(pixel6, tmp_path):
    lines = read_lines(pixel6)
    recs = raw_records(lines)
    i = recs[len(recs) // 2][0]
    cut = list(lines)
    cut[i] = cut[i][: len(cut[i]) // 2]  # one line cut in the middle
    p = write_lines(tmp_path / "cut.txt", cut)
    with pytest.raises(InputFormatError, match=rf"cut.txt:{i + 1}:"):
        read_android(p)
    a = read_android(p, on_bad_lines="skip")
    assert a.drop_report["bad_lines_skipped"] == 1 and a.bad_lines[0][0] == i + 1
    assert a.drop_report["n_rows"] == len(recs) - 1
    assert "1 bad line(s) skipped" in FL.drop_line(a.drop_report)


def test_table_stages_on_a_table_without_a_reader():
    import pandas as pd

    t = pd.DataFrame({"gps_time_ns": [1, 1, 2, 2], "constellation": ["G", "E", "G", "E"],
                      "pseudorange_m": [2e7, 5e7, 2.1e7, 2.2e7], "cn0_dbhz": [40, 20, 30, 45.0],
                      "multipath": pd.array([0, 1, None, 0], dtype="Int64")})
    st = {name: rm.tolist() for name, _, _, rm in FL.table_stages(t, min_cn0_dbhz=25.0,
                                                                   drop_multipath=True)}
    assert st["implausible pseudorange"] == [False, True, False, False]
    assert st["C/N0 below the floor"] == [False, True, False, False]
    assert st["multipath indicator set"] == [False, True, False, False]
    rep = FL.stage_report(np.full(4, -1), [], t["gps_time_ns"], t["constellation"])
    FL.add_stage(rep, "C/N0 below the floor", [False, False, True, False], t["gps_time_ns"],
                 t["constellation"], parameter="min_cn0_dbhz", value=25.0)
    assert rep["n_rows_kept"] == 3 and rep["n_epochs_kept"] == 2
    assert rep["by_constellation"]["G"] == {"rows": 2, "epochs": 2, "rows_kept": 1, "epochs_kept": 1}
    assert rep["filters"][0]["by_constellation"] == {"G": {"rows": 1, "epochs": 1}}
    msg = FL.filtered_out_message(rep)
    assert "--min-cn0-dbhz" in msg


@pytest.mark.parametrize("rel", ["android/measurements/pixel6.txt",
                                 "google_decimeter_2021/Pixel4_GnssLog.txt",
                                 "google_decimeter_2023/2023-09-07-18-59-us-ca/pixel7pro/gnss_log.txt"])
def test_real_logs_drop_reports_add_up(shared_data, rel):
    p = shared_data / "gnss" / rel
    if not p.is_file():
        pytest.skip(f"{p} missing")
    lines = read_lines(p)
    recs = raw_records(lines)
    a = read_android(p, on_bad_lines="skip")  # Pixel4_GnssLog.txt has a corrupt Fix line
    rep = a.drop_report
    # the log's rows and epochs, counted from the text
    assert rep["n_rows"] == len(recs) - sum(1 for ln, _ in a.bad_lines if lines[ln - 1].startswith("Raw,"))
    assert rep["n_epochs"] == len({ep for _, ep, _ in recs})
    per = Counter(constellation_of(lines, f) for _, _, f in recs)
    assert {k: v["rows"] for k, v in rep["by_constellation"].items() if k} == \
        {k: v for k, v in per.items() if k != "?"}
    assert sum(f["rows"] for f in rep["filters"] if f["filter"] != "malformed line (skipped)") \
        == rep["n_rows"] - rep["n_rows_kept"] == rep["n_rows"] - len(a.raw)
    assert rep["n_epochs_kept"] == a.raw["epoch"].nunique()
    # every real log here reports BiasUncertaintyNanos far below both thresholds (5-25 ns):
    # the 1e7 ns default and the former 40 ns keep the same rows on these phones
    assert len(read_android(p, on_bad_lines="skip", max_bias_sigma_ns=40.0).raw) == len(a.raw)
