"""Precise orbits (SP3-a/c/d) and clocks (RINEX clock), and their interpolation.

* Positions: Lagrange interpolation of the Earth-fixed samples over the
  ``order + 1`` nearest epochs (default order 10, i.e. 11 points over the
  5/15-min samples); velocity is the analytic derivative of the same
  polynomial.  Outside the sample span, or where a sample in the window is
  missing, the result is NaN (``eph_ok`` False).
* Clocks: linear interpolation of the CLK (or SP3) clock samples between the
  two bracketing samples (gap at most ``max_clock_gap_s``).
* Precise clocks omit the periodic relativistic term, so
  ``-2 r.v / c^2`` is added (``relativity=True``), giving the same meaning as
  the broadcast clock: ``sv_clock_m = c*dt_sv``, added to the pseudorange.
  Precise clocks refer to the ionosphere-free combination (no TGD applied).
* IGS orbits refer to the satellite's centre of mass; broadcast orbits of
  GPS/Galileo/BeiDou/QZSS to the antenna phase centre (see tests).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from gisvis.errors import EmptyInputError, EphemerisError, InputFormatError, ParameterError
from gisvis.gnss import _kernels as K
from gisvis.gnss import timesys as ts
from gisvis.gnss.constants import STATE_COLUMNS
from gisvis.gnss.readers.text import open_text
from gisvis.gnss.signals import _normalize_one, normalize_sv, sv_sort_key

__all__ = ["SP3Data", "ClkData", "read_sp3", "read_clk", "sp3_states", "clk_interp"]


@dataclass
class SP3Data:
    """Precise orbit samples.

    Attributes
    ----------
    epochs_gps_s : ndarray, shape (M,)
        Sample epochs, GPS seconds since the GPS epoch (converted from the
        file's time system).
    svs : list of str, length S
        Canonical names (:func:`gisvis.gnss.signals.normalize_sv`: "G5", "J193").
    pos_m : ndarray, shape (M, S, 3)
        ECEF positions (centre of mass), NaN where missing.
    clock_s : ndarray, shape (M, S)
        Satellite clock offsets, NaN where missing (999999.999999).
    time_system : str
    files : list of str
    """

    epochs_gps_s: np.ndarray
    svs: list
    pos_m: np.ndarray
    clock_s: np.ndarray
    time_system: str = "GPS"
    files: list = field(default_factory=list)


@dataclass
class ClkData:
    """Satellite clock samples (``AS`` records) of RINEX clock files.

    Attributes
    ----------
    records : pandas.DataFrame
        Columns ``sv`` (canonical name), ``gps_time_s``, ``clock_s``; sorted by sv then time.
    time_system : str
    files : list of str
    """

    records: pd.DataFrame
    time_system: str = "GPS"
    files: list = field(default_factory=list)


def _lines(path: Path, what: str) -> list[str]:
    return open_text(path, what=what).splitlines()


def _to_gps(t, system: str):
    system = system.upper()
    if system in ("GPS", "GAL", "QZS", "TAI") or not system:
        return t if system != "TAI" else t - 19.0
    if system == "UTC":
        return ts.utc_to_gps_s(t)
    if system in ("BDT", "BDS"):
        return ts.bdt_to_gps_s(t)
    if system == "GLO":
        return ts.glonasst_to_gps_s(t)
    raise ValueError(system)


def _sv_name(s: str) -> str:
    """Canonical name of a file's satellite id (SP3-a ids without letter are GPS)."""
    name = _normalize_one(s)
    if len(name) < 2 or not name[1:].isdigit():
        raise ValueError(f"bad satellite id {s!r}")
    return name


def _read_sp3_one(path: Path):
    lines = _lines(path, "SP3 file")
    if not lines or not lines[0].startswith("#"):
        raise InputFormatError(f"{path}:1: not an SP3 file")
    system = "GPS"
    seen_c = False
    epochs, rows = [], []
    cur = None
    for i, line in enumerate(lines):
        if line.startswith("%c") and not seen_c:
            seen_c = True
            system = line[9:12].strip() or "GPS"
            if system == "ccc":
                system = "GPS"
        elif line.startswith("*"):
            try:
                p = line[1:].split()
                cur = ts.civil_to_seconds(int(p[0]), int(p[1]), int(p[2]), int(p[3]), int(p[4]), float(p[5]))
            except (ValueError, IndexError):
                raise InputFormatError(f"{path}:{i + 1}: bad SP3 epoch line {line!r}") from None
            epochs.append(cur)
        elif line.startswith("P") and not line.startswith("PG ") and len(line) > 4:
            if cur is None:
                raise InputFormatError(f"{path}:{i + 1}: position record before the first epoch")
            try:
                sv = _sv_name(line[1:4])
                x, y, z = (float(line[4:18]), float(line[18:32]), float(line[32:46]))
                c = line[46:60].strip()
                clk = float(c) if c else np.nan
            except ValueError:
                raise InputFormatError(f"{path}:{i + 1}: bad SP3 position record {line[:60]!r}") from None
            bad = x == 0.0 and y == 0.0 and z == 0.0
            rows.append((cur, sv, np.nan if bad else x * 1e3, np.nan if bad else y * 1e3,
                         np.nan if bad else z * 1e3, np.nan if (clk >= 999999.0 or not c) else clk * 1e-6))
    if not rows:
        raise EmptyInputError(f"{path}: no SP3 position records")
    df = pd.DataFrame(rows, columns=["t", "sv", "x", "y", "z", "clk"])
    df["t"] = _to_gps(df["t"].to_numpy(np.float64), system)
    return df, system


def read_sp3(paths) -> SP3Data:
    """Read one or several SP3 files (merged on epochs and satellites).

    Raises
    ------
    InputFormatError
        A corrupt epoch or position line (message names file and line).
    EmptyInputError
        No position record.
    """
    paths = [Path(p) for p in ([paths] if isinstance(paths, (str, Path)) else paths)]
    parts, system = [], "GPS"
    for p in paths:
        df, system = _read_sp3_one(p)
        parts.append(df)
    df = pd.concat(parts, ignore_index=True).drop_duplicates(subset=["t", "sv"], keep="first")
    epochs = np.unique(df["t"].to_numpy())
    svs = sorted(df["sv"].unique(), key=sv_sort_key)
    ie = np.searchsorted(epochs, df["t"].to_numpy())
    isv = pd.Index(svs).get_indexer(df["sv"])
    pos = np.full((len(epochs), len(svs), 3), np.nan)
    clk = np.full((len(epochs), len(svs)), np.nan)
    pos[ie, isv] = df[["x", "y", "z"]].to_numpy()
    clk[ie, isv] = df["clk"].to_numpy()
    return SP3Data(epochs, svs, pos, clk, system, [str(p) for p in paths])


def read_clk(paths) -> ClkData:
    """Read the satellite (``AS``) records of RINEX clock files (2.x / 3.x).

    Raises
    ------
    InputFormatError
        A corrupt ``AS`` line (names file and line) or no ``END OF HEADER``.
    EmptyInputError
        No satellite clock record.
    """
    paths = [Path(p) for p in ([paths] if isinstance(paths, (str, Path)) else paths)]
    rows, system = [], "GPS"
    for p in paths:
        lines = _lines(p, "clock file")
        body = None
        for i, line in enumerate(lines):
            label = line[60:].strip()
            if label == "TIME SYSTEM ID":
                system = line[:10].strip() or "GPS"
            if label == "END OF HEADER":
                body = i + 1
                break
        if body is None:
            raise InputFormatError(f"{p}: no END OF HEADER (not a RINEX clock file?)")
        for i in range(body, len(lines)):
            line = lines[i]
            if not line.startswith("AS "):
                continue
            f = line.split()
            try:
                t = ts.civil_to_seconds(int(f[2]), int(f[3]), int(f[4]), int(f[5]), int(f[6]), float(f[7]))
                rows.append((_sv_name(f[1]), float(t), float(f[9].replace("D", "E"))))
            except (ValueError, IndexError):
                raise InputFormatError(f"{p}:{i + 1}: bad clock record {line[:60]!r}") from None
    if not rows:
        raise EmptyInputError(f"no satellite clock records in {', '.join(map(str, paths))}")
    df = pd.DataFrame(rows, columns=["sv", "gps_time_s", "clock_s"])
    df["gps_time_s"] = _to_gps(df["gps_time_s"].to_numpy(np.float64), system)
    df = df.drop_duplicates(subset=["sv", "gps_time_s"]).sort_values(["sv", "gps_time_s"]).reset_index(drop=True)
    return ClkData(df, system, [str(p) for p in paths])


def _interp_linear_grouped(keys_sv, keys_t, values, q_sv, q_t, max_gap_s):
    """Linear interpolation per group (sorted by sv, t); NaN across large gaps."""
    cats = pd.Index(sorted(set(keys_sv).union(q_sv.tolist())))
    rc = cats.get_indexer(keys_sv)
    qc = cats.get_indexer(q_sv)
    base = float(np.min(keys_t))
    span = 1e10
    rk = rc * span + (keys_t - base)
    order = np.argsort(rk, kind="stable")
    rk, rc, kt, kv = rk[order], rc[order], keys_t[order], values[order]
    qk = qc * span + (q_t - base)
    hi = np.clip(np.searchsorted(rk, qk, side="right"), 1, len(rk) - 1) if len(rk) > 1 else np.zeros(len(qk), int)
    lo = hi - 1
    ok = (rc[lo] == qc) & (rc[hi] == qc) & (kt[lo] <= q_t) & (q_t <= kt[hi]) & (kt[hi] - kt[lo] <= max_gap_s)
    w = np.where(ok, (q_t - kt[lo]) / np.where(kt[hi] > kt[lo], kt[hi] - kt[lo], 1.0), 0.0)
    val = np.where(ok, kv[lo] + w * (kv[hi] - kv[lo]), np.nan)
    rate = np.where(ok, (kv[hi] - kv[lo]) / np.where(kt[hi] > kt[lo], kt[hi] - kt[lo], 1.0), np.nan)
    # A query exactly on a sample needs no neighbour (isolated samples, last sample).
    for idx in (lo, hi):
        exact = ~ok & (rc[idx] == qc) & (kt[idx] == q_t)
        val = np.where(exact, kv[idx], val)
    return val, rate


def clk_interp(clk: ClkData, sv, gps_time_s, *, max_gap_s=300.0):
    """Linearly interpolated satellite clocks ``(clock_s, drift_sps)``, NaN where unknown.

    ``sv`` may be spelled any way :func:`gisvis.gnss.signals.normalize_sv` accepts.
    """
    r = clk.records
    return _interp_linear_grouped(
        normalize_sv(r["sv"].to_numpy()).astype(str), r["gps_time_s"].to_numpy(np.float64),
        r["clock_s"].to_numpy(np.float64),
        np.atleast_1d(normalize_sv(np.asarray(sv))).astype(str), np.asarray(gps_time_s, np.float64), max_gap_s,
    )


def sp3_states(sp3: SP3Data, sv, gps_time_s, *, clk: ClkData | None = None, order=10, relativity=True,
               max_clock_gap_s=None):
    """Satellite states from precise products.

    Parameters
    ----------
    sp3 : SP3Data
    sv : array_like of str, shape (N,)
        Satellite names, any spelling :func:`gisvis.gnss.signals.normalize_sv`
        accepts ("G5", "G05", "J193", "J01").
    gps_time_s : array_like of float, shape (N,)
        GPS seconds at which to evaluate (the transmit time).
    clk : ClkData, optional
        Clocks to use; default the SP3 clock samples.
    order : int, default 10
        Lagrange polynomial order (``order + 1`` samples; fewer when the
        product is shorter).
    relativity : bool, default True
        Add the periodic relativistic clock term ``-2 r.v / c^2``.
    max_clock_gap_s : float, optional
        Largest gap bridged by the clock interpolation; default 300 s for CLK
        and 1.5 SP3 intervals for SP3 clocks.

    Returns
    -------
    pandas.DataFrame
        Same columns as :func:`gisvis.gnss.orbits.sv_states` (``eph_ok`` True
        where the position is known).

    Raises
    ------
    EphemerisError
        No row can be interpolated.
    ParameterError
        ``order < 1`` or mismatched shapes.
    """
    if int(order) < 1:
        raise ParameterError(f"order must be >= 1, got {order}")
    sv = np.atleast_1d(np.asarray(sv)).astype(str)
    t = np.atleast_1d(np.asarray(gps_time_s, dtype=np.float64))
    if sv.shape != t.shape or sv.ndim != 1:
        raise ParameterError(f"sv and times must be 1-D of equal length, got {sv.shape} and {t.shape}")
    t_ref = float(np.floor(sp3.epochs_gps_s[0]))
    out, ok = _sp3_states_rel(sp3, sv, t_ref, t - t_ref, clk, order, relativity, max_clock_gap_s)
    df = pd.DataFrame(out, columns=STATE_COLUMNS)
    df["eph_ok"] = ok
    df.attrs["n_missing"] = int((~ok).sum())
    return df


def _sp3_states_rel(sp3, sv, t_ref, dt, clk=None, order=10, relativity=True, max_clock_gap_s=None):
    """Core of :func:`sp3_states` at ``t_ref + dt``; returns ``(out (N, 8), ok)``."""
    sv = np.atleast_1d(normalize_sv(np.asarray(sv))).astype(str)
    dt = np.asarray(dt, dtype=np.float64)
    t = t_ref + dt
    sp3_svs = normalize_sv(np.asarray(sp3.svs, dtype=object)).astype(str)
    isv = pd.Index(sp3_svs).get_indexer(sv).astype(np.int64)
    res = K.lagrange_states(sp3.epochs_gps_s - t_ref, sp3.pos_m, isv, dt, int(order))
    ok = np.all(np.isfinite(res[:, :3]), axis=1)
    if len(sv) and not ok.any():
        raise EphemerisError(f"no row lies within the precise orbits of {', '.join(sp3.files)}")
    if clk is not None:
        c, drift = clk_interp(clk, sv, t, max_gap_s=300.0 if max_clock_gap_s is None else max_clock_gap_s)
    else:
        m, s = np.nonzero(np.isfinite(sp3.clock_s))
        step = np.median(np.diff(sp3.epochs_gps_s)) if len(sp3.epochs_gps_s) > 1 else 0.0
        c, drift = _interp_linear_grouped(
            sp3_svs[s], sp3.epochs_gps_s[m], sp3.clock_s[m, s], sv, t,
            1.5 * step if max_clock_gap_s is None else max_clock_gap_s,
        ) if len(m) else (np.full(len(t), np.nan), np.full(len(t), np.nan))
    if relativity:
        c = c - 2.0 * np.einsum("ij,ij->i", res[:, :3], res[:, 3:6]) / ts.C_MPS**2
    return np.column_stack([res, c * ts.C_MPS, drift * ts.C_MPS]), ok
