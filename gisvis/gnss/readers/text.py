"""Reading GNSS text files, plain or gzip-compressed (layer 4, the readers' input).

Every reader of :mod:`gisvis.gnss.readers` and the format sniffing of
:func:`gisvis.gnss.observables.compute_observables` open their files through these
functions, so a ``.gz`` file reads like the plain one everywhere.

Compression is recognised by content (the gzip magic bytes ``1f 8b``), never
by the file name, so ``gnss_log.txt.gz``, ``BRDC00IGS_R_...rnx.gz`` and a
renamed file all read the same.
"""

from __future__ import annotations

import gzip
import math
import zlib
from pathlib import Path

from gisvis.errors import InputFormatError, InputNotFoundError

__all__ = ["is_gzip", "is_gzip_file", "read_bytes", "open_text", "head_bytes", "logical_suffix",
           "civil_epoch_s", "SKIP_HINT"]

_GZIP_MAGIC = b"\x1f\x8b"
_UTF8_BOM = b"\xef\xbb\xbf"
#: Appended to a record's error with ``on_bad_lines="error"``: the option that changes it.
SKIP_HINT = " (on_bad_lines='skip' leaves such {what} out)"


def is_gzip(raw: bytes) -> bool:
    """Whether ``raw`` starts with the gzip magic bytes.

    Parameters
    ----------
    raw : bytes
        The start of a file (two bytes are enough).

    Returns
    -------
    bool
    """
    return raw[:2] == _GZIP_MAGIC


def is_gzip_file(path) -> bool:
    """Whether the file at ``path`` is gzip-compressed (by its first two bytes).

    Parameters
    ----------
    path : path-like

    Returns
    -------
    bool
    """
    with open(path, "rb") as f:
        return is_gzip(f.read(2))


def _check(path, what):
    path = Path(path)
    if not path.is_file():
        raise InputNotFoundError(f"{what} not found: {path}")
    return path


def read_bytes(path, *, what: str = "file") -> bytes:
    """The whole content of ``path``, inflated when it is gzip.

    Parameters
    ----------
    path : path-like
    what : str
        What the file is, for the error message (``"GnssLogger log"``).

    Returns
    -------
    bytes

    Raises
    ------
    InputNotFoundError
        ``path`` is not a file (the message starts with ``what``).
    InputFormatError
        A gzip file that cannot be inflated (truncated or corrupt).
    """
    path = _check(path, what)
    raw = path.read_bytes()
    if is_gzip(raw):
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError, zlib.error) as exc:
            raise InputFormatError(f"{path}: corrupt or truncated gzip file ({exc})") from None
    return raw


def open_text(path, *, what: str = "file", encoding: str = "ascii", errors: str = "replace") -> str:
    """The text of ``path`` (plain or gzip), decoded.

    Parameters
    ----------
    path : path-like
    what : str
        What the file is, for the error message.
    encoding, errors : str
        As in :meth:`bytes.decode`.  With ``errors="strict"`` an undecodable byte raises
        InputFormatError naming the file, instead of UnicodeDecodeError.

    Returns
    -------
    str
        The text, without a leading UTF-8 byte-order mark.

    Raises
    ------
    InputNotFoundError
        ``path`` is not a file.
    InputFormatError
        A corrupt gzip file, or undecodable bytes with ``errors="strict"``.
    """
    raw = read_bytes(path, what=what)
    raw = raw.removeprefix(_UTF8_BOM)  # an editor's byte-order mark is not part of the format
    try:
        return raw.decode(encoding, errors=errors)
    except UnicodeDecodeError as exc:
        raise InputFormatError(f"{path}: not an {encoding.upper()} text file ({exc})") from None


def head_bytes(path, n: int = 65536) -> bytes:
    """Up to ``n`` leading bytes of the (inflated) content, for content sniffing.

    Parameters
    ----------
    path : path-like
    n : int
        How many bytes at most.

    Returns
    -------
    bytes

    Raises
    ------
    InputFormatError
        A corrupt or truncated gzip file.
    """
    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(max(n, 2))
    if not is_gzip(head):
        return head[:n]
    try:
        with gzip.open(path, "rb") as g:
            return g.read(n)
    except (OSError, EOFError, zlib.error) as exc:
        raise InputFormatError(f"{path}: corrupt or truncated gzip file ({exc})") from None


def logical_suffix(path) -> str:
    """Lower-case extension with a trailing ``.gz`` removed (``x.txt.gz`` -> ``.txt``).

    Parameters
    ----------
    path : path-like

    Returns
    -------
    str
        The extension with its dot, ``""`` when there is none.
    """
    p = Path(path)
    if p.suffix.lower() == ".gz":
        p = p.with_suffix("")
    return p.suffix.lower()


def civil_epoch_s(where: str, year, month, day, hour, minute, second) -> float:
    """Seconds since 1980-01-06 of a file's civil epoch, after checking every field.

    The readers' one gate for epoch fields: a year outside 1980-2200, a month, day,
    hour or minute out of range, or a NaN/inf/negative second would otherwise become
    a time no later step can use (or an OverflowError).

    Parameters
    ----------
    where : str
        ``"path:line"`` for the message.
    year, month, day, hour, minute : int
    second : float

    Returns
    -------
    float
        As :func:`gisvis.gnss.timesys.civil_to_seconds` (no leap seconds added).

    Raises
    ------
    InputFormatError
        A field out of range; the message starts with ``where``.
    """
    from gisvis.gnss.timesys import civil_to_seconds

    ok = (1980 <= year <= 2200 and 1 <= month <= 12 and 1 <= day <= 31 and 0 <= hour <= 24
          and 0 <= minute <= 60 and math.isfinite(second) and 0 <= second <= 61)
    if not ok:
        raise InputFormatError(f"{where}: epoch {year} {month} {day} {hour} {minute} {second} "
                               "out of range")
    return float(civil_to_seconds(year, month, day, hour, minute, second))
