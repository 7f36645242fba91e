"""GSDC derived tables as observables: Google's satellite states in place of navigation files.

:func:`gsdc_observables` turns a table read by :func:`gisvis.gnss.readers.gsdc.read_gsdc`
into the :class:`~gisvis.gnss.observables.Observables` that
:func:`gisvis.gnss.observables.compute_observables` would give for a raw log and a
navigation file, so :func:`gisvis.pipelines.position.run_position` (``gisvis position``)
runs on a ``device_gnss.csv`` exactly as on a GnssLogger log: the states, clock biases,
inter-signal biases and iono / tropo delays are Google's (see the reader's docstring for the
correction model); no navigation file is read.

* The 2022 / 2023 layouts carry Google's elevation and azimuth; they are used as given.
* The 2021 ``*_derived.csv`` has none: they are computed (:func:`gisvis.gnss.geometry.add_el_az`)
  from a coarse receiver position, the median of a first per-epoch WLS pass (equal weights),
  as ``compute_observables(receiver="auto")`` does for a log without ``Fix`` records.
* No layout has the phone's ``Fix`` records, so :attr:`Observables.fix` is None (the
  pipeline's ``initial="fix"`` then falls back to the WLS mean, with a warning).
* Rows that Google left without a pseudorange or a state keep ``eph_ok`` False and are
  counted in :attr:`Observables.ephemeris_report` under ``"no state in the GSDC table"``.

:func:`gsdc_wls_defaults` is the all-satellite WLS model that ``run_position`` uses for
such a table when the caller names none: one receiver clock (Google's ``IsrbMeters``
already removed the inter-signal biases, so per-constellation clocks only spend
redundancy), and elevation + C/N0 weights where the table has both (2022 / 2023).  The
``RawPseudorangeUncertaintyMeters`` of these tables is the phone's code-tracking noise
alone; the pseudoranges also carry what Google's corrections leave (its ISRB estimate,
the broadcast iono / tropo models) and multipath, which grow at low elevation and low
C/N0 and differ by constellation.  On the GSDC 2022 log the claimed sigma ranks the
constellations the wrong way round: against the truth position, BeiDou B1I rows claim
2.1 m and are 3.9 m off (median), GLONASS rows claim 24 m and are 6.2 m off.  1/sigma^2
weights there put the fix 8.6 m from the truth (median; Google's WLS: 2.5 m); elevation +
C/N0 weights give 2.5 m, and beat Google's WLS on the 2023 log too (2.6 m against 2.75 m;
``benchmarks/bench_real_logs.py``).  The 2021 tables have no C/N0, so they keep the
claimed sigma.

:func:`is_gsdc_table` recognises such a file by its header line, for the pipeline's branch.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from gisvis.gnss.readers.gsdc import GsdcLog, gsdc_layout, read_gsdc

__all__ = ["NO_STATE_REASON", "gsdc_observables", "gsdc_wls_defaults", "is_gsdc_table"]

#: ``ephemeris_report`` reason of rows that Google left without a satellite state.
NO_STATE_REASON = "no state in the GSDC table"


def is_gsdc_table(log) -> bool:
    """Whether ``log`` is a GSDC derived table (a path to one, or a :class:`GsdcLog`).

    Parameters
    ----------
    log : path-like, GsdcLog or anything else
        Anything that is neither gives False (a GnssLogger log, a RINEX file, a DataFrame).

    Returns
    -------
    bool
    """
    if isinstance(log, GsdcLog):
        return True
    if not isinstance(log, (str, bytes)) and not hasattr(log, "__fspath__"):
        return False
    return gsdc_layout(log) is not None


def gsdc_wls_defaults(table) -> dict:
    """The all-satellite WLS model for a GSDC table when the caller names none.

    Parameters
    ----------
    table : pandas.DataFrame
        The measurement table of :func:`gsdc_observables` (``Observables.table``).

    Returns
    -------
    dict
        ``{"weights": ..., "clocks": "single"}``: ``weights`` is ``"cn0_el"`` when
        some row with a satellite state has both a finite ``cn0_dbhz`` and
        ``el_deg`` (the 2022 / 2023 layouts), else ``"sigma"`` (the 2021 tables carry
        no C/N0).  See the module docstring for why.
    """
    ok = table["eph_ok"].to_numpy(bool) if "eph_ok" in table else np.ones(len(table), bool)
    have = ok.copy()
    for c in ("cn0_dbhz", "el_deg"):
        have &= np.isfinite(table[c].to_numpy(np.float64)) if c in table else False
    return {"weights": "cn0_el" if have.any() else "sigma", "clocks": "single"}


def gsdc_observables(log):
    """Observables of a GSDC ``device_gnss.csv`` (2022, 2023) or 2021 ``*_derived.csv``.

    Parameters
    ----------
    log : path-like or GsdcLog
        The table (:func:`gisvis.gnss.readers.gsdc.read_gsdc` reads a path).

    Returns
    -------
    gisvis.gnss.observables.Observables
        ``table``: the reader's table (every row; ``eph_ok`` False where Google has no
        state); ``filter_report``: empty (Google's table went through no gisvis
        measurement check: its rows are Google's); ``ephemeris_report`` as
        :func:`~gisvis.gnss.observables.compute_observables` writes it;
        ``receiver_ecef``: the median of Google's WLS positions (2022 / 2023) or of a
        first WLS pass (2021); ``fix`` None; ``params["google_wls_epochs"]``: the epochs
        with a Google WLS position.

    Raises
    ------
    InputNotFoundError, InputFormatError, EmptyInputError
        See :func:`~gisvis.gnss.readers.gsdc.read_gsdc`.
    EphemerisError
        No row of the table has a satellite state.
    """
    from gisvis.errors import EphemerisError
    from gisvis.gnss.observables import Observables

    g = log if isinstance(log, GsdcLog) else read_gsdc(log)
    table = g.table
    ok = table["eph_ok"].to_numpy(bool)
    if not ok.any():
        raise EphemerisError(f"{g.source}: no row has a satellite state and a pseudorange "
                             "(RawPseudorangeMeters / SvPositionXEcefMeters all empty)")
    rx, rx_source = _receiver(g)
    if g.layout == "derived_2021":
        from gisvis.gnss.geometry import add_el_az

        table = add_el_az(table, rx)
    report = pd.DataFrame({"reason": pd.Series([], dtype=object),
                           "count": pd.Series([], dtype=np.int64),
                           "n_failing": pd.Series([], dtype=np.int64)})
    params = {"log": g.source, "layout": g.layout, "nav": None, "sp3": None, "clk": None,
              "states": "GSDC table", "receiver_source": rx_source,
              "n_rows_in_file": int(g.n_rows_in_file),
              "google_wls_epochs": 0 if g.google_wls is None else int(
                  np.isfinite(g.google_wls["x_ecef_m"].to_numpy(float)).sum())}
    return Observables(table=table, filter_report=report, ephemeris_report=_ephemeris_report(table),
                       receiver_ecef=rx, receiver_source=rx_source, source=g.source, params=params,
                       inputs=[g.source], fix=None)


def _receiver(g):
    """Session receiver position: Google's WLS median, else a first equal-weight WLS pass."""
    w = g.google_wls
    if w is not None:
        xyz = w[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy(np.float64)
        xyz = xyz[np.isfinite(xyz).all(axis=1)]
        if len(xyz):
            return np.median(xyz, axis=0), f"GSDC WlsPosition median (n={len(xyz)})"
    from gisvis.errors import InsufficientSatellitesError
    from gisvis.gnss.wls import solve_wls

    t = g.table.loc[g.table["eph_ok"].to_numpy(bool)]
    try:
        f = solve_wls(t, weights="equal", clocks="constellation")
    except InsufficientSatellitesError:
        return None, "none"
    xyz = f[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy(np.float64)
    good = np.isfinite(xyz).all(axis=1) & ~f["outlier"].to_numpy(bool) if "outlier" in f else \
        np.isfinite(xyz).all(axis=1)
    if not good.any():
        return None, "none"
    return np.median(xyz[good], axis=0), f"wls median (n={int(good.sum())})"


def _ephemeris_report(table):
    """Per satellite with a pseudorange: rows / epochs without a state (compute_observables' layout)."""
    has_pr = np.isfinite(table["pseudorange_m"].to_numpy(np.float64))
    t = table.loc[has_pr, ["sv", "constellation", "gps_time_ns", "eph_ok"]]
    rows = []
    for sv, d in t.groupby("sv", sort=False):
        ok = d["eph_ok"].to_numpy(bool)
        per_ep = d.groupby("gps_time_ns")["eph_ok"].any()
        miss = int((~ok).sum())
        rows.append({"sv": sv, "constellation": d["constellation"].iloc[0], "n_rows": len(d),
                     "n_rows_missing": miss, "n_epochs": len(per_ep),
                     "n_epochs_missing": int((~per_ep).sum()),
                     "reason": NO_STATE_REASON if miss else ""})
    cols = ["sv", "constellation", "n_rows", "n_rows_missing", "n_epochs", "n_epochs_missing", "reason"]
    return pd.DataFrame(rows, columns=cols)
