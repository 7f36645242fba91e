"""Read RINEX 2 / 3 broadcast navigation files into a tidy per-record table.

Supported: RINEX 2 GPS (``.n``) and GLONASS (``.g``) files, RINEX 3.0x GPS-only
and mixed files (GPS, GLONASS, Galileo, BeiDou, QZSS).  SBAS and IRNSS records
are skipped but counted (``NavData.skipped``).  Fields are read by their fixed
RINEX columns, so Fortran ``D`` exponents and glued fields
(``-1.234D-05-5.678D-10``) parse; a record's extent is found from the next
record's first line, so the per-system line counts (GLONASS 4 lines in 3.04,
5 in 3.05) need no table.

A record is kept only when it is whole and plausible: 8 lines (GLONASS 4 or 5), every
value ending on its 19-column boundary (a file cut inside a field, ``2.328306436539``
for ``2.328306436539D-10``, is a cut record, not 2.33 s), every value finite, and the
physical fields in range (``0 <= e < 1``, ``sqrt(a)``, week, group delays, GLONASS
position).  Otherwise it raises InputFormatError naming file and line, or, with
``on_bad_lines="skip"``, the record is left out and listed in ``NavData.bad_lines``.

All record times are converted to GPS seconds since the GPS epoch
(``toc_gps_s``, ``toe_gps_s``): BeiDou from BDT (+14 s, week + 1356), GLONASS
from UTC(SU) (+ leap seconds).  Units are SI and part of the column names;
GLONASS km are turned into m.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from gisvis._validate import one_of
from gisvis.errors import EmptyInputError, InputFormatError
from gisvis.gnss import timesys as ts
from gisvis.gnss.readers.text import SKIP_HINT, open_text
from gisvis.gnss.signals import normalize_sv, sv_sort_key

__all__ = ["NavData", "read_nav", "KEPLER_COLUMNS", "GLONASS_COLUMNS"]

# Field order of a Keplerian record after the epoch (RINEX 3 tables A6/A8/A10/A12);
# None marks a field whose meaning depends on the system (resolved below).
KEPLER_COLUMNS = [
    "af0_s", "af1_sps", "af2_sps2",
    "iode", "crs_m", "delta_n_radps", "m0_rad",
    "cuc_rad", "e", "cus_rad", "sqrt_a_sqrtm",
    "toe_sow_s", "cic_rad", "omega0_rad", "cis_rad",
    "i0_rad", "crc_m", "omega_rad", "omega_dot_radps",
    "idot_radps", "_f20", "week", "_f22",
    "accuracy_m", "health", "_f25", "_f26",
    "tx_time_s", "_f28",
]
_KEPLER_REQUIRED = 20  # af0 ... idot must all be present

GLONASS_COLUMNS = [
    "clock_bias_s", "gamma_n", "frame_time_s",
    "x_m", "vx_mps", "ax_mps2", "health",
    "y_m", "vy_mps", "ay_mps2", "freq_num",
    "z_m", "vz_mps", "az_mps2", "age_days",
]
_GLO_REQUIRED = 15

# System-specific meaning of the ambiguous Keplerian fields.
_RENAME = {
    "G": {"_f20": "l2_codes", "_f22": "l2p_flag", "_f25": "tgd_s", "_f26": "iodc", "_f28": "fit_interval_h"},
    "J": {"_f20": "l2_codes", "_f22": "l2p_flag", "_f25": "tgd_s", "_f26": "iodc", "_f28": "fit_interval_h"},
    "E": {"_f20": "data_source", "_f22": "_spare", "_f25": "bgd_e5a_e1_s", "_f26": "bgd_e5b_e1_s", "_f28": "_spare2"},
    "C": {"_f20": "_spare", "_f22": "_spare2", "_f25": "tgd1_s", "_f26": "tgd2_s", "_f28": "aodc"},
}

_SKIP_SYSTEMS = ("S", "I")
_KNOWN = ("G", "R", "E", "C", "J", "S", "I")

# Reference single frequency whose group delay ``group_delay_s`` is (Hz).
REF_FREQ_HZ = {"G": 1575.42e6, "J": 1575.42e6, "E": 1575.42e6, "C": 1561.098e6, "R": np.nan}


@dataclass
class NavData:
    """Broadcast ephemerides read from one or several navigation files.

    Attributes
    ----------
    records : pandas.DataFrame
        One row per ephemeris record, all systems, sorted by system letter,
        satellite number and ``toe_gps_s``.  Common columns: ``sv`` (canonical name, see
        :func:`gisvis.gnss.signals.normalize_sv`: "G5", "R7", "J193"),
        ``constellation`` (letter), ``prn`` (the file's RINEX satellite
        number: 5, 7, 1 for J193), ``toc_gps_s``, ``toe_gps_s``
        (GPS seconds since the GPS epoch), ``health`` (0 = healthy),
        ``group_delay_s`` (delay of the reference single frequency: GPS/QZSS
        TGD for L1 C/A, Galileo BGD for E1 matching the record's clock
        (E5b/E1 for I/NAV, E5a/E1 for F/NAV), BeiDou TGD1 for B1I; 0 for
        GLONASS), ``ref_freq_hz`` and ``file``/``line`` of the record.
        Keplerian columns: see :data:`KEPLER_COLUMNS` (``af0_s`` ...
        ``tx_time_s``) plus the per-system names (``tgd_s``, ``iodc``,
        ``bgd_e5a_e1_s``, ``bgd_e5b_e1_s``, ``tgd1_s``, ``tgd2_s``,
        ``data_source``, ``fit_interval_h``, ``aodc``).  GLONASS columns:
        :data:`GLONASS_COLUMNS` (PZ-90 ECEF state at ``toe_gps_s`` in m, m/s,
        m/s^2; ``clock_bias_s`` is the file's -tau_n).
    iono_alpha, iono_beta : ndarray, shape (4,) or None
        GPS Klobuchar coefficients (``GPSA/GPSB`` or ``ION ALPHA/BETA``).
    iono : dict
        Every ionosphere entry of the headers (``"GPSA"``, ``"GAL"``, ``"BDSA"`` ...).
    leap_seconds : int or None
        Header leap seconds (the first file that has them).
    skipped : dict
        Records skipped per system letter (SBAS "S", IRNSS "I").
    files : list of str
    bad_lines : list of (int, str)
        Records left out with ``on_bad_lines="skip"``: (line number of the record's
        first line, message naming file and line).
    """

    records: pd.DataFrame
    iono_alpha: np.ndarray | None = None
    iono_beta: np.ndarray | None = None
    iono: dict = field(default_factory=dict)
    leap_seconds: int | None = None
    skipped: dict = field(default_factory=dict)
    files: list = field(default_factory=list)
    bad_lines: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.records)

    @property
    def svs(self) -> list:
        """Satellite names with at least one record, by system then number ("G2" before "G10")."""
        return sorted(self.records["sv"].unique().tolist(), key=sv_sort_key)


def _num(s: str, path, lineno: int, what: str) -> float:
    s = s.strip()
    if not s:
        return np.nan
    try:
        v = float(s.replace("D", "E").replace("d", "e"))
    except ValueError:
        raise InputFormatError(f"{path}:{lineno}: cannot parse {what} {s!r}") from None
    if not np.isfinite(v):  # 'nan', 'inf', 1e309: no broadcast value is any of these
        raise InputFormatError(f"{path}:{lineno}: {what} {s!r} is not a finite number")
    return v


def _fields(line: str, start: int, n: int, path, lineno: int) -> list[float]:
    line = line.rstrip()
    # Values are right-aligned D19.12 fields: a line that stops inside a field was cut
    # (a truncated file), and its last value lost digits or its exponent.
    if len(line) > start and (len(line) - start) % 19:
        k = (len(line) - start) // 19
        raise InputFormatError(
            f"{path}:{lineno}: value {line[start + 19 * k:].strip()!r} ends before its "
            f"19-column field (line cut short: truncated file?)"
        )
    return [_num(line[start + 19 * k : start + 19 * (k + 1)], path, lineno, "value") for k in range(n)]


# Kepler fields that every GPS/Galileo/BeiDou/QZSS record carries (indices into
# KEPLER_COLUMNS): all but the system-dependent spares 20, 22 and 28.
_KEPLER_NEEDED = [*range(20), 21, 23, 24, 25, 26, 27]
# Plausible ranges of physical fields (generous: a bound catches nonsense, not physics).
_KEPLER_RANGES = {
    "af0_s": (-1.0, 1.0), "e": (0.0, 0.999), "sqrt_a_sqrtm": (1.0e3, 1.0e4),
    "toe_sow_s": (0.0, 604800.0), "week": (0.0, 1.0e4), "health": (0.0, 1.0e9),
    "_f25": (-1.0e-5, 1.0e-5),
}
_GLO_RANGES = {
    "clock_bias_s": (-1.0, 1.0), "x_m": (-1.0e5, 1.0e5), "y_m": (-1.0e5, 1.0e5),
    "z_m": (-1.0e5, 1.0e5), "vx_mps": (-20.0, 20.0), "vy_mps": (-20.0, 20.0),
    "vz_mps": (-20.0, 20.0), "health": (0.0, 1.0e9), "freq_num": (-7.0, 13.0),
}


def _check_ranges(row: dict, ranges: dict, path, lineno: int, sv: str):
    for name, (lo, hi) in ranges.items():
        v = row.get(name, np.nan)
        if np.isfinite(v) and not lo <= v <= hi:
            shown = _RENAME.get(sv[0], {}).get(name, name)
            raise InputFormatError(f"{path}:{lineno}: {sv} {shown} = {v:g} outside [{lo:g}, {hi:g}] "
                                   "(corrupt record)")


def _parse_header(lines, path):
    hdr = {"iono": {}, "leap": None, "version": None, "sys": None}
    for i, line in enumerate(lines):
        label = line[60:].strip()
        if i == 0:
            if "RINEX VERSION" not in label:
                raise InputFormatError(f"{path}:1: not a RINEX file (no 'RINEX VERSION / TYPE')")
            try:
                hdr["version"] = float(line[:9])
            except ValueError:
                raise InputFormatError(f"{path}:1: bad RINEX version {line[:9]!r}") from None
            kind = line[20:21].upper()
            if hdr["version"] < 3:
                if kind not in "NGH":
                    raise InputFormatError(f"{path}:1: not a navigation file (type {kind!r})")
                hdr["sys"] = {"N": "G", "G": "R", "H": "S"}[kind]
            else:
                if kind != "N":
                    raise InputFormatError(f"{path}:1: not a navigation file (type {kind!r})")
                hdr["sys"] = line[40:41].upper() or "M"
            continue
        if label == "END OF HEADER":
            return hdr, i + 1
        if label == "IONOSPHERIC CORR":
            key = line[:4].strip()
            hdr["iono"][key] = np.array(
                [_num(line[5 + 12 * k : 17 + 12 * k], path, i + 1, "iono value") for k in range(4)]
            )
        elif label in ("ION ALPHA", "ION BETA"):
            key = "GPSA" if label == "ION ALPHA" else "GPSB"
            hdr["iono"][key] = np.array(
                [_num(line[2 + 12 * k : 14 + 12 * k], path, i + 1, "iono value") for k in range(4)]
            )
        elif label == "LEAP SECONDS":
            try:
                hdr["leap"] = int(line[:6])
            except ValueError:
                raise InputFormatError(f"{path}:{i + 1}: bad LEAP SECONDS {line[:6]!r}") from None
    raise InputFormatError(f"{path}: no END OF HEADER")


def _epoch(line: str, v3: bool, path, lineno: int):
    try:
        if v3:
            sysc = line[0]
            prn = int(line[1:3])
            y, mo, d, h, mi = (int(line[4:8]), int(line[9:11]), int(line[12:14]), int(line[15:17]), int(line[18:20]))
            s = float(line[21:23])
        else:
            sysc = None
            prn = int(line[0:2])
            y, mo, d, h, mi = (int(line[3:5]), int(line[6:8]), int(line[9:11]), int(line[12:14]), int(line[15:17]))
            s = float(line[17:22])
            y += 2000 if y < 80 else 1900
    except ValueError:
        raise InputFormatError(f"{path}:{lineno}: bad record epoch/satellite {line[:23]!r}") from None
    if not (1980 <= y <= 2200 and 1 <= mo <= 12 and 1 <= d <= 31 and 0 <= h <= 24 and 0 <= mi <= 60
            and 0 <= s <= 61 and 0 <= prn <= 999):
        raise InputFormatError(f"{path}:{lineno}: bad record epoch {line[:23]!r}")
    return sysc, prn, ts.civil_to_seconds(y, mo, d, h, mi, s)


def _read_one(path: Path, on_bad_lines: str = "error", bad: list | None = None):
    lines = open_text(path, what="navigation file").splitlines()
    if not lines:
        raise EmptyInputError(f"{path}: empty navigation file")
    hdr, body = _parse_header(lines, path)
    v3 = hdr["version"] >= 3
    # Record starts: a non-blank first column (v3: system letter; v2: PRN).
    starts = [i for i in range(body, len(lines)) if lines[i][: (1 if v3 else 2)].strip()]
    kep, glo, skipped = [], [], {}

    trailing = [i for i in range(body, starts[0] if starts else len(lines)) if lines[i].strip()]
    if trailing:
        msg = f"{path}:{trailing[0] + 1}: data line outside a record"
        if on_bad_lines == "error":
            raise InputFormatError(msg + SKIP_HINT.format(what="lines"))
        bad.extend((i + 1, msg if i == trailing[0] else f"{path}:{i + 1}: data line outside a record")
                   for i in trailing)
    bounds = starts + [len(lines)]
    for r, i0 in enumerate(starts):
        i1 = bounds[r + 1]
        while i1 > i0 + 1 and not lines[i1 - 1].strip():
            i1 -= 1  # blank trailing lines
        try:
            out = _record(lines, i0, i1, hdr, v3, path)
        except InputFormatError as exc:
            if on_bad_lines == "error":
                raise InputFormatError(str(exc) + SKIP_HINT.format(what="records")) from None
            bad.append((i0 + 1, str(exc)))
            continue
        if isinstance(out, str):
            skipped[out] = skipped.get(out, 0) + 1
        elif out["constellation"] == "R":
            glo.append(out)
        else:
            kep.append(out)
    return hdr, kep, glo, skipped


def _record(lines, i0, i1, hdr, v3, path):
    """One record ``lines[i0:i1]`` -> a row dict, or the system letter of a skipped system."""
    data_col = 4 if v3 else 3
    first_col = 23 if v3 else 22
    first = lines[i0]
    sysc, prn, epoch_s = _epoch(first, v3, path, i0 + 1)
    if sysc is None:
        sysc = hdr["sys"]
    if sysc not in _KNOWN:
        raise InputFormatError(f"{path}:{i0 + 1}: unknown satellite system {sysc!r}")
    if sysc in _SKIP_SYSTEMS:
        return sysc
    sv = f"{sysc}{prn:02d}"
    n_lines = (4, 5) if sysc == "R" else (8,)
    if i1 - i0 not in n_lines:
        raise InputFormatError(
            f"{path}:{i0 + 1}: truncated or incomplete {sv} record ({i1 - i0} lines, "
            f"a {sysc} record has {' or '.join(map(str, n_lines))})"
        )
    vals = _fields(first, first_col, 3, path, i0 + 1)
    for k in range(i0 + 1, i1):
        vals += _fields(lines[k], data_col, 4, path, k + 1)
    need = list(range(_GLO_REQUIRED)) if sysc == "R" else _KEPLER_NEEDED
    have = np.isfinite(np.asarray(vals + [np.nan] * 29, dtype=np.float64)[need])
    if not have.all():
        raise InputFormatError(
            f"{path}:{i0 + 1}: truncated or incomplete {sv} record "
            f"({i1 - i0} lines, {int(have.sum())}/{len(need)} required values)"
        )
    meta = {"sv": sv, "constellation": sysc, "prn": prn, "epoch_s": epoch_s,
            "file": str(path), "line": i0 + 1}
    if sysc == "R":
        row = dict(zip(GLONASS_COLUMNS, (vals + [np.nan] * 15)[:15]))
        _check_ranges(row, _GLO_RANGES, path, i0 + 1, sv)
        return {**meta, **row}
    row = dict(zip(KEPLER_COLUMNS, (vals + [np.nan] * 29)[:29]))
    ranges = dict(_KEPLER_RANGES, **({"_f26": _KEPLER_RANGES["_f25"]} if sysc in "EC" else {}))
    _check_ranges(row, ranges, path, i0 + 1, sv)
    row = {_RENAME[sysc].get(k, k): v for k, v in row.items()}
    return {**meta, **row}


def _finish_kepler(df: pd.DataFrame) -> pd.DataFrame:
    if df.empty:
        return df
    c = df["constellation"].to_numpy()
    bds = c == "C"
    week = df["week"].to_numpy(dtype=np.float64) + np.where(bds, ts.BDS_WEEK_OFFSET, 0)
    toc = df["epoch_s"].to_numpy(dtype=np.float64) + np.where(bds, ts.BDT_GPST_OFFSET_S, 0.0)
    toe = week * ts.SECONDS_PER_WEEK + df["toe_sow_s"].to_numpy(dtype=np.float64) + np.where(
        bds, ts.BDT_GPST_OFFSET_S, 0.0
    )
    # The week belongs to toe; toc sits in another week at a rollover -> keep them close.
    half = ts.SECONDS_PER_WEEK / 2
    toe = toe - ts.SECONDS_PER_WEEK * np.round((toe - toc) / ts.SECONDS_PER_WEEK) * (np.abs(toe - toc) > half)
    df["toc_gps_s"] = toc
    df["toe_gps_s"] = toe
    gd = np.zeros(len(df))
    for name, sel in (("tgd_s", np.isin(c, ["G", "J"])), ("tgd1_s", bds)):
        if name in df:
            gd = np.where(sel, df[name].to_numpy(dtype=np.float64), gd)
    if "data_source" in df:
        gal = c == "E"
        src = np.nan_to_num(df["data_source"].to_numpy(dtype=np.float64)).astype(np.int64)
        fnav = (src & (1 << 8)) != 0  # clock referred to E5a/E1 (F/NAV)
        bgd = np.where(fnav, df.get("bgd_e5a_e1_s", np.nan), df.get("bgd_e5b_e1_s", np.nan))
        gd = np.where(gal, bgd, gd)
        df["gal_fnav"] = np.where(gal, fnav, False)
    df["group_delay_s"] = np.nan_to_num(gd)
    return df


def _finish_glonass(df: pd.DataFrame) -> pd.DataFrame:
    if df.empty:
        return df
    for col in ("x_m", "vx_mps", "ax_mps2", "y_m", "vy_mps", "ay_mps2", "z_m", "vz_mps", "az_mps2"):
        df[col] = df[col] * 1000.0  # km -> m
    toe = ts.utc_to_gps_s(df["epoch_s"].to_numpy(dtype=np.float64))
    df["toc_gps_s"] = toe
    df["toe_gps_s"] = toe
    df["group_delay_s"] = 0.0
    return df


def read_nav(paths, *, on_bad_lines="error") -> NavData:
    """Read one or several RINEX 2/3 navigation files, merged.

    Parameters
    ----------
    paths : str, path-like, or sequence of them
        GPS ``.n``, GLONASS ``.g`` or RINEX 3 ``.rnx`` files (optionally gzip).
    on_bad_lines : {"error", "skip"}, default "error"
        What to do with a corrupt, cut or implausible record: raise InputFormatError
        naming the file and line, or leave the record out and list it in
        :attr:`NavData.bad_lines`.  A corrupt header always raises.

    Returns
    -------
    NavData
        Records of all files, duplicates (same ``sv``, ``toe_gps_s``,
        ``toc_gps_s``, ``af0_s``) dropped, sorted by system, satellite number
        and ``toe_gps_s``.

    Raises
    ------
    InputNotFoundError
        A file does not exist.
    InputFormatError
        A header or record is corrupt, cut or implausible; the message names the file
        and line.
    EmptyInputError
        No GPS/GLONASS/Galileo/BeiDou/QZSS record in any file.
    ParameterError
        ``on_bad_lines`` is not "error" or "skip".
    """
    one_of("on_bad_lines", on_bad_lines, ("error", "skip"))
    if isinstance(paths, (str, Path)):
        paths = [paths]
    paths = [Path(p) for p in paths]
    kep, glo, skipped, iono, leap, bad = [], [], {}, {}, None, []
    for p in paths:
        hdr, k, g, s = _read_one(p, on_bad_lines, bad)
        kep += k
        glo += g
        for key, v in s.items():
            skipped[key] = skipped.get(key, 0) + v
        for key, v in hdr["iono"].items():
            iono.setdefault(key, v)
        if leap is None:
            leap = hdr["leap"]
    if not kep and not glo:
        raise EmptyInputError(f"no usable navigation records in {', '.join(map(str, paths))}")
    parts = [_finish_kepler(pd.DataFrame(kep)), _finish_glonass(pd.DataFrame(glo))]
    rec = pd.concat([p for p in parts if not p.empty], ignore_index=True)
    rec["sv"] = normalize_sv(rec["sv"].to_numpy())
    rec["ref_freq_hz"] = rec["constellation"].map(REF_FREQ_HZ).astype(np.float64)
    rec = rec.drop(columns=[c for c in rec.columns if c.startswith("_")] + ["epoch_s"])
    key = ["sv", "toe_gps_s", "toc_gps_s"] + (["af0_s"] if "af0_s" in rec else []) + (
        ["clock_bias_s"] if "clock_bias_s" in rec else []
    )
    # (system, RINEX number) is the numeric order of the names: G2 before G10.
    rec = rec.drop_duplicates(subset=key).sort_values(["constellation", "prn", "toe_gps_s"],
                                                      kind="stable").reset_index(drop=True)
    rec["health"] = rec["health"].fillna(0.0)
    if "gal_fnav" in rec:
        rec["gal_fnav"] = rec["gal_fnav"].fillna(False).astype(bool)
    return NavData(
        records=rec,
        iono_alpha=iono.get("GPSA"),
        iono_beta=iono.get("GPSB"),
        iono=iono,
        leap_seconds=leap,
        skipped=skipped,
        files=[str(p) for p in paths],
        bad_lines=bad,
    )
