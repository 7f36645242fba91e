"""GNSS time scales: GPS seconds, weeks, leap seconds, BDT / GST / GLONASST.

Every time in :mod:`gisvis.gnss` is **GPS time in seconds since the GPS epoch**
(1980-01-06 00:00:00), float64 (``gps_time_s``) or int64 nanoseconds
(``gps_time_ns``).  Civil dates of another scale (UTC, BDT, GLONASST) are first
turned into "seconds since 1980-01-06 in that scale" by :func:`civil_to_seconds`
(pure calendar arithmetic, no leap seconds) and then shifted:

* GST (Galileo) = GPST (the few-ns GGTO is ignored);
  RINEX 3 navigation files give the Galileo week already aligned to the GPS week.
* BDT = GPST - 14 s; the BDT week number is the GPS week - 1356
  (BDT epoch 2006-01-01 00:00:00 UTC = GPS week 1356, 14 s).
* UTC = GPST - leap seconds (18 s since 2017-01-01);
  GLONASST = UTC(SU) + 3 h.
"""

from __future__ import annotations

import numpy as np

from gisvis.gnss.constants import C_MPS, SECONDS_PER_WEEK

__all__ = [
    "C_MPS",
    "SECONDS_PER_WEEK",
    "BDS_WEEK_OFFSET",
    "BDT_GPST_OFFSET_S",
    "GLONASST_UTC_OFFSET_S",
    "civil_to_seconds",
    "gps_week_tow",
    "gps_from_week_tow",
    "leap_seconds",
    "utc_to_gps_s",
    "gps_to_utc_s",
    "bdt_to_gps_s",
    "gps_to_bdt_s",
    "glonasst_to_gps_s",
]

BDS_WEEK_OFFSET = 1356
BDT_GPST_OFFSET_S = 14.0
GLONASST_UTC_OFFSET_S = 3 * 3600.0

_GPS_EPOCH_DAY = np.datetime64("1980-01-06", "D")

# (UTC date the new value takes effect, GPST - UTC in seconds).
_LEAP_TABLE = [
    ("1981-07-01", 1), ("1982-07-01", 2), ("1983-07-01", 3), ("1985-07-01", 4),
    ("1988-01-01", 5), ("1990-01-01", 6), ("1991-01-01", 7), ("1992-07-01", 8),
    ("1993-07-01", 9), ("1994-07-01", 10), ("1996-01-01", 11), ("1997-07-01", 12),
    ("1999-01-01", 13), ("2006-01-01", 14), ("2009-01-01", 15), ("2012-07-01", 16),
    ("2015-07-01", 17), ("2017-01-01", 18),
]
_LEAP_UTC_S = np.array(
    [(np.datetime64(d, "D") - _GPS_EPOCH_DAY).astype(np.int64) * 86400 for d, _ in _LEAP_TABLE],
    dtype=np.float64,
)
_LEAP_VALUE = np.array([v for _, v in _LEAP_TABLE], dtype=np.float64)


def civil_to_seconds(year, month, day, hour=0, minute=0, second=0.0):
    """Seconds from 1980-01-06 00:00 to a civil date, in the date's own scale.

    Parameters
    ----------
    year, month, day, hour, minute : int or array_like of int
    second : float or array_like of float

    Returns
    -------
    float64 ndarray (or scalar)
        No leap seconds are added: feed the result to :func:`utc_to_gps_s`,
        :func:`bdt_to_gps_s` ... to change scale.
    """
    y = np.asarray(year, dtype=np.int64)
    m = np.asarray(month, dtype=np.int64)
    d = np.asarray(day, dtype=np.int64)
    # Days from civil (proleptic Gregorian), Howard Hinnant's algorithm.
    y = y - (m <= 2)
    era = np.floor_divide(y, 400)
    yoe = y - era * 400
    mp = (m + 9) % 12
    doy = (153 * mp + 2) // 5 + d - 1
    doe = yoe * 365 + yoe // 4 - yoe // 100 + doy
    days = era * 146097 + doe - 719468 - 3657  # 3657 = days 1970-01-01 -> 1980-01-06
    out = (days * 86400 + np.asarray(hour, np.int64) * 3600 + np.asarray(minute, np.int64) * 60).astype(
        np.float64
    ) + np.asarray(second, dtype=np.float64)
    return out[()] if out.ndim == 0 else out


def gps_week_tow(gps_time_s):
    """Split GPS seconds into ``(week, tow_s)`` (week int64, tow float64)."""
    t = np.asarray(gps_time_s, dtype=np.float64)
    week = np.floor(t / SECONDS_PER_WEEK).astype(np.int64)
    return week, t - week * float(SECONDS_PER_WEEK)


def gps_from_week_tow(week, tow_s):
    """GPS seconds since the GPS epoch from a (continuous) GPS week and time of week."""
    return np.asarray(week, dtype=np.float64) * SECONDS_PER_WEEK + np.asarray(tow_s, dtype=np.float64)


def leap_seconds(utc_s):
    """GPST - UTC in seconds for UTC instants given as seconds since 1980-01-06 UTC."""
    t = np.asarray(utc_s, dtype=np.float64)
    idx = np.searchsorted(_LEAP_UTC_S, t, side="right") - 1
    out = np.where(idx >= 0, _LEAP_VALUE[np.clip(idx, 0, None)], 0.0)
    return out[()] if out.ndim == 0 else out


def utc_to_gps_s(utc_s):
    """UTC (seconds since 1980-01-06 UTC) -> GPS seconds."""
    t = np.asarray(utc_s, dtype=np.float64)
    return t + leap_seconds(t)


def gps_to_utc_s(gps_time_s):
    """GPS seconds -> UTC seconds since 1980-01-06 UTC (inverse of :func:`utc_to_gps_s`)."""
    t = np.asarray(gps_time_s, dtype=np.float64)
    # One fixed-point step is exact except within the leap second itself.
    return t - leap_seconds(t - leap_seconds(t))


def bdt_to_gps_s(bdt_s):
    """BeiDou time (seconds since 1980-01-06 in BDT) -> GPS seconds (BDT = GPST - 14 s)."""
    return np.asarray(bdt_s, dtype=np.float64) + BDT_GPST_OFFSET_S


def gps_to_bdt_s(gps_time_s):
    """GPS seconds -> BeiDou time seconds."""
    return np.asarray(gps_time_s, dtype=np.float64) - BDT_GPST_OFFSET_S


def glonasst_to_gps_s(glonasst_s):
    """GLONASS time (UTC(SU) + 3 h, seconds since 1980-01-06) -> GPS seconds."""
    return utc_to_gps_s(np.asarray(glonasst_s, dtype=np.float64) - GLONASST_UTC_OFFSET_S)
