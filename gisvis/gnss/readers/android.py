"""Android GnssLogger raw logs -> per-signal pseudorange table.

GnssLogger (and the Google Smartphone Decimeter Challenge ``gnss_log.txt``) writes a
CSV-like text file: ``#`` header lines name the columns of each record type
(``# Raw,utcTimeMillis,TimeNanos,...``), and each data line starts with its record
type (``Raw,``, ``Fix,``, ``Status,``, ``UncalAccel,`` ...).  Every header version
seen in the wild is read through the header's column names, never positions: the
2016 v1.4 layout (``ElapsedRealtimeMillis``, no ``utcTimeMillis``), v2.x (adds
``utcTimeMillis``, ``AgcDb``) and v3.x (adds ``BasebandCn0DbHz``, inter-signal
biases, ``CodeType``, ``ChipsetElapsedRealtimeNanos``).

Pseudoranges follow ``android.location.GnssMeasurement``:

* receiver time of the epoch, GPS scale:
  ``t_rx = TimeNanos + TimeOffsetNanos - (FullBiasNanos + BiasNanos)``;
  ``TimeNanos - FullBiasNanos`` is formed in exact int64 arithmetic (both are
  ~1.4e18, beyond float64's 2**53) and the fractional ``TimeOffsetNanos -
  BiasNanos`` is added only to the final ~7e7 ns difference;
* ``t_rx`` is taken in the satellite's time scale and modulo the period that
  ``ReceivedSvTimeNanos`` counts in: GPS, QZSS, SBAS, NavIC, Galileo: time of
  week (604800 s); BeiDou: time of week in BDT = GPST - 14 s; GLONASS: time of
  day in GLONASST = UTC(SU) + 3 h = GPST - leap seconds + 3 h (86400 s);
* ``dt = t_rx - ReceivedSvTimeNanos`` is wrapped into [-P/2, P/2) so a
  measurement whose transmit time lies before the week/day boundary and whose
  receive time lies after it (GLONASS midnight is at 21:00 UTC) keeps its ~70 ms
  travel time instead of being off by one period;
* ``pseudorange_m = dt * c``, c = 299792458 m/s.

Validity uses the ``State`` bits each constellation needs for an unambiguous
``ReceivedSvTimeNanos`` (see :data:`STATE_REQUIREMENTS`); every rejected row is
counted under its reason in :attr:`AndroidLog.filter_report`.
"""

from __future__ import annotations

import io
import re
from collections import Counter
from dataclasses import dataclass, field
from itertools import repeat
from pathlib import Path

import numpy as np
import pandas as pd

from gisvis._validate import finite, one_of
from gisvis.errors import EmptyInputError, InputFormatError, ParameterError
from gisvis.gnss.readers.text import read_bytes
from gisvis.gnss.constants import C_MPS
from gisvis.gnss.filters import stage_report
from gisvis.gnss.constants import DAY_NS as _DAY_NS
from gisvis.gnss.constants import WEEK_NS as _WEEK_NS
from gisvis.gnss.signals import constellation_letter, signal_from_carrier, sv_names

__all__ = [
    "AndroidLog",
    "read_android",
    "STATE_REQUIREMENTS",
    "FILTER_REASONS",
    "C_MPS",
]

# android.location.GnssMeasurement.STATE_* bits.
STATE_CODE_LOCK = 1
STATE_BIT_SYNC = 2
STATE_SUBFRAME_SYNC = 4
STATE_TOW_DECODED = 8
STATE_MSEC_AMBIGUOUS = 16
STATE_SYMBOL_SYNC = 32
STATE_GLO_STRING_SYNC = 64
STATE_GLO_TOD_DECODED = 128
STATE_BDS_D2_BIT_SYNC = 256
STATE_BDS_D2_SUBFRAME_SYNC = 512
STATE_GAL_E1BC_CODE_LOCK = 1024
STATE_GAL_E1C_2ND_CODE_LOCK = 2048
STATE_GAL_E1B_PAGE_SYNC = 4096
STATE_SBAS_SYNC = 8192
STATE_TOW_KNOWN = 16384
STATE_GLO_TOD_KNOWN = 32768
STATE_2ND_CODE_LOCK = 65536

#: Per constellation: (code-lock bits, any one needed), (time bits, any one needed),
#: period of ``ReceivedSvTimeNanos`` in ns.  Following the ``getReceivedSvTimeNanos``
#: documentation, lesser states leave the received time ambiguous: GPS/QZSS bit
#: sync 20 ms, subframe sync 6 s; BeiDou D2 (GEO) bit sync 2 ms and D2 subframe
#: sync 0.6 s, D1 subframe sync 6 s; Galileo E1C 2nd code lock 100 ms, E1B page
#: sync 2 s; GLONASS string sync 2 s; SBAS sync 1 s.  Only STATE_TOW_DECODED (8) /
#: STATE_TOW_KNOWN (16384) -- or, for GLONASS, STATE_GLO_TOD_DECODED (128) /
#: STATE_GLO_TOD_KNOWN (32768) -- give the full week (day) and so a pseudorange.
#: Galileo E1 reports STATE_GAL_E1BC_CODE_LOCK (1024) rather than STATE_CODE_LOCK.
STATE_REQUIREMENTS = {
    "G": (STATE_CODE_LOCK, STATE_TOW_DECODED | STATE_TOW_KNOWN, _WEEK_NS),
    "J": (STATE_CODE_LOCK, STATE_TOW_DECODED | STATE_TOW_KNOWN, _WEEK_NS),
    "S": (STATE_CODE_LOCK, STATE_TOW_DECODED | STATE_TOW_KNOWN, _WEEK_NS),
    "I": (STATE_CODE_LOCK, STATE_TOW_DECODED | STATE_TOW_KNOWN, _WEEK_NS),
    "C": (STATE_CODE_LOCK, STATE_TOW_DECODED | STATE_TOW_KNOWN, _WEEK_NS),
    "E": (STATE_CODE_LOCK | STATE_GAL_E1BC_CODE_LOCK, STATE_TOW_DECODED | STATE_TOW_KNOWN, _WEEK_NS),
    "R": (STATE_CODE_LOCK, STATE_GLO_TOD_DECODED | STATE_GLO_TOD_KNOWN, _DAY_NS),
}

#: Rejection reasons, in the order they are tested; a row is reported under the
#: first one it fails (``count``) and counted by every one it fails (``n_failing``).
FILTER_REASONS = (
    "unknown constellation",
    "missing Svid",
    "missing TimeNanos",
    "missing FullBiasNanos",
    "missing BiasNanos",
    "missing TimeOffsetNanos",
    "missing State",
    "missing ReceivedSvTimeNanos",
    "integer field not exact (float notation or out of int64 range)",
    "implausible GPS time (FullBiasNanos)",
    "BiasUncertaintyNanos too large",
    "TimeOffsetNanos too large",
    "state: no code lock",
    "state: time of week/day not known",
    "state: millisecond ambiguity",
    "ReceivedSvTimeUncertaintyNanos too large",
    "implausible pseudorange",
    "C/N0 below the floor",
    "multipath indicator set",
)

# Columns whose values exceed 2**53 ns: parsed from text to int64 exactly.
_BIG_INT = ("TimeNanos", "FullBiasNanos", "ReceivedSvTimeNanos")
# Raw columns every GnssLogger version writes and no row can do without: a header that
# lacks one is corrupt (a missing Cn0DbHz would give every row an unknown C/N0).
_RAW_REQUIRED = ("TimeNanos", "FullBiasNanos", "Svid", "ConstellationType", "State",
                 "ReceivedSvTimeNanos", "Cn0DbHz")
_STRING_COLS = {"CodeType", "Provider", "SolutionType"}
# GPS time plausibility: 1990-01-01 .. 2100-01-01, seconds since 1980-01-06.
_GPS_TIME_MIN_NS = 315_532_800 * 1_000_000_000
_GPS_TIME_MAX_NS = 3_786_912_000 * 1_000_000_000
_FLT_MAX_SENTINEL = 1e38  # GnssLogger writes FLT_MAX for "unknown" uncertainties

_RAW_RENAME = {
    "utcTimeMillis": "utc_time_ms",
    "ElapsedRealtimeMillis": "elapsed_realtime_ms",
    "TimeNanos": "time_nanos",
    "LeapSecond": "leap_s",
    "TimeUncertaintyNanos": "time_sigma_ns",
    "FullBiasNanos": "full_bias_ns",
    "BiasNanos": "bias_ns",
    "BiasUncertaintyNanos": "bias_sigma_ns",
    "DriftNanosPerSecond": "drift_nsps",
    "DriftUncertaintyNanosPerSecond": "drift_sigma_nsps",
    "HardwareClockDiscontinuityCount": "hw_clock_discontinuity",
    "TimeOffsetNanos": "time_offset_ns",
    "State": "state",
    "ReceivedSvTimeNanos": "received_sv_time_ns",
    "ReceivedSvTimeUncertaintyNanos": "received_sv_time_sigma_ns",
    "Cn0DbHz": "cn0_dbhz",
    "PseudorangeRateMetersPerSecond": "prr_mps",
    "PseudorangeRateUncertaintyMetersPerSecond": "prr_sigma_mps",
    "AccumulatedDeltaRangeState": "adr_state",
    "AccumulatedDeltaRangeMeters": "adr_m",
    "AccumulatedDeltaRangeUncertaintyMeters": "adr_sigma_m",
    "CarrierFrequencyHz": "carrier_hz",
    "CarrierCycles": "carrier_cycles",
    "CarrierPhase": "carrier_phase",
    "CarrierPhaseUncertainty": "carrier_phase_sigma",
    "MultipathIndicator": "multipath",
    "SnrInDb": "snr_db",
    "AgcDb": "agc_db",
    "BasebandCn0DbHz": "baseband_cn0_dbhz",
    "FullInterSignalBiasNanos": "full_isb_ns",
    "FullInterSignalBiasUncertaintyNanos": "full_isb_sigma_ns",
    "SatelliteInterSignalBiasNanos": "sat_isb_ns",
    "SatelliteInterSignalBiasUncertaintyNanos": "sat_isb_sigma_ns",
    "CodeType": "code_type",
    "ChipsetElapsedRealtimeNanos": "chipset_elapsed_realtime_ns",
}
_INT_OUT = {"utc_time_ms", "elapsed_realtime_ms", "state", "adr_state", "multipath",
            "hw_clock_discontinuity", "chipset_elapsed_realtime_ns"}

_FIX_RENAME = {
    "provider": "provider",
    "latitudedegrees": "lat_deg", "latitude": "lat_deg",
    "longitudedegrees": "lon_deg", "longitude": "lon_deg",
    "altitudemeters": "alt_m", "altitude": "alt_m",
    "speedmps": "speed_mps", "speed": "speed_mps",
    "accuracymeters": "accuracy_m", "accuracy": "accuracy_m",
    "bearingdegrees": "bearing_deg", "bearing": "bearing_deg",
    "unixtimemillis": "utc_time_ms", "(utc)timeinms": "utc_time_ms",
    "speedaccuracymps": "speed_accuracy_mps",
    "bearingaccuracydegrees": "bearing_accuracy_deg",
    "elapsedrealtimenanos": "elapsed_realtime_ns",
    "verticalaccuracymeters": "vertical_accuracy_m",
    "mocklocation": "mock_location",
    "numberofusedsignals": "n_used_signals",
    "verticalspeedaccuracymps": "vertical_speed_accuracy_mps",
    "solutiontype": "solution_type",
}
_STATUS_RENAME = {
    "UnixTimeMillis": "utc_time_ms",
    "SignalCount": "signal_count",
    "SignalIndex": "signal_index",
    "Svid": "svid",
    "CarrierFrequencyHz": "carrier_hz",
    "Cn0DbHz": "cn0_dbhz",
    "AzimuthDegrees": "az_deg",
    "ElevationDegrees": "el_deg",
    "UsedInFix": "used_in_fix",
    "HasAlmanacData": "has_almanac",
    "HasEphemerisData": "has_ephemeris",
    "BasebandCn0DbHz": "baseband_cn0_dbhz",
}
_INT_RE = re.compile(r"[+-]?\d+\Z")
_KEYVAL_RE = re.compile(
    r"(Version|Platform|Manufacturer|Model):\s*(.*?)(?=(?:Version|Platform|Manufacturer|Model):|$)")


@dataclass(frozen=True)
class AndroidLog:
    """Contents of a GnssLogger raw log.

    Attributes
    ----------
    raw : pandas.DataFrame
        One row per epoch x satellite x signal (see :func:`read_android`).
    fix : pandas.DataFrame
        The phone's own positions, one row per ``Fix`` record (empty if none).
    status : pandas.DataFrame
        ``Status`` records: per-signal azimuth, elevation, C/N0, used-in-fix.
    filter_report : pandas.DataFrame
        Columns ``reason``, ``count`` (rows rejected for that reason first),
        ``n_failing`` (rows failing that test at all): first
        ``"malformed line (skipped)"``, then one row per :data:`FILTER_REASONS`
        entry.
    header_version : str or None
        The logger version from the ``# Version:`` line (``"v3.0.6.4"``,
        ``"1.4.0.0"``), None when absent or "Not Available".
    source : str
        The file read.
    record_counts : dict
        Number of data lines per record type (``Raw``, ``Fix``, ``UncalAccel``...),
        including the types that are not parsed.
    header : dict
        ``platform``, ``manufacturer``, ``model`` from the version line (when given).
    bad_lines : list of (int, str)
        Lines left out with ``on_bad_lines="skip"``: (line number, reason).
    drop_report : dict
        Rows and epochs each filter removed, per constellation
        (:func:`gisvis.gnss.filters.stage_report`).
    """

    raw: pd.DataFrame
    fix: pd.DataFrame
    status: pd.DataFrame
    filter_report: pd.DataFrame
    header_version: str | None
    source: str
    record_counts: dict = field(default_factory=dict)
    header: dict = field(default_factory=dict)
    bad_lines: list = field(default_factory=list)
    drop_report: dict = field(default_factory=dict)


def read_android(
    path,
    *,
    keep_invalid=False,
    max_sv_time_sigma_ns=500.0,
    max_bias_sigma_ns=1e7,
    max_time_offset_ns=1e9,
    min_pseudorange_m=1.0e7,
    max_pseudorange_m=4.5e7,
    min_cn0_dbhz=0.0,
    drop_multipath=False,
    check_state=True,
    on_bad_lines="error",
):
    """Read an Android GnssLogger raw log (any header version).

    Parameters
    ----------
    path : str or os.PathLike
        GnssLogger ``.txt`` log (or a GSDC ``gnss_log.txt``), plain or
        gzip-compressed (``gnss_log.txt.gz``; recognised by content).
    keep_invalid : bool, default False
        False: ``raw`` holds only the rows that pass every check.  True: ``raw``
        holds every ``Raw`` record with a ``valid`` bool column and a
        ``reject_reason`` column ("" when valid); pseudoranges are computed wherever
        the inputs allow (NaN otherwise).
    max_sv_time_sigma_ns : float, default 500
        Rows with ``ReceivedSvTimeUncertaintyNanos`` above this are rejected
        (500 ns = 150 m; Google's ``MAXTOWUNCNS``).
    max_bias_sigma_ns : float, default 1e7
        Rows with ``BiasUncertaintyNanos`` above this are rejected (Google's
        "fine time" filter, 10 ms; see :mod:`gisvis.gnss.filters` for why not 40 ns).
    max_time_offset_ns : float, default 1e9
        Rows with ``|TimeOffsetNanos|`` above this are rejected.
    min_pseudorange_m, max_pseudorange_m : float, default 1e7, 4.5e7
        Plausible pseudoranges; 4.5e7 m leaves room for BeiDou GEO/IGSO at the
        horizon (~4.2e7 m).
    min_cn0_dbhz : float, default 0
        Rows with a C/N0 below this are rejected (0: no floor, as Google's tools).
    drop_multipath : bool, default False
        Reject rows whose ``MultipathIndicator`` is 1 (multipath detected).
    check_state : bool, default True
        Reject rows whose ``State`` lacks code lock or the full time of week/day,
        or flags a millisecond ambiguity (:data:`STATE_REQUIREMENTS`).  False keeps
        them: their pseudoranges may be off by the ambiguity (the pseudorange range
        check still applies).
    on_bad_lines : {"error", "skip"}, default "error"
        What to do with a truncated line or a non-numeric field: raise
        InputFormatError (nothing is returned), or leave the line out, list it in
        :attr:`AndroidLog.bad_lines` and count skipped ``Raw`` lines in
        ``filter_report`` under ``"malformed line (skipped)"``.

    Returns
    -------
    AndroidLog
        ``raw`` columns: ``epoch`` (0, 1, ... in file order), ``line`` (line number
        in the file), ``gps_time_ns`` (int64) and ``gps_time_frac_ns`` (float, in
        [-0.5, 0.5]) with ``gps_time_ns + gps_time_frac_ns = TimeNanos -
        (FullBiasNanos + BiasNanos)`` (receiver epoch, GPS time, ns since
        1980-01-06), ``utc_time_ms`` or ``elapsed_realtime_ms`` (whichever the
        header has), ``sv``, ``constellation``, ``svid``, ``signal``,
        ``glo_channel``, ``carrier_hz``, ``pseudorange_m``, ``pseudorange_sigma_m``
        (``ReceivedSvTimeUncertaintyNanos * c``), ``prr_mps``, ``prr_sigma_mps``,
        ``cn0_dbhz``, ``state``, ``multipath``, ``time_offset_ns``,
        ``received_sv_time_ns`` (int64), then every other header column renamed with
        units (``full_bias_ns`` int64, ``bias_ns``, ``adr_m``, ``agc_db``...).
        FLT_MAX "unknown" uncertainties become NaN.

    Raises
    ------
    InputNotFoundError
        If ``path`` is not a file.
    EmptyInputError
        If the log holds no ``Raw`` record.
    InputFormatError
        For a ``Raw`` line without a ``# Raw,`` header, a line with a different
        number of fields than its header, or a field that is not a number; the
        message names the file and line.
    ParameterError
        For non-positive thresholds.
    """
    one_of("on_bad_lines", on_bad_lines, ("error", "skip"))
    for name, v in (("max_sv_time_sigma_ns", max_sv_time_sigma_ns),
                    ("max_bias_sigma_ns", max_bias_sigma_ns), ("max_time_offset_ns", max_time_offset_ns)):
        _threshold(name, v)
    lo = finite("min_pseudorange_m", min_pseudorange_m)
    hi = _threshold("max_pseudorange_m", max_pseudorange_m)
    if not 0 <= lo < hi:
        raise ParameterError(f"min_pseudorange_m and max_pseudorange_m must satisfy 0 <= min < max, "
                             f"got {min_pseudorange_m}, {max_pseudorange_m}")
    min_cn0_dbhz = finite("min_cn0_dbhz", min_cn0_dbhz)
    path = Path(path)
    lines = _Lines(read_bytes(path, what="GnssLogger log"), path)
    headers, version, hdr_info = _parse_header(lines.header_lines())

    rows, counts = lines.classify(("Raw", "Fix", "Status"))
    if not len(rows["Raw"]):
        raise EmptyInputError(f"{path}: no 'Raw' records (not a GnssLogger raw log?)")
    for tag in rows:
        if len(rows[tag]) and tag not in headers:
            raise InputFormatError(
                f"{path}:{rows[tag][0] + 1}: '{tag}' record but no '# {tag},' header line"
            )

    bad = []
    kw = {"on_bad_lines": on_bad_lines, "bad": bad}
    raw_df = _read_records(path, lines, rows["Raw"], headers["Raw"], big_int=_BIG_INT,
                           required=_RAW_REQUIRED, **kw)
    if raw_df.empty:
        raise EmptyInputError(f"{path}: no readable 'Raw' records")
    raw = _raw_table(
        raw_df, keep_invalid=keep_invalid, max_sv_time_sigma_ns=max_sv_time_sigma_ns,
        max_bias_sigma_ns=max_bias_sigma_ns, max_time_offset_ns=max_time_offset_ns,
        range_limits_m=(lo, hi), min_cn0_dbhz=min_cn0_dbhz, drop_multipath=bool(drop_multipath),
        check_state=bool(check_state),
    )
    report = raw.attrs.pop("filter_report")
    values = {"max_sv_time_sigma_ns": max_sv_time_sigma_ns, "max_bias_sigma_ns": max_bias_sigma_ns,
              "max_time_offset_ns": max_time_offset_ns, "min_pseudorange_m": lo,
              "max_pseudorange_m": hi, "min_cn0_dbhz": min_cn0_dbhz,
              "drop_multipath": bool(drop_multipath), "check_state": bool(check_state),
              "on_bad_lines": on_bad_lines}
    first, ep, const = raw.attrs.pop("first_failing")
    drops = stage_report(first, FILTER_REASONS, ep, const, values=values,
                         bad_lines=raw_df.attrs["n_bad"])
    skipped = pd.DataFrame({"reason": ["malformed line (skipped)"],
                            "count": [raw_df.attrs["n_bad"]], "n_failing": [raw_df.attrs["n_bad"]]})
    report = pd.concat([skipped, report], ignore_index=True)
    fix = _fix_table(_read_records(path, lines, rows["Fix"], headers["Fix"], **kw)) \
        if len(rows["Fix"]) else pd.DataFrame()
    status = _status_table(_read_records(path, lines, rows["Status"], headers["Status"], **kw)) \
        if len(rows["Status"]) else pd.DataFrame()
    return AndroidLog(
        raw=raw, fix=fix, status=status, filter_report=report, header_version=version,
        source=str(path), record_counts=dict(counts), header=hdr_info, bad_lines=bad,
        drop_report=drops,
    )


def _threshold(name, v):
    """A filter's upper limit: a number > 0; ``inf`` turns the filter off."""
    f = float("inf") if isinstance(v, (int, float)) and v == float("inf") else None
    if f is None:
        f = finite(name, v, positive=True)
    return f


# ---------------------------------------------------------------------------
# parsing
# ---------------------------------------------------------------------------

class _Lines:
    """The lines of a file as bytes, for fast record selection (no full decode)."""

    def __init__(self, data, path):
        self.path = path
        if data.startswith(b"\xef\xbb\xbf"):  # a byte-order mark from an editor
            data = data[3:]
        self.lines = data.split(b"\n")

    def __len__(self):
        return len(self.lines)

    def text(self, i):
        return self.lines[i].decode("utf-8", "replace").rstrip("\r")

    def classify(self, tags):
        """Line indices per record tag in ``tags`` and a Counter of every data tag."""
        ls = self.lines
        # Raw lines dominate: two C-speed comprehensions, then a loop over the rest.
        raw = [i for i, ln in enumerate(ls) if ln.startswith(b"Raw,")]
        rest = [i for i, ln in enumerate(ls) if not ln.startswith(b"Raw,")]
        rows = {t: [] for t in tags}
        rows["Raw"] = raw
        counts = Counter({"Raw": len(raw)} if raw else {})
        for i in rest:
            ln = ls[i]
            if ln[:1] == b"#":
                continue
            tag = ln.partition(b",")[0].strip().decode("utf-8", "replace")
            if tag:
                counts[tag] += 1
                if tag in rows:
                    rows[tag].append(i)
        return {t: np.asarray(v, dtype=np.int64) for t, v in rows.items()}, counts

    def header_lines(self):
        """The leading block of '#' and blank lines, decoded."""
        out = []
        for i in range(len(self.lines)):
            t = self.text(i)
            if t.strip() and not t.startswith("#"):
                break
            out.append(t)
        return out

    def n_fields(self, idx):
        sel = [self.lines[i] for i in idx]
        return np.fromiter(map(bytes.count, sel, repeat(b",", len(sel))), dtype=np.int64,
                           count=len(sel)) + 1

    def join(self, idx):
        ls = self.lines
        return b"\n".join([ls[i] for i in idx])


def _parse_header(lines):
    """Column names per record type and the version line, from ``#`` lines."""
    headers = {}
    version, info = None, {}
    for ln in lines:
        if not ln.startswith("#"):
            if ln.strip():
                break  # headers precede data; later '#' lines are ignored
            continue
        body = ln[1:].strip()
        if body.startswith("Version:"):
            for key, val in _KEYVAL_RE.findall(body):
                val = val.strip().rstrip(",").strip()
                if key == "Version":
                    m = re.match(r"v?\d[\d.]*", val)
                    version = m.group(0) if m else None
                elif val and val.lower() != "null":
                    info[key.lower()] = val
            continue
        tag, sep, rest = body.partition(",")
        tag = tag.strip()
        if sep and tag and rest.strip() and tag not in headers:
            names = [tag] + [n.strip() for n in rest.split(",")]
            headers[tag] = _dedupe(names)
    return headers, version, info


def _dedupe(names):
    seen, out = Counter(), []
    for n in names:
        out.append(n if not seen[n] else f"{n}__{seen[n]}")
        seen[n] += 1
    return out


def _read_records(path, lines, idx, names, big_int=(), on_bad_lines="error", bad=None,
                  required=()):
    """Parse the lines ``lines[idx]`` of one record type with the header's names.

    Numeric columns are float64, ``big_int`` columns stay exact (object of str,
    converted by :func:`_exact_int`).  A line with the wrong number of fields or a
    non-numeric field raises InputFormatError naming the line, or, with
    ``on_bad_lines="skip"``, is left out and listed in ``bad`` as (line, message).
    """
    missing = [n for n in required if n not in names]
    if missing:
        raise InputFormatError(f"{path}: the '# {names[0]},' header has no column "
                               f"{', '.join(missing)} (corrupt header)")
    idx = np.asarray(idx, dtype=np.int64)
    n_fields = lines.n_fields(idx)
    wrong = np.flatnonzero(n_fields != len(names))
    msgs = {
        int(k): f"{path}:{idx[k] + 1}: {lines.text(idx[k]).partition(',')[0]} line has "
                f"{n_fields[k]} fields, header has {len(names)} (truncated or corrupt line)"
        for k in wrong[: (1 if on_bad_lines == "error" else None)]
    }
    if msgs and on_bad_lines == "error":
        raise InputFormatError(next(iter(msgs.values())))
    dtype = {n: ("float64" if n not in _STRING_COLS else object) for n in names[1:]}
    dtype[names[0]] = object
    big = [n for n in big_int if n in dtype]
    # Big integers are read as text: the C parser's int64 silently goes through
    # float64 for a whole column as soon as one cell is in float notation.
    slow = dict(dtype, **{n: object for n in big})
    kw = {"header": None, "names": names, "engine": "c", "usecols": names[1:],
          "keep_default_na": False, "na_values": [""], "encoding": "utf-8"}
    while True:
        keep = np.ones(idx.size, bool)
        keep[list(msgs)] = False
        kidx = idx[keep]
        if not kidx.size:
            df = pd.DataFrame({n: pd.Series(dtype=slow[n]) for n in names[1:]})
            break
        data = lines.join(kidx)
        undecodable = _undecodable(path, lines, kidx, data)
        if undecodable:
            if on_bad_lines == "error":
                raise InputFormatError(undecodable[0][1])
            pos = np.searchsorted(idx, [k for k, _ in undecodable])
            msgs.update({int(p): m for p, (_, m) in zip(pos, undecodable)})
            continue
        try:
            df = pd.read_csv(io.BytesIO(data), dtype=slow, **kw)
        except UnicodeDecodeError as e:  # pragma: no cover - _undecodable found them first
            raise InputFormatError(f"{path}: not a text GnssLogger log ({e})") from None
        except (ValueError, OverflowError):
            found = _bad_fields(path, data, names, kidx, set(_STRING_COLS) | set(big))
            if not found:  # pragma: no cover - defensive
                raise InputFormatError(f"{path}: unparsable records") from None
            if on_bad_lines == "error":
                raise InputFormatError(found[0][1]) from None
            pos = np.searchsorted(idx, [k for k, _ in found])
            msgs.update({int(p): m for p, (_, m) in zip(pos, found)})
            continue
        for n in big:
            try:  # exact: Python int() per digit string
                df[n] = df[n].to_numpy(dtype=object).astype(np.int64)
            except (ValueError, TypeError, OverflowError):
                pass  # gaps / float notation / junk: sorted out below and in _exact_int
        garbage = [(k, m) for n in big if df[n].dtype == object
                   for k, m in _garbage_ints(df[n], n, kidx, path)]
        garbage += _infinite_fields(path, df, kidx)
        if not garbage:
            break
        if on_bad_lines == "error":
            raise InputFormatError(min(garbage)[1])
        pos = np.searchsorted(idx, [k for k, _ in garbage])
        msgs.update({int(p): m for p, (_, m) in zip(pos, garbage)})
    if bad is not None:
        bad.extend((int(idx[k]) + 1, m) for k, m in sorted(msgs.items()))
    df.attrs["line"] = kidx + 1
    df.attrs["path"] = str(path)
    df.attrs["n_bad"] = len(msgs)
    return df


def _undecodable(path, lines, idx, data):
    """(line index, message) for every line of ``lines[idx]`` that the CSV parser would not
    see as one line of UTF-8 text: invalid UTF-8, or a quote, NUL or lone carriage return
    (which would merge or split rows and misalign every later line number)."""
    try:
        data.decode("utf-8")
        text = True
    except UnicodeDecodeError:
        text = False
    if text and b'"' not in data and b"\x00" not in data and \
            b"\r" not in data.replace(b"\r\n", b"\n").rstrip(b"\r"):
        return []
    out = []
    for k in idx:
        ln = lines.lines[k]
        body = ln[:-1] if ln.endswith(b"\r") else ln
        try:
            ln.decode("utf-8")
        except UnicodeDecodeError as e:
            out.append((int(k), f"{path}:{k + 1}: byte {ln[e.start:e.start + 1]!r} "
                                f"at column {e.start + 1} is not UTF-8 text (corrupt line)"))
            continue
        for ch, what in ((b'"', "a quote"), (b"\x00", "a NUL byte"), (b"\r", "a carriage return")):
            if ch in body:
                out.append((int(k), f"{path}:{k + 1}: {what} at column {body.index(ch) + 1} "
                                    "(corrupt line)"))
                break
    return out


# Values a GnssLogger field can hold at all (a field outside is corrupt, not a weak
# signal: the filters judge plausible values, these only the possible ones).
_FIELD_RANGES = {
    "Svid": (0, 1000), "Cn0DbHz": (0, 100),
    "BasebandCn0DbHz": (0, 100), "MultipathIndicator": (0, 2), "State": (0, 2**31),
    "AccumulatedDeltaRangeState": (0, 2**31), "HardwareClockDiscontinuityCount": (0, 2**31),
    "LeapSecond": (0, 100), "CarrierFrequencyHz": (0, 1e10),
}


def _infinite_fields(path, df, idx):
    """(line index, message) for every inf cell (``inf``, ``1e309``) of the float columns,
    and every cell outside the values its field can hold (:data:`_FIELD_RANGES`).

    No GnssLogger field is infinite (unknown values are empty or FLT_MAX), so an
    infinite one is corrupt; it would also overflow every integer conversion.
    """
    found = {}
    for n in df.columns:
        if df[n].dtype != np.float64:
            continue
        v = df[n].to_numpy()
        for k in np.flatnonzero(np.isinf(v)):
            found.setdefault(int(idx[k]), f"{path}:{idx[k] + 1}: field {n}={v[k]!r} is not a finite "
                                           "number")
        lo, hi = _FIELD_RANGES.get(n, (-np.inf, np.inf))
        with np.errstate(invalid="ignore"):
            out = np.isfinite(v) & ((v < lo) | (v > hi))
        for k in np.flatnonzero(out):
            found.setdefault(int(idx[k]), f"{path}:{idx[k] + 1}: field {n}={v[k]:g} is outside "
                                           f"[{lo:g}, {hi:g}] (corrupt line)")
    return sorted(found.items())


def _bad_fields(path, buf, names, idx, skip):
    """(line index, message) for every non-numeric cell of the numeric columns."""
    df = pd.read_csv(io.BytesIO(buf), header=None, names=names, dtype=object,
                     keep_default_na=False, na_values=[""], encoding="utf-8",
                     encoding_errors="replace")
    found = {}
    for n in names[1:]:
        if n in skip:
            continue
        col = df[n]
        num = pd.to_numeric(col, errors="coerce")
        for k in np.flatnonzero(num.isna().to_numpy() & col.notna().to_numpy()):
            found.setdefault(int(idx[k]), f"{path}:{idx[k] + 1}: field {n}={col.iloc[k]!r} "
                                          "is not a number")
    return sorted(found.items())


def _garbage_ints(col, name, idx, path):
    """(line index, message) for cells of an exact-integer column that are not numbers."""
    arr = col.to_numpy(dtype=object)
    try:
        arr.astype(np.int64)
        return []
    except (ValueError, TypeError, OverflowError):
        pass
    out = []
    for k, v in enumerate(arr):
        if isinstance(v, str) and not _INT_RE.match(v.strip()):
            try:
                float(v)
            except ValueError:
                out.append((int(idx[k]), f"{path}:{idx[k] + 1}: field {name}={v!r} is not a number"))
    return out


def _exact_int(col, name, lines, path):
    """Object column of digit strings -> (int64 values, missing, inexact) exactly.

    Values written in float notation (``-1.38343575091027E+018``: a spreadsheet
    round trip) or outside int64 cannot give a nanosecond-exact time; they are
    flagged ``inexact`` (value 0) for the filter, never silently rounded.
    """
    n = len(col)
    if col.dtype == np.int64:
        return col.to_numpy(), np.zeros(n, bool), np.zeros(n, bool)
    arr = col.to_numpy(dtype=object)
    try:
        return arr.astype(np.int64), np.zeros(n, bool), np.zeros(n, bool)
    except (ValueError, TypeError, OverflowError):
        pass
    vals = np.zeros(n, np.int64)
    missing = np.zeros(n, bool)
    inexact = np.zeros(n, bool)
    for k, v in enumerate(arr):
        if not isinstance(v, str):
            missing[k] = True
            continue
        s = v.strip()
        if _INT_RE.match(s):
            iv = int(s)
            if -(2**63) <= iv < 2**63:
                vals[k] = iv
            else:
                inexact[k] = True
            continue
        try:
            float(s)
        except ValueError:
            raise InputFormatError(f"{path}:{lines[k]}: field {name}={v!r} is not a number") from None
        inexact[k] = True
    return vals, missing, inexact


# ---------------------------------------------------------------------------
# Raw -> pseudoranges
# ---------------------------------------------------------------------------

def _leap_ns(gps_int_ns, leap_col):
    """GPST - UTC per row: the LeapSecond column where given, else the leap table."""
    from gisvis.gnss.timesys import gps_to_utc_s

    gps_s = gps_int_ns.astype(np.float64) * 1e-9
    table = np.rint(gps_s - gps_to_utc_s(gps_s))
    leap = np.where(np.isfinite(leap_col), leap_col, table)
    return np.rint(leap).astype(np.int64) * 1_000_000_000


def _raw_table(df, *, keep_invalid, max_sv_time_sigma_ns, max_bias_sigma_ns,
               max_time_offset_ns, range_limits_m, min_cn0_dbhz=0.0, drop_multipath=False,
               check_state=True):
    path, lines = df.attrs["path"], df.attrs["line"]
    n = len(df)
    nan = np.full(n, np.nan)

    def fcol(name):
        return df[name].to_numpy(dtype=np.float64) if name in df else nan

    ints = {}
    for name in _BIG_INT:
        if name not in df:
            raise InputFormatError(f"{path}: '# Raw,' header lacks the {name} column")
        ints[name] = _exact_int(df[name], name, lines, path)
    tn, tn_miss, tn_bad = ints["TimeNanos"]
    fb, fb_miss, fb_bad = ints["FullBiasNanos"]
    rsv, rsv_miss, rsv_bad = ints["ReceivedSvTimeNanos"]

    ctype = fcol("ConstellationType")
    const = constellation_letter(ctype)
    svid_f = fcol("Svid")
    state_f = fcol("State")
    bias = fcol("BiasNanos")
    bias_sigma = fcol("BiasUncertaintyNanos")
    toff = fcol("TimeOffsetNanos")
    sv_sigma = fcol("ReceivedSvTimeUncertaintyNanos")
    carrier = fcol("CarrierFrequencyHz")
    cn0 = fcol("Cn0DbHz")
    mp = fcol("MultipathIndicator")
    state = np.where(np.isfinite(state_f), state_f, 0).astype(np.int64)

    # Exact receiver time: int64 for the ~1.4e18 ns parts, float for sub-ns parts.
    rx_int = tn - fb
    bias0 = np.where(np.isfinite(bias), bias, 0.0)
    toff0 = np.where(np.isfinite(toff) & (np.abs(toff) <= max_time_offset_ns), toff, 0.0)
    bias_round = np.rint(bias0).astype(np.int64)
    gps_time_ns = rx_int - bias_round
    gps_frac = bias_round - bias0

    offset = np.zeros(n, np.int64)
    period = np.full(n, _WEEK_NS, np.int64)
    offset[const == "C"] = -14 * 1_000_000_000
    glo = const == "R"
    if glo.any():
        leap = _leap_ns(rx_int[glo], fcol("LeapSecond")[glo])
        offset[glo] = 3 * 3600 * 1_000_000_000 - leap
        period[glo] = _DAY_NS
    t_rx_mod = np.mod(rx_int + offset, period)
    half = period // 2
    d_int = np.mod(t_rx_mod - rsv + half, period) - half
    d_ns = d_int.astype(np.float64) + (toff0 - bias0)
    pr = d_ns * (C_MPS * 1e-9)

    # Checks, in FILTER_REASONS order.
    need_lock = np.zeros(n, np.int64)
    need_time = np.zeros(n, np.int64)
    for letter, (lock_bits, time_bits, _) in STATE_REQUIREMENTS.items():
        m = const == letter
        need_lock[m] = lock_bits
        need_time[m] = time_bits
    known = const != ""
    checks = [
        ~known,
        ~np.isfinite(svid_f),
        tn_miss,
        fb_miss,
        ~np.isfinite(bias),
        ~np.isfinite(toff),
        ~np.isfinite(state_f),
        rsv_miss,
        tn_bad | fb_bad | rsv_bad,
        (gps_time_ns < _GPS_TIME_MIN_NS) | (gps_time_ns > _GPS_TIME_MAX_NS),
        ~(bias_sigma <= max_bias_sigma_ns),
        ~(np.abs(toff) <= max_time_offset_ns),
        check_state & known & ((state & need_lock) == 0),
        check_state & known & ((state & need_time) == 0),
        check_state & ((state & STATE_MSEC_AMBIGUOUS) != 0),
        ~(sv_sigma <= max_sv_time_sigma_ns),
        ~((pr >= range_limits_m[0]) & (pr <= range_limits_m[1])),
        ~(cn0 >= min_cn0_dbhz) if min_cn0_dbhz > 0 else np.zeros(n, bool),
        (mp == 1) if drop_multipath else np.zeros(n, bool),
    ]
    fails = np.vstack(checks)
    any_fail = fails.any(axis=0)
    first = np.where(any_fail, np.argmax(fails, axis=0), -1)
    report = pd.DataFrame({
        "reason": list(FILTER_REASONS),
        "count": np.bincount(first[first >= 0], minlength=len(FILTER_REASONS)).astype(np.int64),
        "n_failing": fails.sum(axis=1).astype(np.int64),
    })
    # Inputs missing or inexact: no pseudorange can be formed.
    no_pr = (~known) | fails[2:9].any(axis=0)
    pr[no_pr] = np.nan

    epoch_key = pd.Series(tn).ne(pd.Series(tn).shift()).to_numpy()
    epoch = np.cumsum(epoch_key) - 1
    svid = np.where(np.isfinite(svid_f), svid_f, -1).astype(np.int64)
    signal, glo_k = signal_from_carrier(const, carrier)

    out = {
        "epoch": epoch,
        "line": lines,
        "gps_time_ns": gps_time_ns,
        "gps_time_frac_ns": gps_frac,
    }
    for name in ("utcTimeMillis", "ElapsedRealtimeMillis"):
        if name in df:
            out[_RAW_RENAME[name]] = _as_int(df[name].to_numpy(dtype=np.float64))
    out.update({
        "sv": sv_names(const, svid),
        "constellation": const.astype(object),
        "svid": svid,
        "signal": signal,
        "glo_channel": glo_k,
        "carrier_hz": carrier,
        "pseudorange_m": pr,
        "pseudorange_sigma_m": sv_sigma * (C_MPS * 1e-9),
        "prr_mps": fcol("PseudorangeRateMetersPerSecond"),
        "prr_sigma_mps": fcol("PseudorangeRateUncertaintyMetersPerSecond"),
        "cn0_dbhz": fcol("Cn0DbHz"),
        "state": state,
        "multipath": _as_int(fcol("MultipathIndicator")),
        "time_offset_ns": toff,
        "received_sv_time_ns": rsv,
        "received_sv_time_sigma_ns": sv_sigma,
        "time_nanos": tn,
        "full_bias_ns": fb,
    })
    done = {"utcTimeMillis", "ElapsedRealtimeMillis", "Svid", "ConstellationType", "State",
            "TimeNanos", "FullBiasNanos", "ReceivedSvTimeNanos", "TimeOffsetNanos",
            "ReceivedSvTimeUncertaintyNanos", "CarrierFrequencyHz", "Cn0DbHz",
            "PseudorangeRateMetersPerSecond", "PseudorangeRateUncertaintyMetersPerSecond",
            "MultipathIndicator"}
    for name in df.columns:
        if name in done:
            continue
        new = _RAW_RENAME.get(name, name)
        col = df[name]
        if col.dtype == object:
            out[new] = col.to_numpy()
            continue
        v = col.to_numpy(dtype=np.float64)
        if new in _INT_OUT:
            out[new] = _as_int(v)
        else:
            if new.endswith("_sigma_m") or new.endswith("_sigma"):
                v = np.where(v > _FLT_MAX_SENTINEL, np.nan, v)
            out[new] = v
    if keep_invalid:
        out["valid"] = ~any_fail
        reasons = np.array([""] + list(FILTER_REASONS), dtype=object)
        out["reject_reason"] = reasons[first + 1]
    elif any_fail.any():
        ok = ~any_fail  # select per column before building the frame: one copy only
        out = {k: v[ok] for k, v in out.items()}
    raw = pd.DataFrame(out, copy=False)
    raw.attrs["filter_report"] = report
    raw.attrs["first_failing"] = (first, epoch, const)
    return raw


_INT64_LIMIT = 2.0**63


def _as_int(v):
    """float column -> int64 when complete, nullable Int64 when integral with gaps.

    Never raises: a column with an inf, a value beyond int64 (``1e300``) or a fraction
    stays float64 (the readers refuse inf fields before this; huge values are left for
    the filters to judge instead of wrapping around silently).
    """
    v = np.asarray(v, dtype=np.float64)
    finite = np.isfinite(v)
    if np.isinf(v).any() or np.any(np.abs(v[finite]) >= _INT64_LIMIT):
        return v
    if finite.all():
        return v.astype(np.int64)
    if np.all(v[finite] == np.rint(v[finite])):
        return pd.array(v, dtype="Int64")
    return v


def _fix_table(df):
    out = {}
    for name in df.columns:
        new = _FIX_RENAME.get(name.lower(), name)
        col = df[name]
        if new == "utc_time_ms" or new == "elapsed_realtime_ns" or new == "n_used_signals":
            out[new] = _as_int(col.to_numpy(dtype=np.float64))
        elif new == "mock_location":
            out[new] = col.to_numpy(dtype=np.float64) == 1
        else:
            out[new] = col.to_numpy()
    fix = pd.DataFrame(out)
    fix.insert(0, "line", df.attrs["line"])
    return fix


def _status_table(df):
    const = constellation_letter(df["ConstellationType"].to_numpy(dtype=np.float64)) \
        if "ConstellationType" in df else np.full(len(df), "", dtype="<U1")
    svid_f = df["Svid"].to_numpy(dtype=np.float64) if "Svid" in df else np.full(len(df), np.nan)
    svid = np.where(np.isfinite(svid_f), svid_f, -1).astype(np.int64)
    out = {"line": df.attrs["line"]}
    if "UnixTimeMillis" in df:
        out["utc_time_ms"] = _as_int(df["UnixTimeMillis"].to_numpy(dtype=np.float64))
    out["sv"] = sv_names(const, svid)
    out["constellation"] = const.astype(object)
    out["svid"] = svid
    if "CarrierFrequencyHz" in df:
        out["signal"] = signal_from_carrier(const, df["CarrierFrequencyHz"].to_numpy(np.float64))[0]
    for name in df.columns:
        if name in ("UnixTimeMillis", "ConstellationType", "Svid"):
            continue
        new = _STATUS_RENAME.get(name, name)
        v = df[name].to_numpy()
        if new in ("used_in_fix", "has_almanac", "has_ephemeris"):
            v = v.astype(np.float64) == 1
        elif new in ("signal_count", "signal_index"):
            v = _as_int(v.astype(np.float64))
        out[new] = v
    return pd.DataFrame(out)
