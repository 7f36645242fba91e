"""RINEX 3.03 observation files from GnssLogger raw logs (``gisvis gnss to-rinex``).

Tools such as RTKLIB (``rnx2rtkp``, ``convbin``) cannot read a GnssLogger log;
:func:`write_rinex_obs` writes its measurements as RINEX 3.03 mixed observations, every
constellation and band the log has, so that a peer tool can process the same measurements
as gisvis.  What goes in, per row of :func:`gisvis.gnss.readers.android.read_android`
(the rows that pass its measurement checks):

* one epoch per GnssLogger measurement epoch, tagged with the receiver time
  ``TimeNanos - (FullBiasNanos + BiasNanos)`` in GPS time, written to the format's
  100 ns (GnssLogger's own RINEX does the same);
* one observation code per signal: the band of the signal (``L1`` -> ``1``, ``E5a`` ->
  ``5``, ``B1I`` -> ``2``...) and the attribute from the log's ``CodeType`` where it has
  one, else the civil code a phone tracks (:data:`DEFAULT_ATTRIBUTES`: ``1C``, ``5Q``,
  ``2I``...);
* ``C`` = ``pseudorange_m``; ``L`` = ``adr_m / lambda`` (cycles) where the
  accumulated-delta-range state is valid, with the loss-of-lock indicator 1 on a reset or
  cycle slip and the half-cycle bit where a half-cycle ambiguity is reported unresolved;
  ``D`` = ``-prr_mps / lambda`` (Hz; RINEX Doppler is positive for an approaching
  satellite); ``S`` = ``cn0_dbhz`` (``SIGNAL STRENGTH UNIT`` DBHZ) and the signal-strength
  indicator ``min(max(int(cn0 / 6), 1), 9)`` on ``C`` and ``L``.  ``lambda`` is the
  nominal wavelength (:func:`gisvis.gnss.signals.carrier_frequency_hz`; GLONASS FDMA
  from its channel, written to ``GLONASS SLOT / FRQ #``), the one a RINEX reader uses, so
  reading the file back gives the log's values to the format's resolution (1 mm, 0.001
  cycle, 0.001 Hz, 0.001 dB-Hz).

Left out, and counted in :attr:`RinexWriteResult.dropped`: rows whose signal has no
RINEX band (``signal == "unknown"``), GLONASS rows whose orbital slot is unknown (svid
93-106: a RINEX satellite needs a slot), and a second row of the same satellite and code
in one epoch (the first is kept).  Values that do not fit the F14.3 field are left blank.
The file is written atomically (:func:`gisvis.io.table.write_text`; ``.gz`` compressed).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pandas as pd

from gisvis.errors import EmptyInputError, ParameterError
from gisvis.gnss.constants import C_MPS
from gisvis.gnss.signals import carrier_frequency_hz, rinex_band, rinex_sv

__all__ = [
    "DEFAULT_ATTRIBUTES",
    "RinexWriteResult",
    "rinex_obs_text",
    "write_rinex_obs",
]

#: Attribute of each signal when the log has no ``CodeType``: the code a phone tracks
#: (GnssLogger writes ``1C``/``5Q`` for GPS and Galileo; BeiDou B1I is ``2I``).
DEFAULT_ATTRIBUTES = {
    "G": {"L1": "C", "L2": "L", "L5": "Q"},
    "J": {"L1": "C", "L2": "L", "L5": "Q", "L6": "L"},
    "S": {"L1": "C", "L5": "I"},
    "E": {"E1": "C", "E5a": "Q", "E5b": "Q", "E5": "Q", "E6": "C"},
    "C": {"B1I": "I", "B1C": "P", "B2a": "P", "B2I": "I", "B2b": "P", "B2": "P", "B3I": "I"},
    "R": {"G1": "C", "G2": "C", "G3": "Q", "G1a": "P", "G2a": "P"},
    "I": {"L5": "A", "S": "A"},
}
_SYSTEM_ORDER = "GRECJSI"
_NS = 1_000_000_000
_GPS_EPOCH = datetime(1980, 1, 6, tzinfo=timezone.utc)
_FIELD_MAX = 9_999_999_999.999  # F14.3
# android.location.GnssMeasurement.ADR_STATE_* bits.
_ADR_VALID, _ADR_RESET, _ADR_CYCLE_SLIP = 1, 2, 4
_ADR_HALF_RESOLVED, _ADR_HALF_REPORTED = 8, 16


@dataclass(frozen=True)
class RinexWriteResult:
    """What :func:`write_rinex_obs` wrote.

    Attributes
    ----------
    path : pathlib.Path or None
        The file (None from :func:`rinex_obs_text`).
    n_epochs, n_records : int
        Epochs and satellite records written.
    obs_types : dict
        System letter -> observation codes (``["C1C", "L1C", "D1C", "S1C", ...]``).
    dropped : dict
        Reason -> rows of the log left out (module docstring).
    source : str
        The log read.
    """

    path: Path | None
    n_epochs: int
    n_records: int
    obs_types: dict
    dropped: dict = field(default_factory=dict)
    source: str = ""


def _read(log, filters):
    from gisvis.gnss.readers.android import AndroidLog, read_android

    if isinstance(log, AndroidLog):
        return log
    if isinstance(log, (str, Path)):
        return read_android(log, **filters)
    raise ParameterError(f"log must be a GnssLogger log path or an AndroidLog, got {type(log).__name__}")


def _codes(raw):
    """Per row: RINEX code (band + attribute), '' where the signal has no band."""
    const = raw["constellation"].astype(str).to_numpy()
    sig = raw["signal"].astype(str).to_numpy()
    ct = raw["code_type"].astype(object).to_numpy() if "code_type" in raw else np.full(len(raw), None)
    out = np.empty(len(raw), dtype=object)
    for i, (c, s, a) in enumerate(zip(const, sig, ct)):
        band = rinex_band(c, s)
        if band is None:
            out[i] = ""
            continue
        attr = a.strip() if isinstance(a, str) and len(a.strip()) == 1 and a.strip().isalpha() else \
            DEFAULT_ATTRIBUTES[c][s]
        out[i] = band + attr.upper()
    return out


def _wavelength_m(raw):
    const = raw["constellation"].astype(str).to_numpy()
    sig = raw["signal"].astype(str).to_numpy()
    k = raw["glo_channel"].to_numpy(np.float64) if "glo_channel" in raw else np.full(len(raw), np.nan)
    f = np.array([carrier_frequency_hz(c, s, kk if c == "R" else None) if s != "unknown" else np.nan
                  for c, s, kk in zip(const, sig, k)], dtype=np.float64)
    return C_MPS / f


def _f14(v, lli="", ssi=""):
    if not np.isfinite(v) or abs(v) > _FIELD_MAX:
        return " " * 16
    return f"{v:14.3f}{lli or ' ':1s}{ssi or ' ':1s}"


def _civil(t100):
    """100 ns units since the GPS epoch -> (y, mo, d, h, mi, seconds text F11.7)."""
    whole, frac = divmod(int(t100), 10_000_000)
    dt = _GPS_EPOCH + timedelta(seconds=whole)
    sec = f"{dt.second:2d}.{frac:07d}"
    return dt.year, dt.month, dt.day, dt.hour, dt.minute, sec


def _hdr(text, label):
    return f"{text:<60.60s}{label:<20s}"


def _obs_type_lines(letter, codes):
    lines = []
    for i in range(0, len(codes), 13):
        chunk = "".join(f" {c:3s}" for c in codes[i:i + 13])
        head = f"{letter:1s}  {len(codes):3d}" if i == 0 else " " * 6
        lines.append(_hdr(head + chunk, "SYS / # / OBS TYPES"))
    return lines


def _glo_slot_lines(slots):
    items = sorted(slots.items())
    lines = []
    for i in range(0, max(len(items), 1), 8):
        chunk = "".join(f"R{s:02d} {k:2d} " for s, k in items[i:i + 8])
        head = f"{len(items):3d} " if i == 0 else " " * 4
        lines.append(_hdr(head + chunk, "GLONASS SLOT / FRQ #"))
    return lines


def rinex_obs_text(log, *, marker_name: str | None = None, max_bias_sigma_ns: float = 1e7,
                   max_sv_time_sigma_ns: float = 500.0, max_time_offset_ns: float = 1e9,
                   min_pseudorange_m: float = 1.0e7, max_pseudorange_m: float = 4.5e7,
                   min_cn0_dbhz: float = 0.0, drop_multipath: bool = False, check_state: bool = True,
                   on_bad_lines: str = "error"):
    """The RINEX 3.03 observation text of a GnssLogger log, and what went in.

    Parameters
    ----------
    log : path-like or AndroidLog
        A GnssLogger raw log (plain or gzip; read with
        :func:`~gisvis.gnss.readers.android.read_android`'s default measurement checks),
        or a log already read, e.g. with other thresholds.
    marker_name : str, optional
        ``MARKER NAME`` (default the log's file stem).
    max_bias_sigma_ns, max_sv_time_sigma_ns, max_time_offset_ns, min_pseudorange_m, \
max_pseudorange_m, min_cn0_dbhz, drop_multipath, check_state, on_bad_lines
        The measurement checks of :func:`gisvis.gnss.readers.android.read_android` (same
        names and defaults, :data:`gisvis.gnss.filters.FILTER_DEFAULTS`) used to read a
        log given as a path; a log already read keeps the rows it has.

    Returns
    -------
    text : str
    result : RinexWriteResult
        ``path`` None.

    Raises
    ------
    EmptyInputError
        No row of the log can be written (module docstring).
    """
    a = _read(log, {"max_bias_sigma_ns": max_bias_sigma_ns, "max_sv_time_sigma_ns": max_sv_time_sigma_ns,
                    "max_time_offset_ns": max_time_offset_ns, "min_pseudorange_m": min_pseudorange_m,
                    "max_pseudorange_m": max_pseudorange_m, "min_cn0_dbhz": min_cn0_dbhz,
                    "drop_multipath": drop_multipath, "check_state": check_state,
                    "on_bad_lines": on_bad_lines})
    raw = a.raw
    dropped = {}
    codes = _codes(raw)
    no_band = codes == ""
    if no_band.any():
        dropped["signal without a RINEX band"] = int(no_band.sum())
    const = raw["constellation"].astype(str).to_numpy()
    svid = raw["svid"].to_numpy(np.int64)
    no_slot = (const == "R") & ~((svid >= 1) & (svid <= 24))
    if no_slot.any():
        dropped["GLONASS slot unknown (svid 93-106)"] = int((no_slot & ~no_band).sum())
    keep = ~no_band & ~no_slot
    d = pd.DataFrame({
        "epoch": raw["epoch"].to_numpy(), "t_ns": raw["gps_time_ns"].to_numpy(np.int64),
        "frac": raw["gps_time_frac_ns"].to_numpy(np.float64) if "gps_time_frac_ns" in raw else 0.0,
        "sv": rinex_sv(raw["sv"].astype(str).to_numpy()), "sys": const, "code": codes,
        "pr": raw["pseudorange_m"].to_numpy(np.float64),
        "prr": raw["prr_mps"].to_numpy(np.float64) if "prr_mps" in raw else np.nan,
        "cn0": raw["cn0_dbhz"].to_numpy(np.float64) if "cn0_dbhz" in raw else np.nan,
        "adr": raw["adr_m"].to_numpy(np.float64) if "adr_m" in raw else np.nan,
        "adr_state": pd.to_numeric(raw["adr_state"], errors="coerce").fillna(0).to_numpy(np.int64)
        if "adr_state" in raw else 0,
        "lam": _wavelength_m(raw), "glo_k": raw["glo_channel"].to_numpy(np.float64)
        if "glo_channel" in raw else np.nan, "svid": svid,
    })[keep]
    dup = d.duplicated(["epoch", "sv", "code"], keep="first").to_numpy()
    if dup.any():
        dropped["second row of a satellite and code in an epoch"] = int(dup.sum())
        d = d[~dup]
    if d.empty:
        raise EmptyInputError(f"{a.source}: no measurement row can be written as RINEX "
                              f"(left out: {dropped or 'every row failed the reader checks'})")

    # Observation types per system: bands in order, each C L D S.
    obs_types = {}
    for letter in _SYSTEM_ORDER:
        cs = sorted(set(d.loc[d["sys"] == letter, "code"]), key=lambda c: (c[0] not in "1", c))
        if cs:
            obs_types[letter] = [t + c for c in cs for t in "CLDS"]
    col_of = {(s, t): i for s, ts in obs_types.items() for i, t in enumerate(ts)}

    # Per row: the four fields of its code.
    ok_adr = (d["adr_state"].to_numpy() & _ADR_VALID) != 0
    adr_st = d["adr_state"].to_numpy()
    lli = np.where((adr_st & (_ADR_RESET | _ADR_CYCLE_SLIP)) != 0, 1, 0)
    lli |= np.where(((adr_st & _ADR_HALF_REPORTED) != 0) & ((adr_st & _ADR_HALF_RESOLVED) == 0), 2, 0)
    cn0 = d["cn0"].to_numpy()
    ssi = np.where(np.isfinite(cn0), np.clip(np.floor(np.nan_to_num(cn0) / 6.0), 1, 9), 0).astype(int)
    lam = d["lam"].to_numpy()
    cyc = np.where(ok_adr, d["adr"].to_numpy() / lam, np.nan)
    dop = -d["prr"].to_numpy() / lam
    pr = d["pr"].to_numpy()

    # Epoch times: receiver time in 100 ns units (the format's resolution).
    t_ns = d["t_ns"].to_numpy(np.int64)  # ~1.4e18: whole seconds in int64, the rest in float
    t100 = (t_ns // _NS) * 10_000_000 + np.rint(((t_ns % _NS) + d["frac"].to_numpy()) / 100.0).astype(np.int64)
    d = d.assign(_t100=t100, _i=np.arange(len(d)))

    # One pass over the rows sorted by epoch, system, satellite: each row fills the four
    # fields of its code in its satellite's record (strings formatted once per value).
    sv_arr = d["sv"].to_numpy(object)
    key = np.array([(_SYSTEM_ORDER.index(v[0]), int(v[1:])) for v in sv_arr], dtype=np.int64).reshape(-1, 2)
    order = np.lexsort((np.arange(len(d)), key[:, 1], key[:, 0], d["epoch"].to_numpy()))
    code_arr = d["code"].to_numpy(object)
    base = np.array([col_of[(v[0], "C" + c)] for v, c in zip(sv_arr, code_arr)], dtype=np.int64)
    ssi_s = [str(v) if v else "" for v in ssi]
    f_c = [_f14(v, "", q) for v, q in zip(pr, ssi_s)]
    f_l = [_f14(v, str(k) if k else "", q) for v, k, q in zip(cyc, lli, ssi_s)]
    f_d = [_f14(v) for v in dop]
    f_s = [_f14(v) for v in cn0]
    ep_arr = d["epoch"].to_numpy()
    t100_arr = d["_t100"].to_numpy()
    records = []
    n_records = 0
    blank = " " * 16
    cur_ep, cur_sv, fields, head_at, n_sats = None, None, None, -1, 0

    def close_sat():
        records.append((cur_sv + "".join(fields)).rstrip())

    for i in order:
        e, sv = ep_arr[i], sv_arr[i]
        if e != cur_ep:
            if cur_sv is not None:
                close_sat()
                records[head_at] += f"{n_sats:3d}"
            y, mo, dd, hh, mi, sec = _civil(int(t100_arr[i]))
            records.append(f"> {y:4d} {mo:02d} {dd:02d} {hh:02d} {mi:02d}{sec:>11s}  0")
            head_at, n_sats, cur_ep, cur_sv = len(records) - 1, 0, e, None
        if sv != cur_sv:
            if cur_sv is not None:
                close_sat()
            cur_sv, n_sats, n_records = sv, n_sats + 1, n_records + 1
            fields = [blank] * len(obs_types[sv[0]])
        b = base[i]  # C, L, D, S of a code are consecutive in obs_types
        fields[b], fields[b + 1], fields[b + 2], fields[b + 3] = f_c[i], f_l[i], f_d[i], f_s[i]
    close_sat()
    records[head_at] += f"{n_sats:3d}"

    # Header.
    from gisvis.gnss.observables import fix_mean_ecef

    xyz, _ = fix_mean_ecef(a.fix) if a.fix is not None and len(a.fix) else (None, "")
    xyz = (0.0, 0.0, 0.0) if xyz is None else tuple(float(v) for v in xyz)
    name = marker_name or (Path(a.source).name.split(".")[0] if a.source else "gnss_log")
    model = " ".join(str(a.header.get(k, "")) for k in ("manufacturer", "model")).strip() or "Unknown"
    from gisvis import __version__

    now = datetime.now(timezone.utc).strftime("%Y%m%d %H%M%S UTC")
    first, last = _civil(int(d["_t100"].min())), _civil(int(d["_t100"].max()))
    hdr = [
        _hdr(f"{'3.03':>9s}{'':11s}{'OBSERVATION DATA':<20s}{'M':<20s}", "RINEX VERSION / TYPE"),
        _hdr(f"{'gisvis ' + __version__:<20.20s}{'':<20s}{now:<20s}", "PGM / RUN BY / DATE"),
        _hdr(f"converted from {Path(a.source).name} (GnssLogger {a.header_version or '?'})", "COMMENT"),
        _hdr(name, "MARKER NAME"),
        _hdr("NON_GEODETIC", "MARKER TYPE"),
        _hdr(f"{'Unknown':<20s}{'Unknown':<40s}", "OBSERVER / AGENCY"),
        _hdr(f"{'Unknown':<20.20s}{model:<20.20s}{a.header_version or 'Unknown':<20.20s}",
             "REC # / TYPE / VERS"),
        _hdr(f"{'Unknown':<20s}{'Unknown':<20s}", "ANT # / TYPE"),
        _hdr(f"{xyz[0]:14.4f}{xyz[1]:14.4f}{xyz[2]:14.4f}", "APPROX POSITION XYZ"),
        _hdr(f"{0.0:14.4f}{0.0:14.4f}{0.0:14.4f}", "ANTENNA: DELTA H/E/N"),
    ]
    for letter, ts in obs_types.items():
        hdr += _obs_type_lines(letter, ts)
    hdr.append(_hdr("DBHZ", "SIGNAL STRENGTH UNIT"))
    for lab, (y, mo, dd, hh, mi, sec) in (("TIME OF FIRST OBS", first), ("TIME OF LAST OBS", last)):
        hdr.append(_hdr(f"{y:6d}{mo:6d}{dd:6d}{hh:6d}{mi:6d}{float(sec):13.7f}{'':5s}GPS", lab))
    for letter, ts in obs_types.items():
        for t in ts:
            if t[0] == "L":
                hdr.append(_hdr(f"{letter} {t}", "SYS / PHASE SHIFT"))
    if "R" in obs_types:
        g = d[d["sys"] == "R"]
        slots = {int(s): int(k) for s, k in zip(g["svid"], g["glo_k"]) if np.isfinite(k)}
        hdr += _glo_slot_lines(slots)
        hdr.append(_hdr(" C1C    0.000 C1P    0.000 C2C    0.000 C2P    0.000", "GLONASS COD/PHS/BIS"))
    hdr.append(_hdr("", "END OF HEADER"))
    text = "\n".join([*hdr, *records]) + "\n"
    res = RinexWriteResult(path=None, n_epochs=int(d["epoch"].nunique()), n_records=n_records,
                           obs_types=obs_types, dropped=dropped, source=a.source)
    return text, res


def write_rinex_obs(log, output, *, overwrite: bool = False, marker_name: str | None = None,
                    max_bias_sigma_ns: float = 1e7, max_sv_time_sigma_ns: float = 500.0,
                    max_time_offset_ns: float = 1e9, min_pseudorange_m: float = 1.0e7,
                    max_pseudorange_m: float = 4.5e7, min_cn0_dbhz: float = 0.0,
                    drop_multipath: bool = False, check_state: bool = True,
                    on_bad_lines: str = "error"):
    """Write a GnssLogger log as a RINEX 3.03 observation file.

    Parameters
    ----------
    log : path-like or AndroidLog
        GnssLogger raw log (plain or gzip) or a log already read
        (:func:`gisvis.gnss.readers.android.read_android`); see :func:`rinex_obs_text`.
        CLI: the LOG argument.
    output : path-like
        The RINEX file (``.obs``, ``.23o``, ``.rnx``; ``.gz`` is compressed).
    overwrite : bool, default False
        Replace an existing file.
    marker_name : str, optional
        ``MARKER NAME`` (default the log's file stem).
    max_bias_sigma_ns, max_sv_time_sigma_ns, max_time_offset_ns, min_pseudorange_m, \
max_pseudorange_m, min_cn0_dbhz, drop_multipath, check_state, on_bad_lines
        Measurement checks of the log's reader (:func:`rinex_obs_text`).

    Returns
    -------
    RinexWriteResult

    Raises
    ------
    InputNotFoundError, InputFormatError, EmptyInputError
        Unreadable log, or nothing to write.
    OutputExistsError, OutputWriteError
        ``output`` exists without ``overwrite`` (checked before the log is read), or
        cannot be written.
    """
    from gisvis.io.table import write_text
    from gisvis.provenance import check_output

    check_output(output, overwrite)
    text, res = rinex_obs_text(log, marker_name=marker_name, max_bias_sigma_ns=max_bias_sigma_ns,
                               max_sv_time_sigma_ns=max_sv_time_sigma_ns,
                               max_time_offset_ns=max_time_offset_ns,
                               min_pseudorange_m=min_pseudorange_m,
                               max_pseudorange_m=max_pseudorange_m, min_cn0_dbhz=min_cn0_dbhz,
                               drop_multipath=drop_multipath, check_state=check_state,
                               on_bad_lines=on_bad_lines)
    path = write_text(output, text, overwrite=overwrite, encoding="ascii")
    return RinexWriteResult(path=path, n_epochs=res.n_epochs, n_records=res.n_records,
                            obs_types=res.obs_types, dropped=res.dropped, source=res.source)
