"""Measurement filters: their parameters, defaults and the drop report (issue #17).

Every check that removes measurement rows on the way from a log to a position is a
named parameter (:data:`FILTER_DEFAULTS`) of :func:`gisvis.gnss.readers.android.read_android`
and of every function above it (``compute_observables``, ``run_position``,
``run_position_table``, ``shadow_match_log``, the batches), and a flag of the same
spelling on the command line (``gisvis.cli.options.measurement_filter_options``).

Defaults follow Google's GPS Measurement Tools (``GnssThresholds.m``,
``SetDataFilter.m``, ``ProcessGnssMeas.m``): ``ReceivedSvTimeUncertaintyNanos`` below
500 ns (``MAXTOWUNCNS``), code lock and time of week decoded in ``State``, and, as
the "fine time" filter there, ``BiasUncertaintyNanos`` below 1e7 ns (10 ms).  The bias
uncertainty only blurs the receive time common to every satellite of an epoch, which
the WLS clock absorbs; 40 ns (the former default) rejected whole logs of older phones
that report hundreds of ns.  No C/N0 floor, no multipath rejection and no elevation
mask in Google's WLS: they are off by default and there to be turned on.

The **drop report** is a JSON-ready dict: ``n_rows``/``n_epochs`` of the log,
``n_rows_kept``/``n_epochs_kept``, ``bad_lines_skipped``, ``by_constellation``
(rows/epochs in the log and kept) and ``filters``, one entry per stage that removed
something: ``filter`` (the reason), ``parameter`` and ``flag`` that set it (None for a
check with no threshold), ``value``, ``rows`` and ``epochs`` removed and the same per
constellation.  Stages are sequential: a row counts under the first stage it fails,
and an epoch (a constellation's epoch) under the stage that removed its last row, so
the rows and epochs of the stages add up to what the log lost.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "FILTER_DEFAULTS",
    "REASON_PARAMETERS",
    "flag_of",
    "json_value",
    "stage_report",
    "add_stage",
    "table_stages",
    "drop_warnings",
    "drop_line",
    "filtered_out_message",
    "LOSS_WARN_FRACTION",
]

#: Filter parameter -> default (the same in every function and flag that takes it).
FILTER_DEFAULTS = {
    "max_bias_sigma_ns": 1e7,
    "max_sv_time_sigma_ns": 500.0,
    "max_time_offset_ns": 1e9,
    "min_pseudorange_m": 1.0e7,
    "max_pseudorange_m": 4.5e7,
    "min_cn0_dbhz": 0.0,
    "drop_multipath": False,
    "check_state": True,
}

#: Drop reason -> the parameter that relaxes it (reasons without one are data faults).
REASON_PARAMETERS = {
    "BiasUncertaintyNanos too large": "max_bias_sigma_ns",
    "TimeOffsetNanos too large": "max_time_offset_ns",
    "state: no code lock": "check_state",
    "state: time of week/day not known": "check_state",
    "state: millisecond ambiguity": "check_state",
    "ReceivedSvTimeUncertaintyNanos too large": "max_sv_time_sigma_ns",
    "implausible pseudorange": "min_pseudorange_m",
    "C/N0 below the floor": "min_cn0_dbhz",
    "multipath indicator set": "drop_multipath",
    "elevation below the WLS mask": "wls_mask_deg",
    "malformed line (skipped)": "on_bad_lines",
}

#: A run that loses more than this share of the log's epochs warns.
LOSS_WARN_FRACTION = 0.2

_SWITCHES = {"check_state": "--no-check-state", "drop_multipath": "--no-drop-multipath"}


def flag_of(parameter):
    """The command-line flag that relaxes ``parameter`` (``max_bias_sigma_ns`` -> ``--max-bias-sigma-ns``)."""
    if parameter is None:
        return None
    if parameter in _SWITCHES:
        return _SWITCHES[parameter]
    if parameter == "min_pseudorange_m":
        return "--min-pseudorange-m / --max-pseudorange-m"
    return "--" + parameter.replace("_", "-")


def _groups(epoch, const):
    """Integer ids of the epochs and of the (epoch, constellation) pairs."""
    e = np.unique(np.asarray(epoch), return_inverse=True)[1].reshape(-1)
    c = np.asarray(const).astype(str)
    letters, ci = np.unique(c, return_inverse=True)
    pair = e.astype(np.int64) * max(len(letters), 1) + ci.reshape(-1)
    return e, c, letters, np.unique(pair, return_inverse=True)[1].reshape(-1), pair


def _last_stage(group, stage, n_groups):
    """Per group, the highest stage index of its rows (= n_stages when a row survives)."""
    out = np.full(n_groups, -1, np.int64)
    np.maximum.at(out, group, stage)
    return out


def stage_report(stage, names, epoch, const, *, values=None, bad_lines=0):
    """The drop report of sequential filters.

    Parameters
    ----------
    stage : array_like of int, shape (N,)
        Per row, the index in ``names`` of the first filter it fails, -1 when it passes all.
    names : sequence of str
        The filters (reasons), in the order they are applied.
    epoch, const : array_like, shape (N,)
        Epoch key and constellation letter of each row.
    values : dict, optional
        Parameter -> value of the run (written beside each filter).
    bad_lines : int, default 0
        Lines left out by ``on_bad_lines="skip"`` (reported, not in the row counts).

    Returns
    -------
    dict
        The drop report (module docstring).
    """
    values = values or {}
    names = list(names)
    k = len(names)
    st = np.asarray(stage, np.int64).reshape(-1)
    st = np.where(st < 0, k, st)  # k: kept
    e, c, letters, pair, _ = _groups(epoch, const)
    ne = int(e.max()) + 1 if e.size else 0
    npair = int(pair.max()) + 1 if pair.size else 0
    ep_last = _last_stage(e, st, ne)
    pair_last = _last_stage(pair, st, npair)
    pair_const = np.empty(npair, dtype=object)
    pair_const[pair] = c
    rep = {
        "n_rows": int(st.size), "n_epochs": ne,
        "n_rows_kept": int((st == k).sum()), "n_epochs_kept": int((ep_last == k).sum()),
        "bad_lines_skipped": int(bad_lines),
        "by_constellation": {},
        "filters": [],
    }
    for L in letters:
        m = c == L
        pm = pair_const == L
        rep["by_constellation"][str(L)] = {
            "rows": int(m.sum()), "epochs": int(pm.sum()),
            "rows_kept": int((st[m] == k).sum()), "epochs_kept": int((pair_last[pm] == k).sum())}
    rows_at = np.bincount(st, minlength=k + 1)
    eps_at = np.bincount(ep_last, minlength=k + 1)
    for i, name in enumerate(names):
        if rows_at[i] == 0:
            continue
        by = {}
        for L in letters:
            r = int(((st == i) & (c == L)).sum())
            ep = int(((pair_last == i) & (pair_const == L)).sum())
            if r:
                by[str(L)] = {"rows": r, "epochs": ep}
        rep["filters"].append(_entry(name, values, int(rows_at[i]), int(eps_at[i]), by))
    if bad_lines:
        rep["filters"].insert(0, _entry("malformed line (skipped)", values, int(bad_lines), 0, {}))
    return rep


def json_value(v):
    """A filter value for JSON: ``inf`` (a filter turned off) as the string ``"inf"``."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, float, np.floating, np.integer)):
        f = float(v)
        return "inf" if f == float("inf") else f
    return v


def _entry(name, values, rows, epochs, by):
    par = REASON_PARAMETERS.get(name)
    val = json_value(values.get(par)) if par else None
    if par == "min_pseudorange_m":
        val = [json_value(values.get("min_pseudorange_m")), json_value(values.get("max_pseudorange_m"))]
    return {"filter": name, "parameter": par, "flag": flag_of(par), "value": val,
            "rows": rows, "epochs": epochs, "by_constellation": by}


def add_stage(report, name, removed, epoch, const, *, parameter=None, value=None):
    """Append a later filter stage (rows of the kept set it removes) to a drop report, in place.

    Parameters
    ----------
    report : dict
        A drop report whose kept rows are the rows given here.
    name : str
        The stage, e.g. ``"no ephemeris"``, ``"elevation below the WLS mask"``.
    removed : array_like of bool, shape (N,)
        Rows (of the kept set) this stage removes.
    epoch, const : array_like, shape (N,)
    parameter, value : optional
        The parameter that sets the stage and its value (``flag`` follows from it).

    Returns
    -------
    dict
        ``report``.
    """
    rm = np.asarray(removed, bool).reshape(-1)
    if not rm.any():
        return report
    e, c, letters, pair, _ = _groups(epoch, const)
    kept_e = np.zeros(int(e.max()) + 1 if e.size else 0, bool)
    kept_e[e[~rm]] = True
    npair = int(pair.max()) + 1 if pair.size else 0
    kept_p = np.zeros(npair, bool)
    kept_p[pair[~rm]] = True
    pair_const = np.empty(npair, dtype=object)
    pair_const[pair] = c
    lost_e = int((~kept_e).sum())
    by = {}
    for L in letters:
        r = int((rm & (c == L)).sum())
        ep = int(((~kept_p) & (pair_const == L)).sum())
        b = report["by_constellation"].setdefault(str(L), {"rows": 0, "epochs": 0, "rows_kept": 0,
                                                           "epochs_kept": 0})
        b["rows_kept"] = max(0, b["rows_kept"] - r)
        b["epochs_kept"] = max(0, b["epochs_kept"] - ep)
        if r:
            by[str(L)] = {"rows": r, "epochs": ep}
    report["n_rows_kept"] = max(0, report["n_rows_kept"] - int(rm.sum()))
    report["n_epochs_kept"] = max(0, report["n_epochs_kept"] - lost_e)
    par = parameter if parameter is not None else REASON_PARAMETERS.get(name)
    report["filters"].append({"filter": name, "parameter": par, "flag": flag_of(par),
                              "value": json_value(value),
                              "rows": int(rm.sum()), "epochs": lost_e, "by_constellation": by})
    return report


def table_stages(table, *, max_bias_sigma_ns=1e7, max_sv_time_sigma_ns=500.0,
                 max_time_offset_ns=1e9, min_pseudorange_m=1.0e7, max_pseudorange_m=4.5e7,
                 min_cn0_dbhz=0.0, drop_multipath=False):
    """The row filters of the reader, on a measurement table's columns (where it has them).

    For tables that did not come through :func:`gisvis.gnss.readers.android.read_android`
    (a GSDC ``device_gnss.csv``, a table built in Python); on a table that did, the
    rows already pass and nothing is removed.  The ``State`` checks need the
    reader's per-constellation bits and are not repeated.

    Returns
    -------
    list of (reason, parameter, value, removed)
        ``removed``: bool array over the table's rows, each stage on its own (the
        caller applies them in order).
    """
    n = len(table)

    def col(*names):
        for c in names:
            if c in table:
                return table[c].astype("float64").to_numpy()  # nullable Int64: NA -> NaN
        return None

    out = []

    def above(v, lim):
        return np.zeros(n, bool) if v is None else (np.isfinite(v) & (v > lim))

    out.append(("BiasUncertaintyNanos too large", "max_bias_sigma_ns", max_bias_sigma_ns,
                above(col("bias_sigma_ns", "BiasUncertaintyNanos"), max_bias_sigma_ns)))
    toff = col("time_offset_ns", "TimeOffsetNanos")
    out.append(("TimeOffsetNanos too large", "max_time_offset_ns", max_time_offset_ns,
                above(None if toff is None else np.abs(toff), max_time_offset_ns)))
    out.append(("ReceivedSvTimeUncertaintyNanos too large", "max_sv_time_sigma_ns", max_sv_time_sigma_ns,
                above(col("received_sv_time_sigma_ns", "ReceivedSvTimeUncertaintyNanos"),
                      max_sv_time_sigma_ns)))
    pr = col("pseudorange_m")
    bad_pr = np.zeros(n, bool) if pr is None else \
        (np.isfinite(pr) & ((pr < min_pseudorange_m) | (pr > max_pseudorange_m)))
    out.append(("implausible pseudorange", "min_pseudorange_m",
                [json_value(min_pseudorange_m), json_value(max_pseudorange_m)], bad_pr))
    cn0 = col("cn0_dbhz", "Cn0DbHz")
    out.append(("C/N0 below the floor", "min_cn0_dbhz", min_cn0_dbhz,
                np.zeros(n, bool) if cn0 is None or not min_cn0_dbhz > 0 else
                (np.isfinite(cn0) & (cn0 < min_cn0_dbhz))))
    mp = col("multipath", "MultipathIndicator")
    out.append(("multipath indicator set", "drop_multipath", bool(drop_multipath),
                np.zeros(n, bool) if mp is None or not drop_multipath else (mp == 1)))
    return out


def _worst(filters, key="epochs", const=None):
    """The filter entry that removed the most (epochs, then rows), one with a flag preferred."""
    def score(f):
        d = f if const is None else f["by_constellation"].get(const, {"rows": 0, "epochs": 0})
        return (d[key], d["rows"])
    cand = [f for f in filters if score(f)[1] > 0]
    if not cand:
        return None
    with_flag = [f for f in cand if f["flag"]]
    return max(with_flag or cand, key=score)


def _name(f):
    if f is None:
        return "the measurement filters"
    if f["flag"]:
        return f"filter '{f['filter']}' ({f['parameter']}={f['value']!r}; relax it with {f['flag']})"
    return f"check '{f['filter']}'"


def filtered_out_message(report, source=""):
    """The message of a run that keeps no epoch: which filter removed them and the flag to relax it."""
    where = f"{source}: " if source else ""
    worst = _worst(report["filters"])
    return (f"{where}the measurement filters removed all {report['n_epochs']} epochs of the log "
            f"({report['n_rows']} rows); most by {_name(worst)}")


def drop_warnings(report, n_epochs_solved=None, fraction=LOSS_WARN_FRACTION):
    """Warning messages of a drop report: > ``fraction`` of the epochs lost, a constellation lost.

    A constellation lost warns when a filter with a flag removed the most of its rows
    (not when its satellites have no ephemeris or state: SBAS without broadcast orbits).

    Parameters
    ----------
    report : dict
    n_epochs_solved : int, optional
        Epochs with a position (default the epochs kept by the filters).
    fraction : float, default 0.2

    Returns
    -------
    list of str
    """
    out = []
    n = report["n_epochs"]
    kept = report["n_epochs_kept"] if n_epochs_solved is None else min(n_epochs_solved,
                                                                      report["n_epochs_kept"])
    if n and (n - kept) > fraction * n:
        worst = _worst(report["filters"])
        out.append(f"{n - kept} of the log's {n} epochs ({100 * (n - kept) / n:.0f} %) were lost; "
                   f"most by {_name(worst)}")
    for L, b in report["by_constellation"].items():
        if b["rows"] and not b["rows_kept"]:
            worst = _worst(report["filters"], const=L)
            if worst is None or not worst["flag"]:
                continue  # no ephemeris / state for a system: the data's limit, not a setting
            out.append(f"every row of constellation {L} ({b['rows']} rows) was removed; "
                       f"most by {_name(worst)}")
    return out


def drop_line(report, n_epochs_solved=None):
    """The one console line of a drop report (totals, then the stages that removed rows)."""
    parts = [f"{f['filter']} {f['rows']}" + (f"/{f['epochs']} ep" if f["epochs"] else "")
             for f in report["filters"] if f["filter"] != "malformed line (skipped)"]
    solved = "" if n_epochs_solved is None else f", {n_epochs_solved} solved"
    line = (f"measurements: {report['n_rows_kept']}/{report['n_rows']} rows and "
            f"{report['n_epochs_kept']}/{report['n_epochs']} epochs kept{solved}")
    if report.get("bad_lines_skipped"):
        line += f", {report['bad_lines_skipped']} bad line(s) skipped"
    if parts:
        line += " (dropped: " + "; ".join(parts) + ")"
    return line
