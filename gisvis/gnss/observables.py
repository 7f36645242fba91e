"""The observables pipeline: a measurement log -> per-signal table with satellite geometry.

:func:`compute_observables` glues the readers and models of :mod:`gisvis.gnss`:

1. the log is read by content (``RINEX VERSION / TYPE`` on the first line:
   :func:`~gisvis.gnss.readers.rinex_obs.read_rinex_obs`; ``# Raw,`` header / ``Raw,``
   records: :func:`~gisvis.gnss.readers.android.read_android`; plain or gzip); an already read
   :class:`~gisvis.gnss.readers.android.AndroidLog` or measurement DataFrame is accepted too;
2. navigation (``nav``), precise orbit (``sp3``) and clock (``clk``) files are
   read (a path or a list of paths each; already read objects pass through);
3. the receiver position is resolved (``receiver=``, see below);
4. :func:`~gisvis.gnss.geometry.add_sv_states` adds the satellite states at the
   transmit time (receive-time ECEF frame, Sagnac applied), ``sv_clock_m``,
   ``iono_m`` (Klobuchar, needs ``nav``) and ``tropo_m``, and
   :func:`~gisvis.gnss.geometry.add_el_az` the elevation and azimuth.

Satellite names: one convention everywhere (:func:`gisvis.gnss.signals.normalize_sv`):
``"G5"``, ``"J193"``, GLONASS by orbital slot ``"R7"``.  The readers of logs,
navigation and SP3 files all store these names, so they match directly.  A
GLONASS measurement whose slot is unknown (Android svid 93-106 = frequency
channel + 100) cannot be matched to an ephemeris and is flagged.

No guessing: a row whose satellite has no valid ephemeris at that time (no
record, the nearest record older than the per-system age limit of
:data:`gisvis.gnss.orbits.DEFAULT_MAX_AGE_S`, outside the precise orbits, or
an orbit without a clock value) keeps NaN states and geometry,
``eph_ok`` False, and is counted in :attr:`Observables.ephemeris_report`.  If
no row at all has one, :class:`~gisvis.errors.EphemerisError` names the log,
the navigation files and both time spans.

Receiver position (``receiver=``):

* ``(x, y, z)`` -- ECEF metres, used as given;
* ``"auto"`` -- the mean (in ECEF) of the log's ``Fix`` records with a finite
  latitude, longitude and altitude, provider ``GPS`` preferred (all providers
  when it has none); without fixes, a coarse position: the median of the
  per-epoch WLS fixes (:func:`gisvis.gnss.wls.solve_wls`, equal weights, no
  atmosphere) of a first pass without receiver;
* ``None`` -- no receiver: ``el_deg``, ``az_deg``, ``iono_m``, ``tropo_m`` are NaN
  and the Sagnac travel time comes from the pseudorange.

One position serves the whole session (the paper's static phone); for a
moving receiver, per-epoch positions matter little for the geometry (100 m
move 0.0003 deg of elevation) but they do for a position solution.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pandas as pd

from gisvis._validate import existing_file
from gisvis.errors import (EmptyInputError, EphemerisError, InputFormatError,
                           InsufficientSatellitesError, MeasurementsFilteredError, ParameterError)

__all__ = [
    "fix_mean_ecef",
    "Observables",
    "compute_observables",
    "write_observables",
    "read_observables",
    "read_measurements",
    "GEOMETRY_COLUMNS",
]

#: Columns added by :func:`compute_observables` (besides the measurement columns).
GEOMETRY_COLUMNS = (
    "sv_x_m", "sv_y_m", "sv_z_m", "sv_vx_mps", "sv_vy_mps", "sv_vz_mps", "sv_clock_m",
    "sv_clock_drift_mps", "tx_time_gps_s", "iono_m", "tropo_m", "el_deg", "az_deg", "eph_ok",
)

_NS = 1_000_000_000
_GPS_EPOCH = datetime(1980, 1, 6, tzinfo=timezone.utc)
_FORMAT = "gisvis-observables"
# ECEF radius of a plausible receiver (m): catches lat/lon or km passed as ECEF.
_RADIUS_LIMITS_M = (6.2e6, 6.6e6)


@dataclass(frozen=True)
class Observables:
    """Result of :func:`compute_observables`.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per epoch x satellite x signal: the measurement columns of the
        reader plus :data:`GEOMETRY_COLUMNS`.
    filter_report : pandas.DataFrame
        Rows rejected by the reader, ``reason, count, n_failing`` (Android:
        :attr:`gisvis.gnss.readers.android.AndroidLog.filter_report`; RINEX: rows
        without a code observation).
    ephemeris_report : pandas.DataFrame
        One row per satellite with a valid pseudorange: ``sv, constellation,
        n_rows, n_rows_missing, n_epochs, n_epochs_missing, reason`` (why rows
        lack an ephemeris, "" when none does).  Totals in
        :meth:`ephemeris_summary`.
    receiver_ecef : ndarray, shape (3,), or None
    receiver_source : str
        ``"given"``, ``"fix mean (GPS, n=12)"``, ``"wls median (n=30)"`` or ``"none"``.
    fix : pandas.DataFrame or None
        The log's own ``Fix`` records (:attr:`gisvis.gnss.readers.android.AndroidLog.fix`;
        None for a RINEX log, a table or a log without Fix lines), e.g. for the phone's Fix mean
        (``initial="fix"`` of :func:`gisvis.pipelines.position.run_position`).
    source : str
        The log read (or ``"<AndroidLog>"``/``"<DataFrame>"``).
    params : dict
        Parameters of the run (JSON-serialisable), for provenance.
    inputs : list of str
        Input files (log, nav, sp3, clk) for provenance hashes.
    drop_report : dict
        Rows and epochs each measurement filter removed, per constellation, the
        rows without an ephemeris last (:mod:`gisvis.gnss.filters`); also in the
        written metadata.
    """

    table: pd.DataFrame
    filter_report: pd.DataFrame
    ephemeris_report: pd.DataFrame
    receiver_ecef: np.ndarray | None
    receiver_source: str
    source: str
    params: dict = field(default_factory=dict)
    inputs: list = field(default_factory=list)
    fix: pd.DataFrame | None = None
    drop_report: dict = field(default_factory=dict)

    def ephemeris_summary(self) -> dict:
        """Totals of :attr:`ephemeris_report` over the measurement rows with a pseudorange.

        Returns
        -------
        dict
            ``n_rows, n_rows_missing`` (rows without valid ephemeris),
            ``n_epochs, n_epochs_missing`` (epochs where no row has one),
            ``n_epochs_partial`` (epochs where some rows lack one),
            ``n_sv, n_sv_missing`` (satellites without any valid row).
        """
        t = self.table
        has_pr = np.isfinite(t["pseudorange_m"].to_numpy(np.float64))
        if "valid" in t:
            has_pr &= t["valid"].to_numpy(bool)
        ok = t["eph_ok"].to_numpy(bool)
        ep = pd.DataFrame({"t": t["gps_time_ns"].to_numpy()[has_pr], "ok": ok[has_pr]})
        per_ep = ep.groupby("t")["ok"].agg(["any", "all"])
        rep = self.ephemeris_report
        return {
            "n_rows": int(has_pr.sum()),
            "n_rows_missing": int((has_pr & ~ok).sum()),
            "n_epochs": int(len(per_ep)),
            "n_epochs_missing": int((~per_ep["any"]).sum()),
            "n_epochs_partial": int((per_ep["any"] & ~per_ep["all"]).sum()),
            "n_sv": int(len(rep)),
            "n_sv_missing": int((rep["n_rows_missing"] == rep["n_rows"]).sum()),
        }


# --------------------------------------------------------------------------- readers

def _sniff(path: Path) -> str:
    """"rinex" or "android" by content (gzip inflated); the extension only breaks a tie."""
    from gisvis.gnss.readers.text import head_bytes, logical_suffix

    head = head_bytes(path, 65536)
    first = head.split(b"\n", 1)[0]
    if b"RINEX VERSION / TYPE" in first:
        return "rinex"
    if b"# Raw," in head or b"\nRaw," in head or head.startswith(b"Raw,"):
        return "android"
    ext = logical_suffix(path)
    if ext == ".rnx" or (len(ext) == 4 and ext[-1] == "o" and ext[1:3].isdigit()):
        return "rinex"
    if ext == ".txt":
        return "android"
    raise InputFormatError(f"{path}: neither a GnssLogger raw log ('# Raw,' header) nor a RINEX "
                           "observation file ('RINEX VERSION / TYPE')")


def _epoch_key(table):
    return table["epoch"].to_numpy() if "epoch" in table else table["gps_time_ns"].to_numpy()


def _table_drop_report(table, removed, reason, bad_lines=0, values=None):
    from gisvis.gnss.filters import stage_report

    stage = np.where(np.asarray(removed, bool), 0, -1)
    const = table["constellation"].astype(str).to_numpy() if "constellation" in table \
        else np.full(len(table), "?")
    return stage_report(stage, [reason], _epoch_key(table), const, values=values, bad_lines=bad_lines)


def read_measurements(log, *, keep_invalid=False, on_bad_lines="error", **filters):
    """Read a measurement log into ``(table, filter_report, fixes, source, kind, drop_report)``.

    Parameters
    ----------
    log : path-like, AndroidLog or pandas.DataFrame
    keep_invalid : bool, default False
        Keep rejected rows (``valid`` False, NaN pseudorange where none can be formed).
    on_bad_lines : {"error", "skip"}, default "error"
        A truncated or corrupt line: an InputFormatError naming file and line, or
        left out and counted (GnssLogger logs; RINEX files where the reader takes it).
    **filters
        The measurement filters of :func:`gisvis.gnss.readers.android.read_android`
        (:data:`gisvis.gnss.filters.FILTER_DEFAULTS`); a RINEX file has only the
        code-observation check.

    Returns
    -------
    table : pandas.DataFrame
    filter_report : pandas.DataFrame
    fixes : pandas.DataFrame or None
    source : str
    kind : {"android", "rinex", "table"}
    drop_report : dict
        :func:`gisvis.gnss.filters.stage_report` of the reader's checks.
    """
    from gisvis.gnss.readers.android import AndroidLog, read_android

    if isinstance(log, AndroidLog):
        return log.raw, log.filter_report, log.fix, log.source, "android", \
            _copy_report(log.drop_report) or _table_drop_report(log.raw, np.zeros(len(log.raw), bool), "")
    if isinstance(log, pd.DataFrame):
        rep = pd.DataFrame({"reason": pd.Series([], dtype=object), "count": pd.Series([], dtype=np.int64),
                            "n_failing": pd.Series([], dtype=np.int64)})
        drops = _table_drop_report(log, np.zeros(len(log), bool), "") if "gps_time_ns" in log else {}
        return log, rep, None, "<DataFrame>", "table", drops
    path = existing_file(log)
    if _sniff(path) == "android":
        a = read_android(path, keep_invalid=keep_invalid, on_bad_lines=on_bad_lines, **filters)
        return a.raw, a.filter_report, a.fix, str(path), "android", a.drop_report
    from gisvis.gnss.readers.rinex_obs import read_rinex_obs

    t = read_rinex_obs(path, on_bad_lines=on_bad_lines)
    no_code = ~np.isfinite(t["pseudorange_m"].to_numpy(np.float64))
    rep = pd.DataFrame({"reason": ["no code (C) observation"], "count": [int(no_code.sum())],
                        "n_failing": [int(no_code.sum())]})
    n_bad = len(t.attrs.get("bad_lines", ()))
    drops = _table_drop_report(t, no_code, "no code (C) observation", bad_lines=n_bad,
                               values={"on_bad_lines": on_bad_lines})
    if keep_invalid:
        t = t.assign(valid=~no_code, reject_reason=np.where(no_code, "no code (C) observation", ""))
    else:
        t = t.loc[~no_code].reset_index(drop=True)
    return t, rep, None, str(path), "rinex", drops


def _copy_report(rep):
    import copy

    return copy.deepcopy(rep) if rep else rep


def _as_list(paths):
    if paths is None:
        return []
    if isinstance(paths, (str, Path)):
        return [Path(paths)]
    return [Path(p) for p in paths]


def _load_products(nav, sp3, clk, on_bad_lines="error"):
    from gisvis.gnss.readers.nav import NavData, read_nav
    from gisvis.gnss.readers.sp3 import ClkData, SP3Data, read_clk, read_sp3

    files = []

    def load(obj, cls, reader, name):
        """An already read product passes through; paths are read (and recorded)."""
        if obj is None or isinstance(obj, cls):
            files.extend([] if obj is None else obj.files)
            return obj
        paths = _as_list(obj)
        if not paths:
            raise ParameterError(f"{name}= is an empty list")
        files.extend(str(p) for p in paths)
        return reader(paths, on_bad_lines=on_bad_lines)

    nav = load(nav, NavData, read_nav, "nav")
    sp3 = load(sp3, SP3Data, read_sp3, "sp3")
    clk = load(clk, ClkData, read_clk, "clk")
    if clk is not None and sp3 is None:
        raise ParameterError("clk= needs sp3= (precise clocks go with precise orbits)")
    if nav is None and sp3 is None:
        raise ParameterError("compute_observables needs nav= (broadcast navigation files) "
                             "or sp3= (precise orbits)")
    return nav, sp3, clk, files


# --------------------------------------------------------------------------- time spans

def _iso(gps_s: float) -> str:
    """A GPS second as UTC text; a time no calendar can hold (NaN, inf, 1e300) as its value.

    It builds error messages, so it must never raise itself.
    """
    from gisvis.gnss.timesys import gps_to_utc_s

    try:
        utc = float(gps_to_utc_s(gps_s))
        return (_GPS_EPOCH + timedelta(seconds=utc)).strftime("%Y-%m-%d %H:%M:%S UTC")
    except (ValueError, OverflowError, TypeError):
        return f"GPS second {gps_s:g}" if isinstance(gps_s, (int, float)) else f"GPS second {gps_s!r}"


def _coverage(nav, sp3, max_age_s):
    """(first, last) GPS second where the products can give a state."""
    if sp3 is not None:
        e = np.asarray(sp3.epochs_gps_s, float)
        return float(e.min()), float(e.max())
    from gisvis.gnss.orbits import DEFAULT_MAX_AGE_S

    ages = dict(DEFAULT_MAX_AGE_S, **(max_age_s or {}))
    rec = nav.records
    lim = rec["constellation"].map(ages).fillna(0.0).to_numpy(np.float64)
    toe = rec["toe_gps_s"].to_numpy(np.float64)
    return float(np.min(toe - lim)), float(np.max(toe + lim))


def _no_ephemeris_error(source, files, t_ns, nav, sp3, max_age_s, svs):
    t0, t1 = float(t_ns.min()) / _NS, float(t_ns.max()) / _NS
    c0, c1 = _coverage(nav, sp3, max_age_s)
    what = "precise orbits" if sp3 is not None else "navigation records (toe +- max age)"
    prod_svs = sorted(set(sp3.svs if sp3 is not None else nav.svs))
    common = sorted(set(svs) & set(prod_svs))
    return EphemerisError(
        f"{source}: no measurement has a valid ephemeris in {', '.join(files)}: the log spans "
        f"{_iso(t0)} - {_iso(t1)}, the {what} cover {_iso(c0)} - {_iso(c1)}"
        + ("" if common else f"; no satellite in common (log: {', '.join(sorted(set(svs))[:8])}..., "
                             f"files: {', '.join(prod_svs[:8])}...)")
    )


# --------------------------------------------------------------------------- receiver

def _validate_rx(r, what="receiver"):
    try:
        r = np.asarray(r, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ParameterError(f"{what} must be 'auto', None or ECEF (x, y, z) metres, got {r!r}") from None
    if r.shape != (3,) or not np.all(np.isfinite(r)):
        raise ParameterError(f"{what} must be 3 finite ECEF coordinates in metres, got {r.tolist()}")
    rad = float(np.linalg.norm(r))
    if not _RADIUS_LIMITS_M[0] <= rad <= _RADIUS_LIMITS_M[1]:
        raise ParameterError(f"{what} {r.tolist()} is {rad / 1e3:.1f} km from the Earth's centre: "
                             "not an ECEF position in metres near the surface")
    return r


def fix_mean_ecef(fixes):
    """Mean ECEF position of a log's usable ``Fix`` records, the GPS provider preferred.

    Parameters
    ----------
    fixes : pandas.DataFrame or None
        The ``Fix`` records of a GnssLogger log (``lat_deg, lon_deg, alt_m`` and, when
        present, ``provider``).  Rows with non-finite or out-of-range coordinates are
        skipped; when some rows come from the ``GPS`` provider only those are used.

    Returns
    -------
    ecef : ndarray, shape (3,), or None
        The mean position (m, WGS 84 ECEF); None without a usable record.
    label : str
        Where it came from, e.g. ``"fix mean (GPS, n=300)"`` (``""`` with None).
    """
    if fixes is None or len(fixes) == 0 or not {"lat_deg", "lon_deg", "alt_m"} <= set(fixes.columns):
        return None, ""
    f = fixes
    vals = {c: pd.to_numeric(f[c], errors="coerce").to_numpy(np.float64) for c in ("lat_deg", "lon_deg", "alt_m")}
    good = np.isfinite(vals["lat_deg"]) & np.isfinite(vals["lon_deg"]) & np.isfinite(vals["alt_m"])
    good &= (np.abs(vals["lat_deg"]) <= 90) & (np.abs(vals["lon_deg"]) <= 360)
    if not good.any():
        return None, ""
    prov = f["provider"].astype(str).str.upper().to_numpy() if "provider" in f.columns \
        else np.full(len(f), "", dtype=object)
    gps = good & (prov == "GPS")
    sel, label = (gps, "GPS") if gps.any() else (good, "all providers")
    from gisvis.gnss.geometry import geodetic_to_ecef

    x, y, z = geodetic_to_ecef(vals["lat_deg"][sel], vals["lon_deg"][sel], vals["alt_m"][sel])
    return np.array([np.mean(x), np.mean(y), np.mean(z)]), f"fix mean ({label}, n={int(sel.sum())})"


def _wls_position(first_pass):
    """Median of per-epoch WLS fixes of a table that has satellite states."""
    from gisvis.gnss import wls

    use = first_pass.loc[first_pass["eph_ok"].to_numpy(bool)]
    try:
        fixes = wls.solve_wls(use, weights="equal", signals="primary", sagnac=False)
    except InsufficientSatellitesError as exc:
        raise InsufficientSatellitesError(
            f"receiver='auto': the log has no Fix records and no epoch has enough satellites "
            f"with an ephemeris for a WLS position ({exc}); pass receiver=(x, y, z)") from None
    ok = fixes["status"].to_numpy() == "ok"
    xyz = fixes.loc[ok, ["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy(np.float64)
    xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
    if len(xyz) == 0:
        raise InsufficientSatellitesError("receiver='auto': no converged WLS epoch; pass receiver=(x, y, z)")
    r = np.median(xyz, axis=0)
    return _validate_rx(r, "the WLS receiver position"), f"wls median (n={len(xyz)})"


# --------------------------------------------------------------------------- main

def compute_observables(log, *, nav=None, sp3=None, clk=None, receiver="auto", keep_invalid=False,
                        max_age_s=None, max_bias_sigma_ns=1e7, max_sv_time_sigma_ns=500.0,
                        max_time_offset_ns=1e9, min_pseudorange_m=1.0e7, max_pseudorange_m=4.5e7,
                        min_cn0_dbhz=0.0, drop_multipath=False, check_state=True,
                        on_bad_lines="error"):
    """Read a log and add satellite states, clock, atmosphere and elevation/azimuth.

    Parameters
    ----------
    log : path-like, AndroidLog or pandas.DataFrame
        GnssLogger raw log or RINEX 3 observation file (told apart by content),
        or an already read log/measurement table (``gps_time_ns, sv,
        constellation, svid, pseudorange_m`` at least).
    nav : path-like, list of them, or NavData, optional
        Broadcast navigation files (RINEX 2/3, merged).  Serves the states
        unless ``sp3`` is given, and always the Klobuchar ionosphere.
    sp3 : path-like, list of them, or SP3Data, optional
        Precise orbits (then used for the states).
    clk : path-like, list of them, or ClkData, optional
        Precise clocks for ``sp3`` (default: the SP3 clocks).
    receiver : "auto", (x, y, z) or None, default "auto"
        Receiver ECEF position in metres (module docstring).
    keep_invalid : bool, default False
        Keep the reader's rejected rows (``valid`` / ``reject_reason`` columns);
        they get no states (``eph_ok`` False: their pseudorange may be
        ambiguous) and are not counted as missing ephemerides.
    max_age_s : dict, optional
        Per-system ephemeris age limits, see
        :data:`gisvis.gnss.orbits.DEFAULT_MAX_AGE_S`.
    max_bias_sigma_ns, max_sv_time_sigma_ns, max_time_offset_ns : float
        Reader checks of ``BiasUncertaintyNanos`` (default 1e7),
        ``ReceivedSvTimeUncertaintyNanos`` (500) and ``|TimeOffsetNanos|`` (1e9)
        (:func:`gisvis.gnss.readers.android.read_android`; ``inf`` turns one off).
    min_pseudorange_m, max_pseudorange_m : float, default 1e7, 4.5e7
        Plausible pseudoranges.
    min_cn0_dbhz : float, default 0
        C/N0 floor (0: none).
    drop_multipath : bool, default False
        Reject rows flagged by ``MultipathIndicator``.
    check_state : bool, default True
        Require code lock and the full time of week/day in ``State``.
    on_bad_lines : {"error", "skip"}, default "error"
        A truncated or corrupt line of the log or of a nav / SP3 / CLK file: an
        error naming file and line, or left out and counted in
        :attr:`Observables.drop_report` (``bad_lines_skipped``, per file in
        ``bad_lines_by_file``).

    Returns
    -------
    Observables

    Raises
    ------
    InputNotFoundError, InputFormatError, EmptyInputError
        Unreadable log or product files; a log without any pseudorange.
    ParameterError
        Neither ``nav`` nor ``sp3``; a bad ``receiver``; a bad filter value.
    MeasurementsFilteredError
        The filters removed every row (the message names the filter that removed
        the most and the flag that relaxes it).
    EphemerisError
        No measurement has a valid ephemeris (the message names the log, the
        files and both time spans).
    InsufficientSatellitesError
        ``receiver="auto"`` without Fix records and no epoch solvable.
    """
    from gisvis.gnss.geometry import add_el_az, add_sv_states

    if not (receiver is None or (isinstance(receiver, str) and receiver == "auto")):
        if isinstance(receiver, str):
            raise ParameterError(f"receiver must be 'auto', None or (x, y, z), got {receiver!r}")
        receiver = _validate_rx(receiver)
    from gisvis.gnss.filters import json_value

    filters = {"max_bias_sigma_ns": max_bias_sigma_ns, "max_sv_time_sigma_ns": max_sv_time_sigma_ns,
               "max_time_offset_ns": max_time_offset_ns, "min_pseudorange_m": min_pseudorange_m,
               "max_pseudorange_m": max_pseudorange_m, "min_cn0_dbhz": min_cn0_dbhz,
               "drop_multipath": drop_multipath, "check_state": check_state}
    table, report, fixes, source, kind, drops = read_measurements(
        log, keep_invalid=keep_invalid, on_bad_lines=on_bad_lines, **filters)
    missing = [c for c in ("gps_time_ns", "sv", "constellation", "svid", "pseudorange_m") if c not in table]
    if missing:
        raise ParameterError(f"{source}: measurement table lacks column(s) {missing}")
    nav_d, sp3_d, clk_d, files = _load_products(nav, sp3, clk, on_bad_lines)
    if drops:  # lines the product readers skipped, beside the log's
        by_file = {"log": int(drops.get("bad_lines_skipped", 0))}
        for name, d in (("nav", nav_d), ("sp3", sp3_d), ("clk", clk_d)):
            if d is not None:
                by_file[name] = len(getattr(d, "bad_lines", ()) or ())
        drops["bad_lines_skipped"] = sum(by_file.values())
        drops["bad_lines_by_file"] = by_file
    table = table.reset_index(drop=True)
    pr = table["pseudorange_m"].to_numpy(np.float64)
    has_pr = np.isfinite(pr)
    if "valid" in table:  # keep_invalid: a rejected row's pseudorange may be ambiguous
        has_pr &= table["valid"].to_numpy(bool)
    if not has_pr.any():
        if drops and drops.get("n_rows"):
            from gisvis.gnss.filters import filtered_out_message

            raise MeasurementsFilteredError(filtered_out_message(drops, source))
        raise EmptyInputError(f"{source}: no measurement with a valid pseudorange "
                              f"({len(table)} rows, see the filter report)")
    t_ns = table["gps_time_ns"].to_numpy(np.int64)
    nav_names = _product_names(table["constellation"].to_numpy(), table["svid"].to_numpy())
    work = pd.DataFrame({"gps_time_ns": t_ns, "pseudorange_m": np.where(has_pr, pr, np.nan)})
    work["sv"] = nav_names
    if "carrier_hz" in table:
        work["carrier_hz"] = table["carrier_hz"].to_numpy(np.float64)

    def states(rx):
        try:
            return add_sv_states(work, nav=nav_d, sp3=sp3_d, clk=clk_d, receiver_ecef=rx,
                                 max_age_s=max_age_s)
        except EphemerisError:
            raise _no_ephemeris_error(source, files, t_ns[has_pr], nav_d, sp3_d, max_age_s,
                                      nav_names[has_pr]) from None

    rx_source = "none"
    rx = None
    if isinstance(receiver, str):  # auto
        rx, rx_source = fix_mean_ecef(fixes)
        if rx is None:
            # Two passes: without a receiver (no atmosphere, rough Sagnac), then
            # with the first position's iono/tropo and light time (~10 m better).
            for _ in range(2):
                first = states(rx)
                first["sv"] = table["sv"].to_numpy()
                for c in ("constellation", "signal", "pseudorange_sigma_m"):
                    if c in table:
                        first[c] = table[c].to_numpy()
                rx, rx_source = _wls_position(first)
        else:
            rx = _validate_rx(rx, f"receiver from the Fix records ({rx_source})")
    elif receiver is not None:
        rx, rx_source = receiver, "given"
    st = states(rx)
    if rx is not None:
        st = add_el_az(st, rx)
    else:
        st["el_deg"] = np.nan
        st["az_deg"] = np.nan
    # A position without a clock (precise orbits beyond the clock file) is no ephemeris.
    no_clk = st["eph_ok"].to_numpy(bool) & ~np.isfinite(st["sv_clock_m"].to_numpy(np.float64))
    out = table.copy()
    for c in GEOMETRY_COLUMNS:
        v = st[c].to_numpy()
        if no_clk.any():
            v = np.where(no_clk, False, v) if c == "eph_ok" else np.where(no_clk, np.nan, v)
        out[c] = v
    if not out["eph_ok"].any():
        err = _no_ephemeris_error(source, files, t_ns[has_pr], nav_d, sp3_d, max_age_s, nav_names[has_pr])
        raise EphemerisError(f"{err} (orbits found, but no clock value for any row)")
    eph_rep = _ephemeris_report(out, has_pr, nav_names, nav_d, sp3_d, no_clk)
    if drops:
        from gisvis.gnss.filters import add_stage

        const = out["constellation"].astype(str).to_numpy()
        add_stage(drops, "no ephemeris", ~out["eph_ok"].to_numpy(bool)[has_pr],
                  _epoch_key(out)[has_pr], const[has_pr], parameter=None)
    params = {
        "log": source, "kind": kind, "nav": [f for f in files if nav_d is not None and f in nav_d.files],
        "sp3": list(sp3_d.files) if sp3_d is not None else None,
        "clk": list(clk_d.files) if clk_d is not None else None,
        "receiver": "auto" if isinstance(receiver, str) else (None if receiver is None else list(map(float, receiver))),
        "receiver_ecef_m": None if rx is None else [float(v) for v in rx],
        "receiver_source": rx_source, "keep_invalid": bool(keep_invalid), "max_age_s": max_age_s,
        **{k: json_value(v) for k, v in filters.items()},
        "on_bad_lines": on_bad_lines,
    }
    inputs = ([source] if kind != "table" and not source.startswith("<") else []) + files
    return Observables(table=out, filter_report=report, ephemeris_report=eph_rep, receiver_ecef=rx,
                       receiver_source=rx_source, source=source, params=params, inputs=inputs,
                       fix=fixes if fixes is not None and len(fixes) else None, drop_report=drops)


def _product_names(constellation, svid):
    """Canonical names to look up in the products; ``""`` where no product can hold the satellite.

    A GLONASS svid outside the slots 1-24 (93-106: frequency channel, slot
    unknown) or a missing/non-positive svid gets ``""``.
    """
    from gisvis.gnss.signals import normalize_sv, sv_names

    c = np.asarray(constellation).astype(str)
    s = np.asarray(svid, dtype=np.int64)
    names = normalize_sv(sv_names(c, s))
    names[(s < 1) | ((c == "R") & (s > 24))] = ""
    return names


def _ephemeris_report(out, has_pr, nav_names, nav, sp3, no_clk):
    ok = out["eph_ok"].to_numpy(bool)
    prod_svs = set(sp3.svs if sp3 is not None else nav.svs)
    d = pd.DataFrame({"sv": out["sv"].astype(str).to_numpy()[has_pr],
                      "constellation": out["constellation"].astype(str).to_numpy()[has_pr],
                      "nav_sv": np.asarray(nav_names)[has_pr], "t": out["gps_time_ns"].to_numpy()[has_pr],
                      "miss": ~ok[has_pr], "no_clk": no_clk[has_pr]})
    if d.empty:
        return pd.DataFrame(columns=["sv", "constellation", "n_rows", "n_rows_missing", "n_epochs",
                                     "n_epochs_missing", "reason"])
    g = d.groupby("sv", sort=False)
    rep = pd.DataFrame({
        "sv": list(g.groups),
    })
    first = g.first()
    rep["constellation"] = first.loc[rep["sv"], "constellation"].to_numpy()
    rep["n_rows"] = g.size().loc[rep["sv"]].to_numpy().astype(np.int64)
    rep["n_rows_missing"] = g["miss"].sum().loc[rep["sv"]].to_numpy().astype(np.int64)
    ep = d.groupby(["sv", "t"], sort=False)["miss"].all().reset_index()
    ge = ep.groupby("sv", sort=False)["miss"]
    rep["n_epochs"] = ge.size().loc[rep["sv"]].to_numpy().astype(np.int64)
    rep["n_epochs_missing"] = ge.sum().loc[rep["sv"]].to_numpy().astype(np.int64)
    n_noclk = g["no_clk"].sum().loc[rep["sv"]].to_numpy()
    reasons = []
    for sv, nm, c, nmiss, nclk in zip(rep["sv"], first.loc[rep["sv"], "nav_sv"], rep["constellation"],
                                      rep["n_rows_missing"], n_noclk):
        if nmiss == 0:
            reasons.append("")
        elif nclk == nmiss:
            reasons.append("orbit but no clock")
        elif nm == "":
            reasons.append("GLONASS slot unknown" if c == "R" else "satellite id out of range")
        elif c in ("S", "I") and sp3 is None:
            reasons.append("system not supported by the broadcast orbits")
        elif nm not in prod_svs:
            reasons.append("no record for the satellite")
        else:
            reasons.append("outside the ephemeris validity (age limit / orbit span)")
    rep["reason"] = reasons
    from gisvis.gnss.signals import sort_by_sv

    return sort_by_sv(rep)


# --------------------------------------------------------------------------- files

def _provenance_record(obs: Observables):
    from gisvis.provenance import provenance

    rec = provenance(obs.params, [p for p in obs.inputs if Path(p).is_file()])
    rec["format"] = _FORMAT
    rec["receiver_ecef_m"] = None if obs.receiver_ecef is None else [float(v) for v in obs.receiver_ecef]
    rec["receiver_source"] = obs.receiver_source
    rec["ephemeris_summary"] = obs.ephemeris_summary()
    rec["drop_report"] = obs.drop_report
    return rec


def _dtype_spec(df):
    """Column -> dtype name, plus for text columns whether an empty cell means NA."""
    spec = {}
    for c in df.columns:
        s = df[c]
        name = str(s.dtype)
        entry = {"dtype": name}
        if name in ("object", "str", "string") or name.startswith("string"):
            vals = s.to_numpy(dtype=object)
            isna = pd.isna(vals)
            entry["empty_is_na"] = bool(isna.any())
            if isna.any() and (vals[~isna] == "").any():
                raise ParameterError(f"column {c!r} holds both empty strings and missing values; "
                                     "a CSV cannot tell them apart (write .parquet)")
        spec[c] = entry
    return spec


def write_observables(obs: Observables, path, *, overwrite=False):
    """Write the observables table to ``.csv`` (+ JSON sidecar) or ``.parquet``.

    Parameters
    ----------
    obs : Observables
    path : path-like
        ``.csv``: the table (floats in round-trip precision) and
        ``<path>.json`` with provenance (software, params, input names and
        SHA-256), the receiver, the ephemeris summary and the column dtypes
        (so :func:`read_observables` restores ``gps_time_ns`` as int64, bools,
        nullable integers, text).  ``.parquet``: provenance in the file
        metadata (key ``gisvis``); needs pyarrow.
    overwrite : bool, default False

    Returns
    -------
    pathlib.Path

    Raises
    ------
    OutputExistsError, OutputWriteError, ParameterError
    """
    from gisvis.io.table import write_csv, write_parquet
    from gisvis.provenance import atomic_output, check_output

    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".csv", ".parquet"):
        raise ParameterError(f"{path}: observables are written as .csv or .parquet, not {ext!r}")
    rec = _provenance_record(obs)
    df = obs.table
    if ext == ".csv":
        side = Path(str(path) + ".json")
        check_output(side, overwrite)
        rec["columns"] = _dtype_spec(df)
        with atomic_output(side, overwrite) as stmp:  # the sidecar lands only once the table has
            stmp.write_text(json.dumps(rec, indent=1, sort_keys=True, default=str))
            write_csv(df, path, overwrite=overwrite, float_format=None)
        return path
    try:
        import pyarrow  # noqa: F401
    except ImportError:  # pragma: no cover - pyarrow is a dependency
        raise ParameterError("writing .parquet needs pyarrow (pip install pyarrow), or write .csv") from None
    write_parquet(df, path, overwrite=overwrite,
                  metadata={"gisvis": json.dumps(rec, sort_keys=True, default=str)})
    return path


def read_observables(path):
    """Read a table written by :func:`write_observables`, dtypes restored.

    Parameters
    ----------
    path : path-like
        ``.csv`` (with its ``.json`` sidecar when present; without it pandas
        infers the dtypes, ``gps_time_ns`` is still read as int64) or ``.parquet``;
        either may be gzip-compressed (``x.csv.gz``, recognised by content; the
        sidecar is ``x.csv.gz.json`` or ``x.csv.json``).

    Returns
    -------
    pandas.DataFrame
        ``.attrs["provenance"]`` holds the provenance record (empty dict if none).

    Raises
    ------
    InputNotFoundError, InputFormatError
    """
    from gisvis.gnss.readers.text import is_gzip_file, logical_suffix, read_bytes

    path = existing_file(path)
    ext = logical_suffix(path)
    gz = is_gzip_file(path)
    if ext == ".parquet":
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:  # pragma: no cover
            raise InputFormatError(f"{path}: reading .parquet needs pyarrow") from None
        try:
            t = pq.read_table(pa.BufferReader(read_bytes(path)) if gz else path)
        except Exception as exc:
            raise InputFormatError(f"{path}: not a readable parquet file ({exc})") from None
        df = t.to_pandas()
        meta = (t.schema.metadata or {}).get(b"gisvis")
        df.attrs["provenance"] = json.loads(meta) if meta else {}
        return df
    if ext != ".csv":
        raise InputFormatError(f"{path}: observables are read from .csv or .parquet, not {ext!r}")
    side = Path(str(path) + ".json")
    if not side.is_file() and path.suffix.lower() == ".gz":
        side = Path(str(path.with_suffix("")) + ".json")  # x.csv.gz beside x.csv.json
    rec = {}
    if side.is_file():
        try:
            rec = json.loads(side.read_text())
        except ValueError as exc:
            raise InputFormatError(f"{side}: not JSON ({exc})") from None
    cols = rec.get("columns") or {}
    text = [c for c, e in cols.items() if e["dtype"] in ("object", "str", "string") or
            e["dtype"].startswith("string")]
    dtype = {c: str for c in text}
    dtype.update({c: "int64" for c, e in cols.items() if e["dtype"] == "int64"})
    dtype.update({c: "Int64" for c, e in cols.items() if e["dtype"] == "Int64"})
    dtype.update({c: "float64" for c, e in cols.items() if e["dtype"] == "float64"})
    if not cols:
        dtype["gps_time_ns"] = "int64"
    na = {c: ([""] if c not in text or cols[c].get("empty_is_na") else []) for c in cols}
    kw = {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}
    try:
        kw["compression"] = "gzip" if gz else None
        if cols:
            df = pd.read_csv(path, dtype=dtype, keep_default_na=False, na_values=na, **kw)
        else:
            df = pd.read_csv(path, dtype=dtype, **kw)
    except (ValueError, pd.errors.ParserError) as exc:
        raise InputFormatError(f"{path}: not a readable observables CSV ({exc})") from None
    for c, e in cols.items():
        if c not in df:
            raise InputFormatError(f"{path}: column {c!r} of the sidecar is missing")
        if e["dtype"] == "bool" and df[c].dtype != bool:
            v = df[c].astype(str).str.lower().map({"true": True, "false": False})
            if v.isna().any():
                raise InputFormatError(f"{path}: bad values in boolean column {c!r}")
            df[c] = v.astype(bool)
        elif c in text:
            df[c] = df[c].astype(e["dtype"] if e["dtype"] != "object" else object)
    df.attrs["provenance"] = rec
    return df
