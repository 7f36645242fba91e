"""RINEX 3 observation files -> the per-signal measurement table of :mod:`.android`.

A compact fixed-width parser (RINEX 3.0x, any system mix).  Observation codes
``C``/``L``/``D``/``S`` of one band+attribute (``1C``, ``5Q``) make one row:

* ``pseudorange_m`` = C (m);
* ``prr_mps`` = -D * lambda (RINEX Doppler is positive for an approaching
  satellite, Android's pseudorange rate negative);
* ``adr_m`` = L * lambda (carrier phase in metres);
* ``cn0_dbhz`` = S (``SIGNAL STRENGTH UNIT`` DBHZ, the GnssLogger convention).

Only the data lines are split in Python per epoch; fields are converted in bulk
with numpy from a fixed-width byte matrix per system.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from gisvis.errors import EmptyInputError, InputFormatError
from gisvis.gnss.readers.text import open_text
from gisvis.gnss.constants import C_MPS
from gisvis.gnss.signals import (
    carrier_frequency_hz,
    signal_from_rinex_code,
    sv_names,
    svid_from_rinex_prn,
)

__all__ = ["read_rinex_obs"]

_NS = 1_000_000_000
_KNOWN_SYSTEMS = set("GRECJSI")
# Time-system offsets to GPS time (s); GLO handled with leap seconds.
_TIME_SYSTEMS = {"GPS": 0, "GAL": 0, "QZS": 0, "IRN": 0, "BDT": 14, "GLO": None}
_GPS_UNIX_OFFSET_MS = 315_964_800_000  # 1980-01-06 in Unix ms


def read_rinex_obs(path):
    """Read a RINEX 3 observation file into the measurement-table schema.

    Parameters
    ----------
    path : str or os.PathLike
        Plain or gzip-compressed (recognised by content) RINEX 3 observation file.

    Returns
    -------
    pandas.DataFrame
        One row per epoch x satellite x signal that has at least one observation.
        Columns: ``epoch``, ``line`` (line number of the satellite record),
        ``gps_time_ns`` (int64, epoch time tag in GPS time, exact to the file's
        100 ns resolution), ``gps_time_frac_ns`` (0.0), ``utc_time_ms``, ``sv``,
        ``constellation``, ``svid`` (Android convention, see
        :mod:`gisvis.gnss.signals`), ``signal``, ``rinex_code`` (``"1C"``),
        ``glo_channel``, ``carrier_hz`` (nominal), ``pseudorange_m``,
        ``pseudorange_sigma_m`` (NaN: RINEX has none), ``prr_mps``,
        ``prr_sigma_mps`` (NaN), ``cn0_dbhz``, ``adr_m``, ``lli`` (loss-of-lock
        indicator of the phase, -1 blank), ``epoch_flag``, ``rx_clock_offset_s``.

    Raises
    ------
    InputNotFoundError
        If ``path`` is not a file.
    InputFormatError
        Not RINEX 3 observations; a satellite of a system without
        ``SYS / # / OBS TYPES``; a garbled epoch or observation field (the message
        names the line).
    EmptyInputError
        No observation epochs.
    """
    path = Path(path)
    text = open_text(path, what="RINEX observation file", errors="strict")
    lines = text.split("\n")
    hdr, body_start = _parse_header(path, lines)
    obs_types = hdr["obs_types"]

    # Walk the epochs (Python loop over epochs only, not over fields).
    sat_idx = []  # line index of every satellite record
    sat_epoch = []
    epochs = []  # (gps_time_ns, flag, clock_offset_s)
    i, n = body_start, len(lines)
    while i < n:
        ln = lines[i].rstrip("\r")
        if not ln.strip():
            i += 1
            continue
        if ln[0] != ">":
            raise InputFormatError(f"{path}:{i + 1}: expected an epoch record ('>'), got {ln[:20]!r}")
        t_ns, flag, nsat, clk = _parse_epoch(path, i, ln, hdr["time_system"])
        if flag in (0, 1, 6):
            if i + nsat >= n + 1:
                raise InputFormatError(f"{path}:{i + 1}: epoch announces {nsat} satellites, "
                                       "file ends first (truncated)")
            if flag != 6:
                e = len(epochs)
                epochs.append((t_ns, flag, clk))
                sat_idx.extend(range(i + 1, i + 1 + nsat))
                sat_epoch.extend([e] * nsat)
        i += 1 + nsat  # flags 2-5: nsat special records follow; skip them
    if not epochs:
        raise EmptyInputError(f"{path}: no observation epochs")
    sat_idx = np.asarray(sat_idx, dtype=np.int64)
    sat_epoch = np.asarray(sat_epoch, dtype=np.int64)
    sys_of = np.array([lines[k][:1] for k in sat_idx], dtype="<U1")
    for letter in np.unique(sys_of):
        if letter not in obs_types:
            k = sat_idx[np.flatnonzero(sys_of == letter)[0]]
            what = "unknown constellation" if letter not in _KNOWN_SYSTEMS else \
                "constellation without SYS / # / OBS TYPES"
            raise InputFormatError(f"{path}:{k + 1}: {what} {lines[k][:3]!r}")

    ep_t = np.array([e[0] for e in epochs], dtype=np.int64)
    ep_flag = np.array([e[1] for e in epochs], dtype=np.int64)
    ep_clk = np.array([e[2] for e in epochs], dtype=np.float64)
    parts = []
    for letter, codes in obs_types.items():
        m = sys_of == letter
        if m.any():
            parts.append(_system_rows(path, lines, sat_idx[m], sat_epoch[m], letter, codes,
                                      hdr["glo_slots"]))
    out = pd.concat(parts, ignore_index=True)
    out = out.sort_values(["line", "_order"], kind="stable").drop(columns="_order")
    e = out["epoch"].to_numpy()
    gps_ns = ep_t[e]
    out.insert(2, "gps_time_ns", gps_ns)
    out.insert(3, "gps_time_frac_ns", 0.0)
    out.insert(4, "utc_time_ms", _utc_ms(gps_ns))
    out["epoch_flag"] = ep_flag[e]
    out["rx_clock_offset_s"] = ep_clk[e]
    return out.reset_index(drop=True)


def _parse_header(path, lines):
    hdr = {"obs_types": {}, "glo_slots": {}, "time_system": None}
    first = lines[0].rstrip("\r") if lines else ""
    if "RINEX VERSION / TYPE" not in first:
        raise InputFormatError(f"{path}:1: not a RINEX file (no 'RINEX VERSION / TYPE')")
    try:
        version = float(first[:9])
    except ValueError:
        raise InputFormatError(f"{path}:1: bad RINEX version {first[:9]!r}") from None
    if first[20:21] != "O":
        raise InputFormatError(f"{path}:1: not an observation file (type {first[20:21]!r})")
    if not 3.0 <= version < 4.0:
        raise InputFormatError(f"{path}:1: RINEX {version} observation files are not supported "
                               "(RINEX 3 only)")
    default_ts = {"G": "GPS", "R": "GLO", "E": "GAL", "C": "BDT", "J": "QZS", "I": "IRN"}
    cur = None
    for i, raw in enumerate(lines):
        ln = raw.rstrip("\r")
        label = ln[60:].strip()
        if label == "END OF HEADER":
            break
        if label == "SYS / # / OBS TYPES":
            if ln[0] != " ":
                cur = ln[0]
                try:
                    hdr["obs_types"][cur] = {"n": int(ln[3:6]), "codes": []}
                except ValueError:
                    raise InputFormatError(f"{path}:{i + 1}: bad SYS / # / OBS TYPES") from None
            if cur is None:
                raise InputFormatError(f"{path}:{i + 1}: continuation without a system")
            hdr["obs_types"][cur]["codes"].extend(ln[7:60].split())
        elif label == "GLONASS SLOT / FRQ #":
            for slot, k in re.findall(r"R(\d\d) +(-?\d+)", ln[4:60]):
                hdr["glo_slots"][int(slot)] = int(k)
        elif label == "TIME OF FIRST OBS":
            hdr["time_system"] = ln[48:51].strip() or None
    else:
        raise InputFormatError(f"{path}: no END OF HEADER")
    types = {}
    for letter, d in hdr["obs_types"].items():
        if len(d["codes"]) != d["n"]:
            raise InputFormatError(f"{path}: system {letter} announces {d['n']} observation "
                                   f"types, lists {len(d['codes'])}")
        types[letter] = d["codes"]
    if not types:
        raise InputFormatError(f"{path}: no SYS / # / OBS TYPES in header")
    hdr["obs_types"] = types
    if hdr["time_system"] is None:
        systems = list(types)
        hdr["time_system"] = default_ts.get(systems[0], "GPS") if len(systems) == 1 else "GPS"
    if hdr["time_system"] not in _TIME_SYSTEMS:
        raise InputFormatError(f"{path}: unsupported time system {hdr['time_system']!r}")
    return hdr, i + 1


def _parse_epoch(path, i, ln, time_system):
    """'> 2023 11 07 23 43 15.0002755  0 19  [clock]' -> (gps ns, flag, nsat, clock s)."""
    from gisvis.gnss.timesys import civil_to_seconds, leap_seconds

    try:
        y, mo, d, h, mi = (int(ln[k:k + w]) for k, w in ((2, 4), (7, 2), (10, 2), (13, 2), (16, 2)))
        sec = ln[18:29].strip()
        flag = int(ln[29:32])
        nsat = int(ln[32:35])
        clk = float(ln[41:56]) if ln[41:56].strip() else np.nan
        whole, _, frac = sec.partition(".")
        sec_ns = int(whole) * _NS + int((frac + "000000000")[:9])
    except ValueError:
        raise InputFormatError(f"{path}:{i + 1}: garbled epoch record {ln.strip()!r}") from None
    days = int(civil_to_seconds(y, mo, d)) // 86400
    t_ns = (days * 86400 + h * 3600 + mi * 60) * _NS + sec_ns
    off = _TIME_SYSTEMS[time_system]
    if off is None:  # GLONASST = UTC + 3 h
        utc_ns = t_ns - 3 * 3600 * _NS
        leap = int(leap_seconds(utc_ns / 1e9))
        t_ns = utc_ns + leap * _NS
    else:
        t_ns += off * _NS
    return t_ns, flag, nsat, clk


def _fields(path, lines, idx, width):
    """Fixed-width byte matrix (n, width) of the lines ``lines[idx]``."""
    rows = []
    for k in idx:
        s = lines[k].rstrip("\r")
        if len(s) > width:
            if s[width:].strip():
                raise InputFormatError(f"{path}:{k + 1}: more observations than the header's "
                                       "SYS / # / OBS TYPES")
            s = s[:width]
        rows.append(s.ljust(width))
    try:
        buf = "".join(rows).encode("ascii")
    except UnicodeEncodeError:  # pragma: no cover - text was read as ascii
        raise InputFormatError(f"{path}: non-ASCII observation record") from None
    return np.frombuffer(buf, dtype=np.uint8).reshape(len(rows), width)


def _to_float(path, lines, idx, chunk, what):
    """Byte matrix of F14.3-like fields -> float64, blanks -> NaN."""
    blank = (chunk == 32).all(axis=1)
    fixed = chunk.copy()
    if blank.any():
        fixed[blank] = np.frombuffer(b"nan".rjust(chunk.shape[1]), dtype=np.uint8)
    strs = np.ascontiguousarray(fixed).view(f"S{chunk.shape[1]}").ravel()
    try:
        return strs.astype(np.float64)
    except ValueError:
        for j, s in enumerate(strs):
            try:
                float(s)
            except ValueError:
                raise InputFormatError(
                    f"{path}:{idx[j] + 1}: {what} field {s.decode().strip()!r} is not a number"
                ) from None
        raise  # pragma: no cover


def _system_rows(path, lines, idx, epoch, letter, codes, glo_slots):
    width = 3 + 16 * len(codes)
    mat = _fields(path, lines, idx, width)
    prn_chunk = mat[:, 1:3].copy()
    prn_chunk[prn_chunk == 32] = ord("0")  # 'G 4' style padding
    prn = _to_float(path, lines, idx, prn_chunk, "satellite number").astype(np.int64)
    svid = svid_from_rinex_prn(np.full(len(idx), letter), prn)
    values, lli = {}, {}
    for j, code in enumerate(codes):
        a = 3 + 16 * j
        values[code] = _to_float(path, lines, idx, mat[:, a:a + 14], code)
        flag = mat[:, a + 14]
        lli[code] = np.where(flag == 32, -1, flag.astype(np.int64) - ord("0"))
    groups = []
    for code in codes:
        g = code[1:]
        if g not in groups:
            groups.append(g)
    const = np.full(len(idx), letter, dtype=object)
    sv = sv_names(const.astype(str), svid)
    parts = []
    nan = np.full(len(idx), np.nan)
    for order, g in enumerate(groups):
        signal = signal_from_rinex_code(letter, g)
        if letter == "R" and signal in ("G1", "G2"):
            kk = np.array([glo_slots.get(int(s), np.nan) for s in svid], dtype=np.float64)
            f = np.array([carrier_frequency_hz("R", signal, k) for k in kk])
        else:
            kk = nan
            f = np.full(len(idx), carrier_frequency_hz(letter, signal))
        lam = C_MPS / f
        c = values.get("C" + g, nan)
        l_ = values.get("L" + g, nan)
        d = values.get("D" + g, nan)
        s = values.get("S" + g, nan)
        has = np.isfinite(c) | np.isfinite(l_) | np.isfinite(d) | np.isfinite(s)
        if not has.any():
            continue
        part = pd.DataFrame({
            "epoch": epoch, "line": idx + 1, "sv": sv, "constellation": const, "svid": svid,
            "signal": signal, "rinex_code": g, "glo_channel": kk, "carrier_hz": f,
            "pseudorange_m": c, "pseudorange_sigma_m": nan, "prr_mps": -d * lam,
            "prr_sigma_mps": nan, "cn0_dbhz": s, "adr_m": l_ * lam,
            "lli": lli.get("L" + g, np.full(len(idx), -1)), "_order": order,
        })
        parts.append(part.loc[has])
    if not parts:
        return pd.DataFrame()
    return pd.concat(parts, ignore_index=True)


def _utc_ms(gps_ns):
    from gisvis.gnss.timesys import gps_to_utc_s

    gps_s = gps_ns.astype(np.float64) / 1e9
    leap = np.rint(gps_s - gps_to_utc_s(gps_s)).astype(np.int64)
    return (gps_ns - leap * _NS) // 1_000_000 + _GPS_UNIX_OFFSET_MS
