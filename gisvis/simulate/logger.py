"""Android GnssLogger v3 text writer (``Raw``, ``Fix``, ``Status`` records).

The receiver time tag of an epoch, ``t_rx = TimeNanos - (FullBiasNanos +
BiasNanos)``, is split exactly: ``FullBiasNanos`` (int64) takes the integer
nanoseconds and ``BiasNanos`` a fraction in (0, 1].  Each measurement's
pseudorange is encoded in the integer ``ReceivedSvTimeNanos`` (modulo the
week, the BeiDou week in BDT, or the GLONASS day in UTC(SU) + 3 h) plus a
sub-nanosecond ``TimeOffsetNanos`` in [-0.5, 0.5], so that
:func:`gisvis.gnss.readers.android.read_android` recovers the simulated pseudorange
to float64 precision (~1e-8 m).
"""

from __future__ import annotations

import numpy as np

from gisvis.gnss.constants import C_MPS as _C
from gisvis.gnss.constants import DAY_NS as _DAY_NS
from gisvis.gnss.constants import WEEK_NS as _WEEK_NS

__all__ = [
    "RAW_COLUMNS",
    "FIX_COLUMNS",
    "STATUS_COLUMNS",
    "encode_received_sv_time",
    "format_gnss_log",
    "read_log",
]

RAW_COLUMNS = (
    "utcTimeMillis,TimeNanos,LeapSecond,TimeUncertaintyNanos,FullBiasNanos,BiasNanos,"
    "BiasUncertaintyNanos,DriftNanosPerSecond,DriftUncertaintyNanosPerSecond,"
    "HardwareClockDiscontinuityCount,Svid,TimeOffsetNanos,State,ReceivedSvTimeNanos,"
    "ReceivedSvTimeUncertaintyNanos,Cn0DbHz,PseudorangeRateMetersPerSecond,"
    "PseudorangeRateUncertaintyMetersPerSecond,AccumulatedDeltaRangeState,AccumulatedDeltaRangeMeters,"
    "AccumulatedDeltaRangeUncertaintyMeters,CarrierFrequencyHz,CarrierCycles,CarrierPhase,"
    "CarrierPhaseUncertainty,MultipathIndicator,SnrInDb,ConstellationType,AgcDb,BasebandCn0DbHz,"
    "FullInterSignalBiasNanos,FullInterSignalBiasUncertaintyNanos,SatelliteInterSignalBiasNanos,"
    "SatelliteInterSignalBiasUncertaintyNanos,CodeType,ChipsetElapsedRealtimeNanos"
).split(",")
FIX_COLUMNS = ("Provider,LatitudeDegrees,LongitudeDegrees,AltitudeMeters,SpeedMps,AccuracyMeters,"
               "BearingDegrees,UnixTimeMillis,SpeedAccuracyMps,BearingAccuracyDegrees,"
               "elapsedRealtimeNanos,VerticalAccuracyMeters,MockLocation,NumberOfUsedSignals,"
               "VerticalSpeedAccuracyMps,SolutionType").split(",")
STATUS_COLUMNS = ("UnixTimeMillis,SignalCount,SignalIndex,ConstellationType,Svid,CarrierFrequencyHz,"
                  "Cn0DbHz,AzimuthDegrees,ElevationDegrees,UsedInFix,HasAlmanacData,HasEphemerisData,"
                  "BasebandCn0DbHz").split(",")


def encode_received_sv_time(t_tag_int_ns, t_tag_frac_ns, pr_m, constellation, leap_s):
    """Split pseudoranges into ``ReceivedSvTimeNanos`` and ``TimeOffsetNanos``.

    Parameters
    ----------
    t_tag_int_ns : int64 ndarray
        Integer part of the receiver time tag (GPS ns) per row.
    t_tag_frac_ns : float ndarray
        Fractional part, in [0, 1).
    pr_m : float ndarray
        Pseudoranges.
    constellation : ndarray of str
    leap_s : int

    Returns
    -------
    rsv_ns : int64 ndarray
        Transmit time in the satellite system's scale and period.
    toff_ns : float ndarray
        ``TimeOffsetNanos`` in [-0.5, 0.5].
    """
    q = np.asarray(pr_m, np.float64) / _C * 1e9
    d = q - np.asarray(t_tag_frac_ns, np.float64)
    rd = np.rint(d)
    toff = d - rd
    rsv_abs = np.asarray(t_tag_int_ns, np.int64) - rd.astype(np.int64)
    c = np.asarray(constellation).astype(str)
    rsv = np.mod(rsv_abs, _WEEK_NS)
    bds = c == "C"
    rsv[bds] = np.mod(rsv_abs[bds] - 14 * 1_000_000_000, _WEEK_NS)
    glo = c == "R"
    rsv[glo] = np.mod(rsv_abs[glo] + (3 * 3600 - int(leap_s)) * 1_000_000_000, _DAY_NS)
    return rsv.astype(np.int64), toff


def _f(v, nd=None):
    """Deterministic float text: shortest repr, optionally rounded; '' for NaN."""
    if v is None or v != v:
        return ""
    if nd is not None:
        v = round(float(v), nd)
    return repr(float(v))


def format_gnss_log(epochs, raw, fixes=None, status=None, *, model="simulated", version="v3.0.6.4-gisvis"):
    """Render a GnssLogger v3 text log.

    Parameters
    ----------
    epochs : dict of ndarray, length E
        ``utc_ms``, ``time_nanos``, ``full_bias_ns`` (int64), ``bias_ns``,
        ``bias_sigma_ns``, ``drift_nsps``, ``drift_sigma_nsps``, ``leap_s``,
        ``chipset_ns`` (int64).
    raw : dict of ndarray, length N, sorted by ``epoch``
        ``epoch`` (index into ``epochs``), ``svid``, ``ctype`` (Android
        constellation id), ``toff_ns``, ``state``, ``rsv_ns`` (int64),
        ``rsv_sigma_ns``, ``cn0_dbhz``, ``prr_mps``, ``prr_sigma_mps``,
        ``carrier_hz``, ``multipath``, ``baseband_cn0_dbhz``, ``isb_ns``,
        ``isb_sigma_ns``, ``code_type``.
    fixes : dict of ndarray, length E, optional
        ``lat_deg, lon_deg, alt_m, accuracy_m, vaccuracy_m, n_used``; epochs
        with a NaN ``lat_deg`` get no ``Fix`` record.
    status : dict of ndarray, optional
        ``epoch, ctype, svid, carrier_hz, cn0_dbhz, az_deg, el_deg, used``.
    model : str
    version : str

    Returns
    -------
    str
        The whole file (``\\n`` line ends).
    """
    lines = [f"# Version: {version} Platform: 13 Manufacturer: gisvis Model: {model}",
             "# Raw," + ",".join(RAW_COLUMNS),
             "# Fix," + ",".join(FIX_COLUMNS),
             "# Status," + ",".join(STATUS_COLUMNS),
             "#"]
    ep_head = []
    for k in range(len(epochs["time_nanos"])):
        ep_head.append(
            f"Raw,{int(epochs['utc_ms'][k])},{int(epochs['time_nanos'][k])},{int(epochs['leap_s'])},0.0,"
            f"{int(epochs['full_bias_ns'][k])},{_f(epochs['bias_ns'][k])},{_f(epochs['bias_sigma_ns'][k], 3)},"
            f"{_f(epochs['drift_nsps'][k], 4)},{_f(epochs['drift_sigma_nsps'][k], 3)},0,")
    order_e = np.asarray(raw["epoch"], np.int64)
    bounds = np.searchsorted(order_e, np.arange(len(ep_head) + 1))
    st_e = np.asarray(status["epoch"], np.int64) if status is not None else None
    st_b = np.searchsorted(st_e, np.arange(len(ep_head) + 1)) if status is not None else None
    for k, head in enumerate(ep_head):
        chip = int(epochs["chipset_ns"][k])
        for j in range(bounds[k], bounds[k + 1]):
            lines.append(
                f"{head}{int(raw['svid'][j])},{_f(raw['toff_ns'][j])},{int(raw['state'][j])},"
                f"{int(raw['rsv_ns'][j])},{_f(raw['rsv_sigma_ns'][j], 1)},{_f(raw['cn0_dbhz'][j], 1)},"
                f"{_f(raw['prr_mps'][j], 2)},{_f(raw['prr_sigma_mps'][j], 2)},0,0.0,0.0,"
                f"{_f(raw['carrier_hz'][j], 1)},,,,{int(raw['multipath'][j])},,{int(raw['ctype'][j])},"
                f"3.0,{_f(raw['baseband_cn0_dbhz'][j], 1)},{_f(raw['isb_ns'][j], 3)},"
                f"{_f(raw['isb_sigma_ns'][j], 3)},,,{raw['code_type'][j]},{chip}")
        if fixes is not None and np.isfinite(fixes["lat_deg"][k]):  # no Fix record before the first fix
            lines.append(
                f"Fix,GPS,{_f(fixes['lat_deg'][k], 9)},{_f(fixes['lon_deg'][k], 9)},{_f(fixes['alt_m'][k], 2)},"
                f"0.0,{_f(fixes['accuracy_m'][k], 1)},,{int(epochs['utc_ms'][k])},,,{chip},"
                f"{_f(fixes['vaccuracy_m'][k], 1)},0,{int(fixes['n_used'][k])},,")
        if status is not None:
            n_sig = st_b[k + 1] - st_b[k]
            for i, j in enumerate(range(st_b[k], st_b[k + 1])):
                lines.append(
                    f"Status,{int(epochs['utc_ms'][k])},{n_sig},{i},{int(status['ctype'][j])},"
                    f"{int(status['svid'][j])},{_f(status['carrier_hz'][j], 1)},{_f(status['cn0_dbhz'][j], 1)},"
                    f"{_f(status['az_deg'][j], 1)},{_f(status['el_deg'][j], 1)},{int(status['used'][j])},1,1,"
                    f"{_f(status['cn0_dbhz'][j] - 3.0, 1)}")
    return "\n".join(lines) + "\n"


def read_log(path, **kwargs):
    """Alias of :func:`gisvis.gnss.readers.android.read_android` (which opens gzip logs itself).

    Kept for callers of the simulator API; new code calls ``read_android``.
    """
    from gisvis.gnss.readers.android import read_android

    return read_android(path, **kwargs)
