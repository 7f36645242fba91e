"""Precise orbit (SP3-a/c/d) and clock (RINEX clock) files.

Readers only: :func:`read_sp3` and :func:`read_clk` give the samples as they are in the
files (times in GPS seconds, satellites named ``G5``, ``C30``...); their interpolation into
satellite states is :mod:`gisvis.gnss.precise`.  IGS orbits refer to the satellite's centre
of mass; broadcast orbits of GPS/Galileo/BeiDou/QZSS to the antenna phase centre (see tests).

Every value that comes out is finite and plausible (epoch fields in range, positions within
100,000 km of the geocentre, clocks within 1 s) or marked missing by the format's own
conventions (0.000000 positions, 999999.999999 clocks); anything else raises InputFormatError
naming file and line, or, with ``on_bad_lines="skip"``, the line is left out and listed in
``bad_lines`` (a bad SP3 epoch line takes its position records with it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from gisvis._validate import one_of
from gisvis.errors import EmptyInputError, InputFormatError
from gisvis.gnss import timesys as ts
from gisvis.gnss.readers.text import SKIP_HINT, civil_epoch_s, open_text
from gisvis.gnss.signals import _normalize_one, sv_sort_key

__all__ = ["SP3Data", "ClkData", "read_sp3", "read_clk"]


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
    bad_lines : list of (int, str)
        Lines left out with ``on_bad_lines="skip"``: (line number, message naming file
        and line).
    """

    epochs_gps_s: np.ndarray
    svs: list
    pos_m: np.ndarray
    clock_s: np.ndarray
    time_system: str = "GPS"
    files: list = field(default_factory=list)
    bad_lines: list = field(default_factory=list)


@dataclass
class ClkData:
    """Satellite clock samples (``AS`` records) of RINEX clock files.

    Attributes
    ----------
    records : pandas.DataFrame
        Columns ``sv`` (canonical name), ``gps_time_s``, ``clock_s``; sorted by sv then time.
    time_system : str
    files : list of str
    bad_lines : list of (int, str)
        Lines left out with ``on_bad_lines="skip"``: (line number, message naming file
        and line).
    """

    records: pd.DataFrame
    time_system: str = "GPS"
    files: list = field(default_factory=list)
    bad_lines: list = field(default_factory=list)


def _lines(path: Path, what: str) -> list[str]:
    return open_text(path, what=what).splitlines()


_TIME_SYSTEMS = ("GPS", "GAL", "QZS", "TAI", "UTC", "BDT", "BDS", "GLO", "")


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
    if len(name) < 2 or name[0] not in "GRECJSI" or not name[1:].isdigit():
        raise ValueError(f"bad satellite id {s!r}")
    return name


_MAX_POS_KM = 1.0e5  # GEO orbits are at 42,164 km; beyond this a coordinate is corrupt
_MAX_CLOCK_US = 1.0e6  # 1 s


def _finite(text: str, what: str) -> float:
    v = float(text)
    if not np.isfinite(v):
        raise ValueError(f"{what} {text.strip()!r} is not a finite number")
    return v


def _sp3_epoch(line, where):
    try:
        p = line[1:].split()
        y, mo, d, h, mi = (int(p[k]) for k in range(5))
        s = float(p[5])
    except (ValueError, IndexError):
        raise InputFormatError(f"{where}: bad SP3 epoch line {line!r}") from None
    return civil_epoch_s(where, y, mo, d, h, mi, s)


def _sp3_position(line, where):
    try:
        sv = _sv_name(line[1:4])
        x, y, z = (_finite(line[a:a + 14], "coordinate") for a in (4, 18, 32))
        c = line[46:60].strip()
        clk = _finite(c, "clock") if c else np.nan
    except ValueError as exc:
        raise InputFormatError(f"{where}: bad SP3 position record {line[:60]!r} ({exc})") from None
    if max(abs(x), abs(y), abs(z)) > _MAX_POS_KM:
        raise InputFormatError(f"{where}: {sv} position ({x:g}, {y:g}, {z:g}) km is more than "
                               f"{_MAX_POS_KM:g} km from the geocentre (corrupt record)")
    if abs(clk) > _MAX_CLOCK_US and clk < 999999.0:
        raise InputFormatError(f"{where}: {sv} clock {clk:g} us is beyond 1 s (corrupt record)")
    bad = x == 0.0 and y == 0.0 and z == 0.0
    return (sv, np.nan if bad else x * 1e3, np.nan if bad else y * 1e3, np.nan if bad else z * 1e3,
            np.nan if (clk >= 999999.0 or not c) else clk * 1e-6)


def _read_sp3_one(path: Path, on_bad_lines: str = "error", bad: list | None = None):
    lines = _lines(path, "SP3 file")
    if not lines or not lines[0].startswith("#"):
        raise InputFormatError(f"{path}:1: not an SP3 file")
    system = "GPS"
    seen_c = False
    rows = []
    cur = None  # the current epoch; False after a bad epoch line (its records are skipped)
    for i, line in enumerate(lines):
        where = f"{path}:{i + 1}"
        try:
            if line.startswith("%c") and not seen_c:
                seen_c = True
                system = line[9:12].strip() or "GPS"
                if system == "ccc":
                    system = "GPS"
                if system.upper() not in _TIME_SYSTEMS:
                    raise InputFormatError(f"{where}: unknown time system {system!r}")
            elif line.startswith("*"):
                cur = False
                cur = _sp3_epoch(line, where)
            elif line.startswith("P") and not line.startswith("PG ") and len(line) > 4:
                if cur is None:
                    raise InputFormatError(f"{where}: position record before the first epoch")
                if cur is not False:
                    rows.append((cur, *_sp3_position(line, where)))
        except InputFormatError as exc:
            if line.startswith("%c"):
                raise
            if on_bad_lines == "error":
                raise InputFormatError(str(exc) + SKIP_HINT.format(what="lines")) from None
            bad.append((i + 1, str(exc)))
    if not rows:
        raise EmptyInputError(f"{path}: no SP3 position records")
    df = pd.DataFrame(rows, columns=["t", "sv", "x", "y", "z", "clk"])
    df["t"] = _to_gps(df["t"].to_numpy(np.float64), system)
    return df, system


def read_sp3(paths, *, on_bad_lines="error") -> SP3Data:
    """Read one or several SP3 files (merged on epochs and satellites).

    Parameters
    ----------
    paths : str, path-like, or sequence of them
        SP3-a/c/d files, plain or gzip.
    on_bad_lines : {"error", "skip"}, default "error"
        What to do with a corrupt or implausible epoch or position line: raise
        InputFormatError naming file and line, or leave it out (a bad epoch line with
        its position records) and list it in :attr:`SP3Data.bad_lines`.

    Returns
    -------
    SP3Data

    Raises
    ------
    InputNotFoundError
        A file does not exist.
    InputFormatError
        Not an SP3 file; a corrupt epoch or position line, a non-finite value, a
        position beyond 100,000 km (message names file and line).
    EmptyInputError
        No position record.
    ParameterError
        ``on_bad_lines`` is not "error" or "skip".
    """
    one_of("on_bad_lines", on_bad_lines, ("error", "skip"))
    paths = [Path(p) for p in ([paths] if isinstance(paths, (str, Path)) else paths)]
    parts, system, bad = [], "GPS", []
    for p in paths:
        df, system = _read_sp3_one(p, on_bad_lines, bad)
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
    return SP3Data(epochs, svs, pos, clk, system, [str(p) for p in paths], bad)


def _clk_record(line, where):
    f = line.split()
    try:
        t = civil_epoch_s(where, *(int(f[k]) for k in range(2, 7)), float(f[7]))
        sv = _sv_name(f[1])
        bias = _finite(f[9].replace("D", "E"), "clock bias")
    except InputFormatError:
        raise
    except (ValueError, IndexError) as exc:
        why = f" ({exc})" if "finite" in str(exc) else ""
        raise InputFormatError(f"{where}: bad clock record {line[:60]!r}{why}") from None
    if abs(bias) > 1.0:
        raise InputFormatError(f"{where}: {sv} clock bias {bias:g} s is beyond 1 s (corrupt record)")
    return sv, t, bias


def read_clk(paths, *, on_bad_lines="error") -> ClkData:
    """Read the satellite (``AS``) records of RINEX clock files (2.x / 3.x).

    Parameters
    ----------
    paths : str, path-like, or sequence of them
        RINEX clock files, plain or gzip.
    on_bad_lines : {"error", "skip"}, default "error"
        What to do with a corrupt ``AS`` line (bad epoch fields, a non-finite or
        implausible bias): raise InputFormatError naming file and line, or leave it
        out and list it in :attr:`ClkData.bad_lines`.

    Returns
    -------
    ClkData

    Raises
    ------
    InputNotFoundError
        A file does not exist.
    InputFormatError
        A corrupt ``AS`` line (names file and line), an unknown time system or no
        ``END OF HEADER``.
    EmptyInputError
        No satellite clock record.
    ParameterError
        ``on_bad_lines`` is not "error" or "skip".
    """
    one_of("on_bad_lines", on_bad_lines, ("error", "skip"))
    paths = [Path(p) for p in ([paths] if isinstance(paths, (str, Path)) else paths)]
    rows, system, bad = [], "GPS", []
    for p in paths:
        lines = _lines(p, "clock file")
        body = None
        for i, line in enumerate(lines):
            label = line[60:].strip()
            if label == "TIME SYSTEM ID":
                system = line[:10].strip() or "GPS"
                if system.upper() not in _TIME_SYSTEMS:
                    raise InputFormatError(f"{p}:{i + 1}: unknown time system {system!r}")
            if label == "END OF HEADER":
                body = i + 1
                break
        if body is None:
            raise InputFormatError(f"{p}: no END OF HEADER (not a RINEX clock file?)")
        for i in range(body, len(lines)):
            line = lines[i]
            if not line.startswith("AS "):
                continue
            try:
                rows.append(_clk_record(line, f"{p}:{i + 1}"))
            except InputFormatError as exc:
                if on_bad_lines == "error":
                    raise InputFormatError(str(exc) + SKIP_HINT.format(what="records")) from None
                bad.append((i + 1, str(exc)))
    if not rows:
        raise EmptyInputError(f"no satellite clock records in {', '.join(map(str, paths))}")
    df = pd.DataFrame(rows, columns=["sv", "gps_time_s", "clock_s"])
    df["gps_time_s"] = _to_gps(df["gps_time_s"].to_numpy(np.float64), system)
    df = df.drop_duplicates(subset=["sv", "gps_time_s"]).sort_values(["sv", "gps_time_s"]).reset_index(drop=True)
    return ClkData(df, system, [str(p) for p in paths], bad)
