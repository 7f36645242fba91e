"""Google Smartphone Decimeter Challenge tables -> the per-signal measurement table.

Google publishes, beside each raw ``gnss_log.txt``, a CSV of its own per-satellite derived
values: satellite ECEF positions and velocities, clock bias and drift, the receiver's
inter-signal range bias, iono and tropo delays (and, from 2022 on, elevation, azimuth and
its own WLS position).  :func:`read_gsdc` reads those tables into the measurement-table
schema of :mod:`.android` (same column names, units in the names), with the satellite
states already filled in, so that a session can be positioned without navigation files.

Layouts, recognised by the header line (never by the file name):

* **2022 / 2023** ``device_gnss.csv``: ``MessageType,utcTimeMillis,...`` -- the ``Raw``
  columns of GnssLogger followed by ``RawPseudorangeMeters``, ``SvPositionXEcefMeters``
  ... ``WlsPositionZEcefMeters``.  The 2023 files write ``FullBiasNanos`` in float notation
  (15 digits: microseconds lost), so the pseudorange is Google's ``RawPseudorangeMeters``,
  never recomputed from the raw fields, and the epoch is ``utcTimeMillis`` (exact
  integer milliseconds) turned into GPS time with the leap-second table.
* **2021** ``*_derived.csv``: ``collectionName,phoneName,millisSinceGpsEpoch,...``; no
  C/N0, rates, elevation or azimuth (NaN here), no WLS.

Google's correction model (its data description) is ``pr_corr = RawPseudorangeMeters +
SvClockBiasMeters - IsrbMeters - IonosphericDelayMeters - TroposphericDelayMeters``.  The
table keeps every term (``sv_clock_bias_m``, ``isrb_m``) and carries ``sv_clock_m =
SvClockBiasMeters - IsrbMeters``, so that gisvis's model ``pseudorange_m + sv_clock_m -
iono_m - tropo_m`` (:mod:`gisvis.gnss.wls`) is Google's, inter-signal biases removed.
Satellite positions are Google's ECEF at the transmit time, without the Earth-rotation
correction (no ``tx_time_gps_s`` column, so :func:`gisvis.gnss.wls.solve_wls` applies
Sagnac itself, as it does for any table of that kind).

Rows without a pseudorange or a satellite state (Google leaves them empty where it has no
ephemeris) are kept with ``eph_ok`` False.  Turning the table into
:class:`gisvis.gnss.observables.Observables` for the positioning pipeline is
:func:`gisvis.gnss.gsdc.gsdc_observables`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from gisvis._validate import existing_file
from gisvis.errors import EmptyInputError, InputFormatError
from gisvis.gnss.readers.text import head_bytes, open_text
from gisvis.gnss.signals import (
    ANDROID_CONSTELLATIONS,
    constellation_letter,
    signal_from_carrier,
    sv_names,
)

__all__ = ["GSDC_LAYOUTS", "GsdcLog", "gsdc_layout", "read_gsdc"]

#: Layouts :func:`read_gsdc` knows, by the first column names of the header line.
GSDC_LAYOUTS = {
    "device_gnss": ("MessageType", "utcTimeMillis"),
    "derived_2021": ("collectionName", "phoneName", "millisSinceGpsEpoch"),
}
_NS = 1_000_000_000
_GPS_UNIX_OFFSET_MS = 315_964_800_000  # 1980-01-06 in Unix milliseconds

# Columns a device_gnss.csv must have (the others are optional).
_DEVICE_NEEDED = ("utcTimeMillis", "Svid", "ConstellationType", "RawPseudorangeMeters",
                  "SvPositionXEcefMeters", "SvPositionYEcefMeters", "SvPositionZEcefMeters",
                  "SvClockBiasMeters")
_DEVICE_RENAME = {
    "RawPseudorangeMeters": "pseudorange_m",
    "RawPseudorangeUncertaintyMeters": "pseudorange_sigma_m",
    "PseudorangeRateMetersPerSecond": "prr_mps",
    "PseudorangeRateUncertaintyMetersPerSecond": "prr_sigma_mps",
    "Cn0DbHz": "cn0_dbhz",
    "CarrierFrequencyHz": "carrier_hz",
    "AccumulatedDeltaRangeMeters": "adr_m",
    "AccumulatedDeltaRangeUncertaintyMeters": "adr_sigma_m",
    "SvPositionXEcefMeters": "sv_x_m", "SvPositionYEcefMeters": "sv_y_m",
    "SvPositionZEcefMeters": "sv_z_m",
    "SvVelocityXEcefMetersPerSecond": "sv_vx_mps", "SvVelocityYEcefMetersPerSecond": "sv_vy_mps",
    "SvVelocityZEcefMetersPerSecond": "sv_vz_mps",
    "SvClockBiasMeters": "sv_clock_bias_m", "SvClockDriftMetersPerSecond": "sv_clock_drift_mps",
    "IsrbMeters": "isrb_m", "IonosphericDelayMeters": "iono_m", "TroposphericDelayMeters": "tropo_m",
    "SvElevationDegrees": "el_deg", "SvAzimuthDegrees": "az_deg",
}
_DERIVED_RENAME = {
    "rawPrM": "pseudorange_m", "rawPrUncM": "pseudorange_sigma_m",
    "xSatPosM": "sv_x_m", "ySatPosM": "sv_y_m", "zSatPosM": "sv_z_m",
    "xSatVelMps": "sv_vx_mps", "ySatVelMps": "sv_vy_mps", "zSatVelMps": "sv_vz_mps",
    "satClkBiasM": "sv_clock_bias_m", "satClkDriftMps": "sv_clock_drift_mps",
    "isrbM": "isrb_m", "ionoDelayM": "iono_m", "tropoDelayM": "tropo_m",
}
_DERIVED_NEEDED = ("millisSinceGpsEpoch", "constellationType", "svid", "signalType", "rawPrM",
                   "xSatPosM", "ySatPosM", "zSatPosM", "satClkBiasM")
# GSDC SignalType -> gisvis signal name (the 2021 tables give no carrier frequency).
_SIGNAL_TYPES = {
    "GPS_L1": "L1", "GPS_L1_CA": "L1", "GPS_L5": "L5", "GPS_L5_Q": "L5",
    "GAL_E1": "E1", "GAL_E1_C_P": "E1", "GAL_E5A": "E5a", "GAL_E5A_Q": "E5a",
    "GLO_G1": "G1", "GLO_G1_CA": "G1", "BDS_B1I": "B1I", "BDS_B1C": "B1C", "BDS_B2A": "B2a",
    "QZS_J1": "L1", "QZS_L1_CA": "L1", "QZS_J5": "L5", "QZS_L5_Q": "L5",
}
_STATE_COLS = ("sv_x_m", "sv_y_m", "sv_z_m")


@dataclass(frozen=True)
class GsdcLog:
    """Contents of a GSDC derived table.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per epoch x satellite x signal: ``epoch``, ``gps_time_ns`` (int64, GPS ns
        since 1980-01-06), ``gps_time_frac_ns`` (0.0), ``utc_time_ms``, ``sv``,
        ``constellation``, ``svid``, ``signal``, ``glo_channel``, ``carrier_hz``,
        ``pseudorange_m``, ``pseudorange_sigma_m``, ``prr_mps``, ``prr_sigma_mps``,
        ``cn0_dbhz``, the states ``sv_x_m ... sv_vz_mps``, ``sv_clock_bias_m``,
        ``isrb_m``, ``sv_clock_m`` (``sv_clock_bias_m - isrb_m``),
        ``sv_clock_drift_mps``, ``iono_m``, ``tropo_m``, ``el_deg``, ``az_deg`` (NaN
        in the 2021 layout), ``eph_ok`` (finite pseudorange and satellite position);
        ``adr_m``, ``adr_sigma_m``, ``adr_state``, ``state``, ``code_type`` where the
        file has them.
    google_wls : pandas.DataFrame or None
        Google's own WLS, one row per epoch: ``gps_time_ns, utc_time_ms, x_ecef_m,
        y_ecef_m, z_ecef_m`` (None in the 2021 layout, which has none).
    layout : {"device_gnss", "derived_2021"}
    source : str
        The file read.
    n_rows_in_file : int
        Data rows of the file (every ``Raw`` message).
    """

    table: pd.DataFrame
    google_wls: pd.DataFrame | None
    layout: str
    source: str
    n_rows_in_file: int


def gsdc_layout(path) -> str | None:
    """The GSDC layout of a file, by its header line, or None when it is no GSDC table.

    Parameters
    ----------
    path : path-like
        Any file (plain or gzip); a missing file or a directory gives None.

    Returns
    -------
    {"device_gnss", "derived_2021"} or None
        ``"device_gnss"`` also needs the satellite-state column ``SvPositionXEcefMeters``
        (a raw-only CSV is no derived table).
    """
    try:
        p = Path(path)
        if not p.is_file():
            return None
        head = head_bytes(p, 8192)
    except (OSError, TypeError, InputFormatError):
        return None
    first = head.split(b"\n", 1)[0].decode("ascii", "replace").strip().lstrip("\ufeff")
    cols = [c.strip() for c in first.split(",")]
    for name, lead in GSDC_LAYOUTS.items():
        if tuple(cols[:len(lead)]) == lead:
            if name == "device_gnss" and "SvPositionXEcefMeters" not in cols:
                return None
            return name
    return None


def read_gsdc(path) -> GsdcLog:
    """Read a GSDC ``device_gnss.csv`` (2022, 2023) or a 2021 ``*_derived.csv``.

    Parameters
    ----------
    path : path-like
        The table, plain or gzip-compressed (recognised by content).

    Returns
    -------
    GsdcLog

    Raises
    ------
    InputNotFoundError
        ``path`` is not a file.
    InputFormatError
        Not a GSDC derived table (the message names the header it expects), a needed
        column missing, or a field that is not a number.
    EmptyInputError
        No data row.
    """
    path = existing_file(path)
    layout = gsdc_layout(path)
    if layout is None:
        raise InputFormatError(
            f"{path}: not a GSDC derived table (expected a header line starting "
            "'MessageType,utcTimeMillis,' with SvPositionXEcefMeters, or "
            "'collectionName,phoneName,millisSinceGpsEpoch,')")
    import io

    text = open_text(path, what="GSDC table")
    try:
        df = pd.read_csv(io.StringIO(text), low_memory=False)
    except (ValueError, pd.errors.ParserError) as exc:
        raise InputFormatError(f"{path}: unreadable CSV ({exc})") from None
    if df.empty:
        raise EmptyInputError(f"{path}: no data rows")
    if layout == "device_gnss":
        if "MessageType" in df:
            df = df[df["MessageType"].astype(str) == "Raw"].reset_index(drop=True)
            if df.empty:
                raise EmptyInputError(f"{path}: no 'Raw' rows")
        table = _device_table(df, path)
        wls = _google_wls(df, table)
    else:
        table = _derived_table(df, path)
        wls = None
    return GsdcLog(table=table, google_wls=wls, layout=layout, source=str(path), n_rows_in_file=len(df))


def _need(df, cols, path):
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise InputFormatError(f"{path}: GSDC table lacks column(s) {', '.join(missing)}")


def _num(df, name, path):
    """A column as float64 (NaN when absent); a non-number is an InputFormatError."""
    if name not in df:
        return np.full(len(df), np.nan)
    try:
        return pd.to_numeric(df[name], errors="raise").to_numpy(np.float64)
    except (ValueError, TypeError):
        bad = pd.to_numeric(df[name], errors="coerce").isna() & df[name].notna()
        i = int(np.flatnonzero(bad.to_numpy())[0])
        raise InputFormatError(f"{path}:{i + 2}: {name} field {df[name].iloc[i]!r} is not a number") \
            from None


def _utc_ms_to_gps_ns(utc_ms):
    from gisvis.gnss.timesys import leap_seconds

    utc_ms = np.asarray(utc_ms, dtype=np.int64)
    rel_ms = utc_ms - _GPS_UNIX_OFFSET_MS
    leap = np.rint(leap_seconds(rel_ms / 1e3)).astype(np.int64)
    return rel_ms * 1_000_000 + leap * _NS


def _gps_ns_to_utc_ms(gps_ns):
    from gisvis.gnss.timesys import gps_to_utc_s

    gps_ns = np.asarray(gps_ns, dtype=np.int64)
    gps_s = gps_ns / 1e9
    leap = np.rint(gps_s - gps_to_utc_s(gps_s)).astype(np.int64)
    return (gps_ns - leap * _NS) // 1_000_000 + _GPS_UNIX_OFFSET_MS


def _int_ms(v, name, path):
    if not np.isfinite(v).all():
        i = int(np.flatnonzero(~np.isfinite(v))[0])
        raise InputFormatError(f"{path}:{i + 2}: {name} is empty")
    return np.rint(v).astype(np.int64)


def _finish(out, const, svid, path):
    """Common columns: names, epochs, eph_ok, sv_clock_m; rows in file order."""
    out["sv"] = sv_names(const, svid)
    out["constellation"] = const.astype(object)
    out["svid"] = svid
    t = out["gps_time_ns"]
    out["epoch"] = pd.factorize(t)[0].astype(np.int64)
    isrb = np.nan_to_num(out["isrb_m"])
    out["sv_clock_m"] = out["sv_clock_bias_m"] - isrb
    states = np.vstack([out[c] for c in _STATE_COLS])
    out["eph_ok"] = np.isfinite(states).all(axis=0) & np.isfinite(out["pseudorange_m"]) & \
        np.isfinite(out["sv_clock_bias_m"])
    first = ["epoch", "gps_time_ns", "gps_time_frac_ns", "utc_time_ms", "sv", "constellation",
             "svid", "signal", "glo_channel", "carrier_hz", "pseudorange_m", "pseudorange_sigma_m",
             "prr_mps", "prr_sigma_mps", "cn0_dbhz"]
    cols = first + [c for c in out if c not in first]
    table = pd.DataFrame({c: out[c] for c in cols})
    if table.empty:
        raise EmptyInputError(f"{path}: no measurement rows")
    return table


def _device_table(df, path):
    _need(df, _DEVICE_NEEDED, path)
    utc_ms = _int_ms(_num(df, "utcTimeMillis", path), "utcTimeMillis", path)
    const = constellation_letter(_num(df, "ConstellationType", path))
    unknown = const == ""
    if unknown.any():
        i = int(np.flatnonzero(unknown)[0])
        raise InputFormatError(f"{path}:{i + 2}: unknown ConstellationType "
                               f"{df['ConstellationType'].iloc[i]!r} (known: "
                               f"{sorted(ANDROID_CONSTELLATIONS)})")
    svid = _int_ms(_num(df, "Svid", path), "Svid", path)
    carrier = _num(df, "CarrierFrequencyHz", path)
    signal, glo_k = signal_from_carrier(const, carrier)
    if "SignalType" in df:  # where the carrier names no signal, Google's own label does
        st = df["SignalType"].astype(object).map(_SIGNAL_TYPES).to_numpy(object)
        fill = (signal == "unknown") & pd.notna(st)
        signal[fill] = st[fill]
    out = {"gps_time_ns": _utc_ms_to_gps_ns(utc_ms), "gps_time_frac_ns": np.zeros(len(df)),
           "utc_time_ms": utc_ms, "signal": signal, "glo_channel": glo_k}
    for src, dst in _DEVICE_RENAME.items():
        out[dst] = _num(df, src, path)
    for src, dst in (("State", "state"), ("AccumulatedDeltaRangeState", "adr_state"),
                     ("MultipathIndicator", "multipath")):
        if src in df:
            v = _num(df, src, path)
            out[dst] = np.where(np.isfinite(v), v, -1).astype(np.int64)
    if "CodeType" in df:
        out["code_type"] = df["CodeType"].astype(object).where(df["CodeType"].notna(), "").to_numpy(object)
    for c in ("adr_sigma_m", "pseudorange_sigma_m"):  # GnssLogger's FLT_MAX "unknown"
        out[c] = np.where(out[c] > 1e38, np.nan, out[c])
    return _finish(out, const, svid, path)


def _derived_table(df, path):
    _need(df, _DERIVED_NEEDED, path)
    ms = _int_ms(_num(df, "millisSinceGpsEpoch", path), "millisSinceGpsEpoch", path)
    gps_ns = ms * 1_000_000
    const = constellation_letter(_num(df, "constellationType", path))
    unknown = const == ""
    if unknown.any():
        i = int(np.flatnonzero(unknown)[0])
        raise InputFormatError(f"{path}:{i + 2}: unknown constellationType "
                               f"{df['constellationType'].iloc[i]!r}")
    svid = _int_ms(_num(df, "svid", path), "svid", path)
    st = df["signalType"].astype(object)
    signal = st.map(_SIGNAL_TYPES).where(st.map(_SIGNAL_TYPES).notna(), "unknown").to_numpy(object)
    from gisvis.gnss.signals import carrier_frequency_hz

    carrier = np.array([np.nan if (c == "R" or s == "unknown") else carrier_frequency_hz(c, s)
                        for c, s in zip(const, signal)], dtype=np.float64)
    nan = np.full(len(df), np.nan)
    out = {"gps_time_ns": gps_ns, "gps_time_frac_ns": np.zeros(len(df)),
           "utc_time_ms": _gps_ns_to_utc_ms(gps_ns), "signal": signal, "glo_channel": nan,
           "carrier_hz": carrier, "prr_mps": nan, "prr_sigma_mps": nan, "cn0_dbhz": nan,
           "el_deg": nan.copy(), "az_deg": nan.copy()}
    for src, dst in _DERIVED_RENAME.items():
        out[dst] = _num(df, src, path)
    return _finish(out, const, svid, path)


def _google_wls(df, table):
    cols = ("WlsPositionXEcefMeters", "WlsPositionYEcefMeters", "WlsPositionZEcefMeters")
    if not all(c in df for c in cols):
        return None
    w = pd.DataFrame({"gps_time_ns": table["gps_time_ns"].to_numpy(),
                      "utc_time_ms": table["utc_time_ms"].to_numpy(),
                      "x_ecef_m": pd.to_numeric(df[cols[0]], errors="coerce").to_numpy(np.float64),
                      "y_ecef_m": pd.to_numeric(df[cols[1]], errors="coerce").to_numpy(np.float64),
                      "z_ecef_m": pd.to_numeric(df[cols[2]], errors="coerce").to_numpy(np.float64)})
    return w.groupby("gps_time_ns", sort=True, as_index=False).first()
