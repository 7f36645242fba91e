"""Constellation and signal naming shared by the measurement readers.

Conventions used throughout :mod:`gisvis.gnss`:

* ``constellation`` is the one-letter RINEX system code: ``G`` GPS, ``R`` GLONASS,
  ``E`` Galileo, ``C`` BeiDou, ``J`` QZSS, ``S`` SBAS, ``I`` NavIC/IRNSS.
* ``svid`` is Android's satellite id (``GnssStatus.getSvid``): the PRN for GPS,
  Galileo, BeiDou and NavIC; the PRN (193-202) for QZSS; the PRN (120-158) for
  SBAS; the orbital slot (1-24), or frequency channel + 100 (93-106) when the
  slot is unknown, for GLONASS.
* ``sv`` is ``constellation + str(svid)``, unpadded: ``"G10"``, ``"R7"``,
  ``"E21"``, ``"C16"``, ``"J193"``, ``"S131"`` -- the project's one naming
  convention (the paper's, with its aliases ``B16`` = ``C16`` and ``Q193`` =
  ``J193``).  :func:`normalize_sv` turns any spelling (RINEX ``"G05"``,
  ``"J01"``, ``"S31"``, SP3-a ``" 5"``, the paper's ``"B16"``/``"Q193"``) into
  it; every reader stores canonical names and every state function normalises
  its input, so names from a phone log, a navigation file and an SP3 file
  match directly.  :func:`rinex_sv` gives the 3-character RINEX name back for
  writing files.
* ``signal`` is the civil signal name: GPS/QZSS/SBAS ``L1 L2 L5 L6``; Galileo
  ``E1 E5a E5b E5 E6``; BeiDou ``B1I B1C B2a B2I B2b B2 B3I``; GLONASS
  ``G1 G2`` (FDMA, 1602 + k*0.5625 MHz and 1246 + k*0.4375 MHz, k = -7..6),
  ``G1a G2a G3`` (CDMA); NavIC ``L5 S``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from gisvis.errors import InputFormatError

__all__ = [
    "sort_by_sv",
    "ANDROID_CONSTELLATIONS",
    "CONSTELLATION_NAMES",
    "constellation_letter",
    "sv_names",
    "normalize_sv",
    "rinex_sv",
    "sv_sort_key",
    "svid_from_rinex_prn",
    "signal_from_carrier",
    "signal_from_rinex_code",
    "rinex_band",
    "carrier_frequency_hz",
]

# android.location.GnssStatus.CONSTELLATION_* ids.
ANDROID_CONSTELLATIONS = {1: "G", 2: "S", 3: "R", 4: "J", 5: "C", 6: "E", 7: "I"}
CONSTELLATION_NAMES = {
    "G": "GPS", "R": "GLONASS", "E": "Galileo", "C": "BeiDou",
    "J": "QZSS", "S": "SBAS", "I": "NavIC",
}

_MHZ = 1e6
# Nominal CDMA carriers by constellation: signal -> Hz.
_CDMA = {
    "G": {"L1": 1575.42, "L2": 1227.60, "L5": 1176.45},
    "J": {"L1": 1575.42, "L2": 1227.60, "L5": 1176.45, "L6": 1278.75},
    "S": {"L1": 1575.42, "L5": 1176.45},
    "E": {"E1": 1575.42, "E5a": 1176.45, "E5b": 1207.14, "E5": 1191.795, "E6": 1278.75},
    "C": {"B1I": 1561.098, "B1C": 1575.42, "B2a": 1176.45, "B2I": 1207.14,
          "B2b": 1207.14, "B2": 1191.795, "B3I": 1268.52},
    "R": {"G1a": 1600.995, "G2a": 1248.06, "G3": 1202.025},
    "I": {"L5": 1176.45, "S": 2492.028},
}
# GLONASS FDMA bands: (signal, base MHz, step MHz).
_GLO_FDMA = (("G1", 1602.0, 0.5625), ("G2", 1246.0, 0.4375))
# Phones report carriers a few tens of Hz off nominal; the nearest two
# distinct carriers of one system are 5 MHz apart (E5b/G3 aside, other systems).
_CDMA_TOL_HZ = 0.5e6
_FDMA_TOL_HZ = 0.05e6

# RINEX 3 band digit -> signal, per system; BeiDou band 1/7 depend on the attribute.
_RINEX_BAND = {
    "G": {"1": "L1", "2": "L2", "5": "L5"},
    "J": {"1": "L1", "2": "L2", "5": "L5", "6": "L6"},
    "S": {"1": "L1", "5": "L5"},
    "E": {"1": "E1", "5": "E5a", "7": "E5b", "8": "E5", "6": "E6"},
    "C": {"2": "B1I", "1": "B1C", "5": "B2a", "7": "B2I", "8": "B2", "6": "B3I"},
    "R": {"1": "G1", "2": "G2", "3": "G3", "4": "G1a", "6": "G2a"},
    "I": {"5": "L5", "9": "S"},
}


def constellation_letter(constellation_type):
    """Android ``ConstellationType`` ids -> letters (``""`` where unknown).

    Parameters
    ----------
    constellation_type : array_like of int or float
        NaN and ids outside 1-7 map to ``""``.

    Returns
    -------
    ndarray of str, same shape
    """
    ct = np.asarray(constellation_type, dtype=np.float64)
    out = np.full(ct.shape, "", dtype="<U1")
    for k, letter in ANDROID_CONSTELLATIONS.items():
        out[ct == k] = letter
    return out


def sv_names(constellation, svid):
    """Vectorised ``constellation + str(svid)`` (``"G10"``, ``"J193"``)."""
    c = np.asarray(constellation, dtype=str)
    s = np.asarray(svid).astype(np.int64).astype(str)
    return np.char.add(c, s).astype(object)


# Paper / legacy letters -> RINEX letters (BeiDou "B", QZSS "Q").
_LETTER_ALIASES = {"B": "C", "Q": "J"}
# RINEX satellite number -> Android svid offsets (QZSS J01 = PRN 193, SBAS S20 = PRN 120).
_RINEX_OFFSET = {"J": (1, 10, 192), "S": (1, 99, 100)}


def _normalize_one(name: str) -> str:
    s = name.strip()
    if not s:
        return ""
    if s[0].isdigit():
        s = "G" + s  # SP3-a / RINEX 2 GPS files omit the letter
    letter = s[0].upper()
    letter = _LETTER_ALIASES.get(letter, letter)
    num = s[1:].strip()
    if not num.isdigit():
        return name.strip()  # not a satellite name: kept, so it matches nothing
    n = int(num)
    lo, hi, off = _RINEX_OFFSET.get(letter, (1, 0, 0))
    if lo <= n <= hi:
        n += off
    return f"{letter}{n}"


def _rinex_one(name: str) -> str:
    s = _normalize_one(name)
    if len(s) < 2 or not s[1:].isdigit():
        return s
    letter, n = s[0], int(s[1:])
    lo, hi, off = _RINEX_OFFSET.get(letter, (1, 0, 0))
    if lo + off <= n <= hi + off:
        n -= off
    return f"{letter}{n:02d}"


def _map_names(names, fn):
    scalar = np.ndim(names) == 0
    arr = np.atleast_1d(np.asarray(names, dtype=object))
    flat = arr.ravel()
    if flat.size == 0:
        return np.empty(arr.shape, dtype=object)
    codes, uniq = pd.factorize(flat, use_na_sentinel=True)
    mapped = np.array([fn(str(u)) for u in uniq] + [""], dtype=object)  # NA -> ""
    out = mapped[np.where(codes < 0, len(uniq), codes)].reshape(arr.shape)
    return out[0] if scalar else out


def normalize_sv(names):
    """Satellite names in any common spelling -> the canonical ``"G10"``/``"J193"`` form.

    Rules (applied to each name, vectorised over the unique names):

    * zero padding is dropped: ``"G05"`` -> ``"G5"``, ``"R07"`` -> ``"R7"``;
    * RINEX QZSS numbers 01-10 are the PRNs 193-202: ``"J01"`` -> ``"J193"``;
      RINEX SBAS numbers are PRN - 100: ``"S31"`` -> ``"S131"``;
    * the paper's letters are aliases: ``"B16"`` -> ``"C16"``, ``"Q193"`` -> ``"J193"``;
    * a name without letter (SP3-a, RINEX 2 GPS) is GPS: ``" 5"`` -> ``"G5"``;
    * surrounding blanks are stripped, the letter upper-cased; canonical names
      are returned unchanged (the function is idempotent);
    * a GLONASS frequency-channel svid (93-106, slot unknown) stays ``"R93"``
      and matches no ephemeris; text that is no satellite name is returned
      stripped, missing values (None/NaN) become ``""``.

    Parameters
    ----------
    names : str or array_like of str

    Returns
    -------
    str or ndarray of object (same shape)
    """
    return _map_names(names, _normalize_one)


def rinex_sv(names):
    """Satellite names (any spelling) -> RINEX 3 names (``"G05"``, ``"J01"``, ``"S31"``).

    The inverse of :func:`normalize_sv` on RINEX names; used to write RINEX files.
    """
    return _map_names(names, _rinex_one)


# The paper's table order: GPS, GLONASS, QZSS, BeiDou, Galileo, then NavIC, SBAS.
_SYSTEM_ORDER = {c: i for i, c in enumerate("GRJCEIS")}


def sv_sort_key(sv):
    """Sort key: system in the paper's order (G R J C E I S; aliases B, Q as C, J), then number.

    ``sorted(names, key=sv_sort_key)`` gives ``G2, G10, R7, J193, C16, E21``;
    unknown systems come last.
    """
    s = str(sv)
    letter = s[:1].upper()
    letter = _LETTER_ALIASES.get(letter, letter)
    digits = "".join(ch for ch in s[1:] if ch.isdigit())
    return (_SYSTEM_ORDER.get(letter, 9), int(digits) if digits else 0, s)


def sort_by_sv(df):
    """Rows of a table ordered by :func:`sv_sort_key` of its ``sv`` column (the paper's tables).

    Parameters
    ----------
    df : pandas.DataFrame
        A table with an ``sv`` column.

    Returns
    -------
    pandas.DataFrame
        The rows in GPS, GLONASS, QZSS, BeiDou, Galileo order, then by number (a stable
        sort), with a fresh 0..N-1 index.
    """
    keys = [sv_sort_key(s) for s in df["sv"]]
    order = sorted(range(len(keys)), key=keys.__getitem__)
    return df.iloc[order].reset_index(drop=True)


def svid_from_rinex_prn(constellation, prn):
    """RINEX satellite number -> Android svid (QZSS +192, SBAS +100)."""
    prn = np.asarray(prn, dtype=np.int64)
    c = np.asarray(constellation, dtype=str)
    return prn + np.where(c == "J", 192, 0) + np.where(c == "S", 100, 0)


def signal_from_carrier(constellation, carrier_hz):
    """Name the signal of each measurement from its system and carrier frequency.

    Parameters
    ----------
    constellation : array_like of str, shape (N,)
        One-letter system codes.
    carrier_hz : array_like of float, shape (N,)
        Reported carrier frequency.  GnssLogger versions before Android O left it
        empty; NaN is then taken as the system's L1-band signal (Android only
        reported L1/E1/G1/B1I measurements at that time).

    Returns
    -------
    signal : ndarray of object, shape (N,)
        Signal name, ``"unknown"`` where no known carrier is within tolerance.
    glo_channel : ndarray of float, shape (N,)
        GLONASS FDMA channel number k (NaN for other signals).
    """
    c = np.asarray(constellation, dtype=str)
    f = np.asarray(carrier_hz, dtype=np.float64)
    sig = np.full(c.shape, "unknown", dtype=object)
    glo_k = np.full(c.shape, np.nan)
    missing = np.isnan(f)
    default_l1 = {"G": "L1", "J": "L1", "S": "L1", "E": "E1", "C": "B1I", "R": "G1", "I": "L5"}
    for letter, table in _CDMA.items():
        m = c == letter
        if not m.any():
            continue
        for name, mhz in table.items():
            if name == "B2b":  # same carrier as B2I; a phone's B2 is B2I or B2a
                continue
            hit = m & (np.abs(f - mhz * _MHZ) < _CDMA_TOL_HZ)
            sig[hit] = name
        sig[m & missing] = default_l1[letter]
    m = c == "R"
    for name, base, step in _GLO_FDMA:
        k = np.rint((f - base * _MHZ) / (step * _MHZ))
        hit = m & (np.abs(f - (base + k * step) * _MHZ) < _FDMA_TOL_HZ) & (k >= -7) & (k <= 6)
        sig[hit] = name
        glo_k[hit] = k[hit]
    return sig, glo_k


# signal -> RINEX 3 band digit: the inverse of _RINEX_BAND, plus BeiDou B2b (band 7 with
# attribute D/P/Z, the special case of signal_from_rinex_code)
_RINEX_DIGIT = {sys_: {sig: band for band, sig in m.items()} for sys_, m in _RINEX_BAND.items()}
_RINEX_DIGIT["C"]["B2b"] = "7"


def rinex_band(system, signal):
    """The RINEX 3 band digit of a signal (``"G", "L5"`` -> ``"5"``), or None if it has none.

    The inverse of :func:`signal_from_rinex_code` (which reads the attribute as well:
    BeiDou band 7 is B2I with attribute I/Q/X and B2b with D/P/Z).

    Parameters
    ----------
    system : str
        System letter (``G R E C J S I``).
    signal : str
        Signal name as :func:`signal_from_carrier` gives it.

    Returns
    -------
    str or None
    """
    return _RINEX_DIGIT.get(system, {}).get(signal)


def signal_from_rinex_code(system, code):
    """RINEX 3 system letter and band+attribute (``"1C"``, ``"5Q"``) -> signal name.

    Raises
    ------
    InputFormatError
        For a band the system does not transmit.
    """
    band, attr = code[0], code[1:2]
    if system == "C":
        if band == "1" and attr in ("I", "Q"):  # RINEX 3.02 wrote B1I as band 1
            return "B1I"
        if band == "7" and attr in ("D", "P", "Z"):
            return "B2b"
    try:
        return _RINEX_BAND[system][band]
    except KeyError:
        raise InputFormatError(f"unknown RINEX signal {system} {code!r}") from None


def carrier_frequency_hz(constellation, signal, glo_channel=None):
    """Nominal carrier frequency of a signal, in Hz.

    Parameters
    ----------
    constellation : str
    signal : str
    glo_channel : int, optional
        GLONASS FDMA channel k, needed for ``G1`` and ``G2``.

    Returns
    -------
    float
        NaN for GLONASS FDMA without a channel number.
    """
    for name, base, step in _GLO_FDMA:
        if constellation == "R" and signal == name:
            if glo_channel is None or not np.isfinite(glo_channel):
                return float("nan")
            return (base + glo_channel * step) * _MHZ
    try:
        return _CDMA[constellation][signal] * _MHZ
    except KeyError:
        raise InputFormatError(f"unknown signal {constellation} {signal!r}") from None
