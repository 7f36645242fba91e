"""Precise orbit (SP3-a/c/d) and clock (RINEX clock) files.

Readers only: :func:`read_sp3` and :func:`read_clk` give the samples as they are in the
files (times in GPS seconds, satellites named ``G5``, ``C30``...); their interpolation into
satellite states is :mod:`gisvis.gnss.precise`.  IGS orbits refer to the satellite's centre
of mass; broadcast orbits of GPS/Galileo/BeiDou/QZSS to the antenna phase centre (see tests).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from gisvis.errors import EmptyInputError, InputFormatError
from gisvis.gnss import timesys as ts
from gisvis.gnss.readers.text import open_text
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
