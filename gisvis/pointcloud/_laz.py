"""What a LAS/LAZ file claims, checked against what it is, before anything is decompressed.

lazrs trusts the file: a chunk table whose count field is garbage (1,524 bytes duplicated
in the middle of a real AHN3 tile shifts the table, so its offset points into compressed
data) makes it reserve ~32 GB and abort the process, which no ``except`` can catch.  So the
reader first reads the header and the LAZ chunk table itself -- a few hundred bytes -- and
checks them against the file's real size:

* scales finite within 1e-12..1e3, offsets finite within +-1e10 (else every coordinate
  is NaN, inf or 1e300-scale nonsense);
* uncompressed LAS: the point records fill exactly the bytes between the point data and
  the end of the file (or the first EVLR): no more, no fewer than the header says;
* LAZ: the chunk table offset lies inside the file, its version is 0, its chunk count is
  what the point count and chunk size imply (fixed chunks) or at most one per point and per
  compressed byte (variable chunks); only then is the table decoded (lazrs, bounded now),
  and its byte counts must add up to the compressed data, its point counts to the header's;
* the whole cloud held in memory (x, y, z as float64, class and return number) must fit a
  memory budget (75 % of physical memory) -- callers that stream (``iter_point_chunks``)
  skip this one.

Decompression itself then runs in bounded chunks (laspy's ``chunk_iterator``).  Every
failure is an :class:`~gisvis.errors.InputFormatError` naming the file and what disagrees.
"""

from __future__ import annotations

import logging
import math
import os
import struct
from contextlib import contextmanager

import numpy as np

from gisvis.errors import InputFormatError

# Bytes the reader holds per point: x, y, z float64 plus classification and return number.
BYTES_PER_POINT = 3 * 8 + 2
_BUDGET_FRACTION = 0.75
_LASZIP_VLR = ("laszip encoded", 22204)
_VARIABLE_CHUNKS = 0xFFFFFFFF
_MIN_SCALE, _MAX_SCALE, _MAX_OFFSET = 1e-12, 1e3, 1e10
# lazrs reports some corrupt input as a Rust panic, and pyo3's PanicException derives from
# BaseException, not Exception: readers catch BaseException and re-raise only these.
NOT_OURS = (KeyboardInterrupt, SystemExit, GeneratorExit)


def memory_budget_bytes() -> int:
    """Bytes a whole-file read may use: 75 % of physical memory (1 GiB if unknown)."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        total = 4 << 30
    return int(total * _BUDGET_FRACTION)


def read_header(path):
    """The laspy header of ``path`` (no points read), or an InputFormatError."""
    import laspy

    try:
        with open(path, "rb") as f, quiet_laspy():
            return laspy.LasHeader.read_from(f)
    except NOT_OURS:
        raise
    except BaseException as exc:  # laspy raises LaspyException, ValueError, struct.error...
        raise InputFormatError(f"{path}: not a readable LAS/LAZ file ({exc})") from None


def check_layout(path, header, *, whole_read: bool) -> None:
    """Raise InputFormatError where ``header`` disagrees with the file ``path``.

    Parameters
    ----------
    path : pathlib.Path
        The LAS/LAZ file.
    header : laspy.LasHeader
        Its header (:func:`read_header`).
    whole_read : bool
        The caller holds every point at once: also check the memory budget.
    """
    _check_scales(path, header)
    n = int(header.point_count)
    size = os.path.getsize(path)
    start = int(header.offset_to_point_data)
    if start > size:
        raise InputFormatError(
            f"{path}: the header puts the point data at byte {start}, the file has only "
            f"{size} bytes (truncated)")
    if n == 0:
        return
    if header.are_points_compressed:
        _check_laz(path, header, n, start, size)
    else:
        _check_las(path, header, n, start, size)
    if whole_read:
        need = n * BYTES_PER_POINT
        budget = memory_budget_bytes()
        if need > budget:
            raise InputFormatError(
                f"{path}: the header claims {n} points, {need / 2**30:.1f} GiB in memory, "
                f"over the {budget / 2**30:.1f} GiB budget; read a window (bounds=, "
                f"--bounds) or stream it (iter_point_chunks, gisvis dem build --streamed)")


def _check_scales(path, header):
    scales = np.asarray(header.scales, dtype=np.float64)
    offsets = np.asarray(header.offsets, dtype=np.float64)
    # Real files use scales of 1e-9..1 and offsets within the Earth's coordinates; far
    # beyond those the coordinates are inf or 1e300-scale nonsense.
    if not (np.all(np.isfinite(scales)) and np.all((np.abs(scales) >= _MIN_SCALE)
                                                    & (np.abs(scales) <= _MAX_SCALE))):
        raise InputFormatError(
            f"{path}: LAS header scale factors {scales.tolist()} are not finite numbers "
            f"between {_MIN_SCALE:g} and {_MAX_SCALE:g}; the file is corrupt")
    if not (np.all(np.isfinite(offsets)) and np.all(np.abs(offsets) <= _MAX_OFFSET)):
        raise InputFormatError(
            f"{path}: LAS header offsets {offsets.tolist()} are not finite numbers within "
            f"+-{_MAX_OFFSET:g}; the file is corrupt")


def _data_end(header, size):
    """End of the point records: the first EVLR (LAS 1.4) or the end of the file."""
    evlr = int(getattr(header, "start_of_first_evlr", 0) or 0)
    n_evlrs = int(getattr(header, "number_of_evlrs", 0) or 0)
    if n_evlrs > 0 and 0 < evlr <= size:
        return evlr
    return size


def _check_las(path, header, n, start, size):
    record = int(header.point_format.size)
    end = _data_end(header, size)
    have = max(end - start, 0) // record
    if have < n:
        raise InputFormatError(
            f"{path}: LAS file is truncated: header says {n} points "
            f"({n * record} bytes), the data holds {have} whole points")
    if have > n:
        raise InputFormatError(
            f"{path}: the header point count disagrees with the data: header says {n} "
            f"points, the data holds {have}; the header is corrupt")


def _laz_vlr(path, header):
    import lazrs

    for vlr in header.vlrs:
        if (vlr.user_id, vlr.record_id) == _LASZIP_VLR:
            data = vlr.record_data_bytes() if hasattr(vlr, "record_data_bytes") else vlr.record_data
            try:
                vlr = lazrs.LazVlr(bytes(data))
                item_size = int(vlr.item_size())
            except NOT_OURS:
                raise
            except BaseException as exc:
                raise InputFormatError(f"{path}: corrupt LASzip VLR ({exc})") from None
            if item_size != int(header.point_format.size):
                # (a zero item size made lazrs divide by zero)
                raise InputFormatError(
                    f"{path}: corrupt LASzip VLR: its items make {item_size}-byte points, "
                    f"the header says {int(header.point_format.size)}")
            return vlr
    raise InputFormatError(f"{path}: compressed points but no LASzip VLR; the file is corrupt")


def _check_laz(path, header, n, start, size):
    import lazrs

    vlr = _laz_vlr(path, header)
    with open(path, "rb") as f:
        f.seek(start)
        raw = f.read(8)
        if len(raw) < 8:
            raise InputFormatError(f"{path}: LAZ file is truncated before its point data")
        table_at = struct.unpack("<q", raw)[0]
        if table_at == -1:  # written streaming: the offset is in the last 8 bytes
            f.seek(max(size - 8, 0))
            table_at = struct.unpack("<q", f.read(8))[0]
        first = start + 8
        if not first <= table_at <= size - 8:
            raise InputFormatError(
                f"{path}: LAZ chunk table offset {table_at} lies outside the compressed "
                f"data (bytes {first}..{size - 8}); the file is truncated or corrupt")
        f.seek(table_at)
        version, n_chunks = struct.unpack("<II", f.read(8))
        data_bytes = table_at - first
        chunk = int(vlr.chunk_size())
        if chunk == _VARIABLE_CHUNKS:
            ok = 1 <= n_chunks <= min(n, max(data_bytes, 1))
            want = f"between 1 and {min(n, data_bytes)}"
        else:
            ok = chunk > 0 and n_chunks == math.ceil(n / chunk)
            want = str(math.ceil(n / chunk)) if chunk > 0 else "a positive chunk size"
        if version != 0 or not ok:
            raise InputFormatError(
                f"{path}: LAZ chunk table is corrupt (version {version}, {n_chunks} chunks "
                f"where {n} points in chunks of {chunk} need {want}); the file is corrupt or "
                "was edited")
        f.seek(table_at)
        try:
            table = lazrs.read_chunk_table_only(f, vlr)
        except NOT_OURS:
            raise
        except BaseException as exc:
            raise InputFormatError(f"{path}: LAZ chunk table cannot be decoded ({exc})") from None
    counts = np.array([c[0] for c in table], dtype=np.int64)
    nbytes = np.array([c[1] for c in table], dtype=np.int64)
    # (an empty last chunk, 0 points in 0 bytes, is what lazrs writes after a final
    # finish_current_chunk; harmless)
    if len(table) != n_chunks or np.any(nbytes < 0) or np.any((nbytes == 0) & (counts > 0)) \
            or int(nbytes.sum()) != data_bytes:
        raise InputFormatError(
            f"{path}: LAZ chunk table disagrees with the file: its {len(table)} chunks "
            f"hold {int(nbytes.sum())} bytes, the compressed data is {data_bytes} bytes")
    if chunk == _VARIABLE_CHUNKS and int(counts.sum()) != n:
        raise InputFormatError(
            f"{path}: the header point count disagrees with the data: header says {n} "
            f"points, the LAZ chunks hold {int(counts.sum())}")


class _DemoteToDebug(logging.Filter):
    """laspy logs what it then raises (``ERROR laspy.lasreader``); gisvis raises its own error
    for it, so those lines become DEBUG: seen with ``-v``, silent otherwise."""

    def filter(self, record):
        if record.levelno > logging.DEBUG:
            record.levelno, record.levelname = logging.DEBUG, "DEBUG"
        return logging.getLogger("laspy").isEnabledFor(logging.DEBUG)


@contextmanager
def quiet_laspy():
    """While inside, laspy's own log lines are DEBUG (see :class:`_DemoteToDebug`)."""
    loggers = [logging.getLogger(n) for n in ("laspy.lasreader", "laspy.copc", "laspy.header")]
    flt = _DemoteToDebug()
    for lg in loggers:
        lg.addFilter(flt)
    try:
        yield
    finally:
        for lg in loggers:
            lg.removeFilter(flt)
