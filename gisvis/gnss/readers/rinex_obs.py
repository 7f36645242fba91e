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

What comes out is finite and plausible: epoch fields in range, a satellite block as long
as its epoch line announces, every observation a finite number within the bounds of
:data:`OBS_LIMITS` (C/N0 0-100 dB-Hz, pseudorange 0-1e9 m ...), loss-of-lock flags digits.
Anything else raises InputFormatError naming file and line or, with
``on_bad_lines="skip"``, leaves the satellite record (or the whole epoch, for a bad
epoch line) out and lists it in ``df.attrs["bad_lines"]``.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from gisvis._validate import one_of
from gisvis.errors import EmptyInputError, InputFormatError
from gisvis.gnss.constants import C_MPS
from gisvis.gnss.readers.text import SKIP_HINT, civil_epoch_s, open_text
from gisvis.gnss.signals import (
    carrier_frequency_hz,
    signal_from_rinex_code,
    sv_names,
    svid_from_rinex_prn,
)

__all__ = ["read_rinex_obs", "OBS_LIMITS"]

# Plausible bounds of each observation type (first letter of the code), in file units;
# a value outside is corrupt, not physics.
OBS_LIMITS = {
    "C": (0.0, 1.0e9),  # pseudorange, m
    "L": (-1.0e12, 1.0e12),  # carrier phase, cycles
    "D": (-1.0e6, 1.0e6),  # Doppler, Hz
    "S": (0.0, 100.0),  # signal strength, dB-Hz
}
_MAX_CLOCK_S = 1.0

_NS = 1_000_000_000
_KNOWN_SYSTEMS = set("GRECJSI")
# Time-system offsets to GPS time (s); GLO handled with leap seconds.
_TIME_SYSTEMS = {"GPS": 0, "GAL": 0, "QZS": 0, "IRN": 0, "BDT": 14, "GLO": None}
_GPS_UNIX_OFFSET_MS = 315_964_800_000  # 1980-01-06 in Unix ms


def read_rinex_obs(path, *, on_bad_lines="error"):
    """Read a RINEX 3 observation file into the measurement-table schema.

    Parameters
    ----------
    path : str or os.PathLike
        Plain or gzip-compressed (recognised by content) RINEX 3 observation file.
    on_bad_lines : {"error", "skip"}, default "error"
        What to do with a garbled epoch line, a satellite block cut short, or a
        satellite record with a non-numeric, non-finite or implausible field: raise
        InputFormatError naming the file and line, or leave the epoch (bad epoch
        line) or satellite record out and list it in ``df.attrs["bad_lines"]``,
        (line number, message).  A corrupt header always raises.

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
        ``attrs["bad_lines"]``: list of (line number, message) left out with
        ``on_bad_lines="skip"`` (empty otherwise).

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
    ParameterError
        ``on_bad_lines`` is not "error" or "skip".
    """
    one_of("on_bad_lines", on_bad_lines, ("error", "skip"))
    path = Path(path)
    text = open_text(path, what="RINEX observation file", errors="strict")
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()  # the final newline ends the last line; it starts none
    hdr, body_start = _parse_header(path, lines)
    obs_types = hdr["obs_types"]
    bad = []

    def reject(k, msg):
        if on_bad_lines == "error":
            raise InputFormatError(msg + SKIP_HINT.format(what="epochs or records"))
        bad.append((k + 1, msg))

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
            reject(i, f"{path}:{i + 1}: expected an epoch record ('>'), got {ln[:20]!r}")
            i += 1
            continue
        try:
            t_ns, flag, nsat, clk = _parse_epoch(path, i, ln, hdr["time_system"])
        except InputFormatError as exc:
            reject(i, str(exc))
            i += 1
            while i < n and not lines[i].startswith(">"):
                i += 1  # the epoch's records, whatever their number: left out with it
            continue
        block = lines[i + 1:i + 1 + nsat]
        cut = next((j for j, b in enumerate(block) if not b.strip() or b.startswith(">")), len(block))
        if cut < nsat:
            reject(i, f"{path}:{i + 1}: epoch announces {nsat} {'satellites' if flag in (0, 1, 6) else 'records'}"
                      f", {'the file ends' if cut == len(block) else 'the block ends'} after {cut} "
                      "(truncated or corrupt epoch)")
            i += 1 + cut
            continue
        if flag in (0, 1):
            e = len(epochs)
            epochs.append((t_ns, flag, clk))
            sat_idx.extend(range(i + 1, i + 1 + nsat))
            sat_epoch.extend([e] * nsat)
        i += 1 + nsat  # flags 2-6: nsat special/cycle-slip records follow; skip them
    sat_idx = np.asarray(sat_idx, dtype=np.int64)
    sat_epoch = np.asarray(sat_epoch, dtype=np.int64)
    sys_of = np.array([lines[k][:1] for k in sat_idx], dtype="<U1")
    known = np.isin(sys_of, list(obs_types))
    for k in sat_idx[~known]:
        what = "unknown constellation" if lines[k][:1] not in _KNOWN_SYSTEMS else \
            "constellation without SYS / # / OBS TYPES"
        reject(k, f"{path}:{k + 1}: {what} {lines[k][:3]!r}")
    sat_idx, sat_epoch, sys_of = sat_idx[known], sat_epoch[known], sys_of[known]
    if not len(sat_idx):
        raise EmptyInputError(f"{path}: no observation epochs" + (
            f" ({len(bad)} bad lines left out)" if bad else ""))

    ep_t = np.array([e[0] for e in epochs], dtype=np.int64)
    ep_flag = np.array([e[1] for e in epochs], dtype=np.int64)
    ep_clk = np.array([e[2] for e in epochs], dtype=np.float64)
    parts = []
    for letter, codes in obs_types.items():
        m = sys_of == letter
        if m.any():
            part, rejected = _system_rows(path, lines, sat_idx[m], sat_epoch[m], letter, codes,
                                          hdr["glo_slots"], on_bad_lines)
            parts.append(part)
            bad.extend(rejected)
    parts = [p for p in parts if not p.empty]
    if not parts:
        raise EmptyInputError(f"{path}: no observations" + (
            f" ({len(bad)} bad lines left out)" if bad else ""))
    out = pd.concat(parts, ignore_index=True)
    out = out.sort_values(["line", "_order"], kind="stable").drop(columns="_order")
    e = out["epoch"].to_numpy()
    gps_ns = ep_t[e]
    out.insert(2, "gps_time_ns", gps_ns)
    out.insert(3, "gps_time_frac_ns", 0.0)
    out.insert(4, "utc_time_ms", _utc_ms(gps_ns))
    out["epoch_flag"] = ep_flag[e]
    out["rx_clock_offset_s"] = ep_clk[e]
    out = out.reset_index(drop=True)
    out.attrs["bad_lines"] = sorted(bad)
    return out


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
                if cur not in _KNOWN_SYSTEMS:
                    raise InputFormatError(f"{path}:{i + 1}: unknown satellite system {cur!r} in "
                                           "SYS / # / OBS TYPES")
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
        for code in d["codes"]:
            try:
                if len(code) != 3:
                    raise InputFormatError(f"{code!r} is not a 3-character observation code")
                signal_from_rinex_code(letter, code[1:])
            except InputFormatError as exc:
                raise InputFormatError(f"{path}: system {letter} SYS / # / OBS TYPES: {exc}") from None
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
        if not (whole.isdigit() and (frac.isdigit() or not frac)):
            raise ValueError(sec)
        sec_ns = int(whole) * _NS + int((frac + "000000000")[:9])
    except ValueError:
        raise InputFormatError(f"{path}:{i + 1}: garbled epoch record {ln.strip()!r}") from None
    civil_epoch_s(f"{path}:{i + 1}", y, mo, d, h, mi, sec_ns / _NS)
    if not (0 <= flag <= 6 and 0 <= nsat):
        raise InputFormatError(f"{path}:{i + 1}: epoch flag {flag} / {nsat} satellites out of range")
    if not (np.isnan(clk) or abs(clk) <= _MAX_CLOCK_S):
        raise InputFormatError(f"{path}:{i + 1}: receiver clock offset {clk:g} s is not a finite "
                               f"number within {_MAX_CLOCK_S:g} s")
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


class _Bad:
    """Bad satellite records of one system: raise at the first, or collect them all."""

    def __init__(self, path, idx, on_bad_lines):
        self.path, self.idx, self.skip = path, idx, on_bad_lines == "skip"
        self.mask = np.zeros(len(idx), bool)
        self.msgs = {}

    def add(self, rows, why):
        """Mark ``rows`` (positions into idx) bad, ``why(j)`` their message tail."""
        for j in np.flatnonzero(rows):
            msg = f"{self.path}:{self.idx[j] + 1}: {why(j)}"
            if not self.skip:
                raise InputFormatError(msg + SKIP_HINT.format(what="satellite records"))
            if not self.mask[j]:
                self.mask[j] = True
                self.msgs[j] = msg


def _fields(lines, idx, width, bad):
    """Fixed-width byte matrix (n, width) of the lines ``lines[idx]``."""
    rows = []
    long = np.zeros(len(idx), bool)
    for j, k in enumerate(idx):
        s = lines[k].rstrip("\r")
        if len(s) > width:
            long[j] = bool(s[width:].strip())
            s = s[:width]
        rows.append(s.ljust(width))
    bad.add(long, lambda j: "more observations than the header's SYS / # / OBS TYPES")
    buf = "".join(rows).encode("ascii", "replace")  # text was read as strict ASCII
    return np.frombuffer(buf, dtype=np.uint8).reshape(len(rows), width)


def _to_float(chunk, what, bad, lo=-np.inf, hi=np.inf):
    """Byte matrix of F14.3-like fields -> float64, blanks -> NaN; bad fields -> NaN + ``bad``."""
    blank = (chunk == 32).all(axis=1)
    fixed = chunk.copy()
    if blank.any():
        fixed[blank] = np.frombuffer(b"nan".rjust(chunk.shape[1]), dtype=np.uint8)
    strs = np.ascontiguousarray(fixed).view(f"S{chunk.shape[1]}").ravel()
    try:
        out = strs.astype(np.float64)
    except ValueError:
        out = np.full(len(strs), np.nan)
        junk = np.zeros(len(strs), bool)
        for j, s in enumerate(strs):
            try:
                out[j] = float(s)
            except ValueError:
                junk[j] = True
        bad.add(junk, lambda j: f"{what} field {strs[j].decode('ascii', 'replace').strip()!r} "
                                "is not a number")
    # A written 'nan'/'inf' (or 1e309) is not a blank: it is a corrupt field.
    odd = ~blank & ~np.isfinite(out) & ~bad.mask
    with np.errstate(invalid="ignore"):
        odd |= np.isfinite(out) & ((out < lo) | (out > hi))
    bad.add(odd, lambda j: f"{what} field {strs[j].decode('ascii', 'replace').strip()!r} is not "
                           f"a finite number within [{lo:g}, {hi:g}]")
    out[bad.mask] = np.nan
    return out


def _system_rows(path, lines, idx, epoch, letter, codes, glo_slots, on_bad_lines="error"):
    """(rows of one system, [(line, message) of the records left out])."""
    bad = _Bad(path, idx, on_bad_lines)
    width = 3 + 16 * len(codes)
    mat = _fields(lines, idx, width, bad)
    prn_chunk = mat[:, 1:3].copy()
    prn_chunk[prn_chunk == 32] = ord("0")  # 'G 4' style padding
    prn_f = _to_float(prn_chunk, "satellite number", bad, 0, 99)
    prn = np.nan_to_num(prn_f).astype(np.int64)
    svid = svid_from_rinex_prn(np.full(len(idx), letter), prn)
    values, lli = {}, {}
    for j, code in enumerate(codes):
        a = 3 + 16 * j
        lo, hi = OBS_LIMITS.get(code[:1], (-np.inf, np.inf))
        values[code] = _to_float(mat[:, a:a + 14], code, bad, lo, hi)
        flag = mat[:, a + 14].astype(np.int64)
        bad.add((flag != 32) & ((flag < ord("0")) | (flag > ord("9"))),
                lambda k, flag=flag, code=code: f"{code} loss-of-lock flag {chr(flag[k])!r} is not a digit")
        lli[code] = np.where(flag == 32, -1, flag - ord("0"))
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
        parts.append(part.loc[has & ~bad.mask])
    rejected = [(int(idx[j]) + 1, m) for j, m in sorted(bad.msgs.items())]
    if not parts:
        return pd.DataFrame(), rejected
    return pd.concat(parts, ignore_index=True), rejected


def _utc_ms(gps_ns):
    from gisvis.gnss.timesys import gps_to_utc_s

    gps_s = gps_ns.astype(np.float64) / 1e9
    leap = np.rint(gps_s - gps_to_utc_s(gps_s)).astype(np.int64)
    return (gps_ns - leap * _NS) // 1_000_000 + _GPS_UNIX_OFFSET_MS
