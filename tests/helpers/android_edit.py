"""Small GnssLogger logs written by the tests from real (or shipped) logs.

Plain text handling, independent of gisvis's reader: a log is a list of lines; the
``# Raw,`` header names the columns; an epoch is a run of ``Raw`` lines with the same
``TimeNanos``.
"""

from __future__ import annotations

import gzip
from pathlib import Path

#: Android ConstellationType -> the letter gisvis names satellites with.
LETTERS = {"1": "G", "2": "S", "3": "R", "4": "J", "5": "C", "6": "E", "7": "I"}


def read_lines(path) -> list[str]:
    """The lines of a plain or gzip log (no line ends)."""
    data = Path(path).read_bytes()
    if data[:2] == b"\x1f\x8b":
        data = gzip.decompress(data)
    return data.decode("utf-8").splitlines()


def write_lines(path, lines) -> Path:
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return Path(path)


def raw_columns(lines) -> list[str]:
    """Column names of the ``Raw`` records (the record tag first)."""
    for ln in lines:
        if ln.startswith("# Raw,"):
            return [c.strip() for c in ln[2:].split(",")]
    raise AssertionError("no '# Raw,' header")


def raw_records(lines):
    """``(line index, epoch number, fields)`` of every Raw line, epochs numbered in file order."""
    cols = raw_columns(lines)
    it = cols.index("TimeNanos")
    out, last, ep = [], None, -1
    for i, ln in enumerate(lines):
        if ln.startswith("Raw,"):
            f = ln.split(",")
            if f[it] != last:
                ep += 1
                last = f[it]
            out.append((i, ep, f))
    return out


def edit_raw(lines, column, value_of):
    """A copy of ``lines`` whose Raw ``column`` is ``value_of(epoch, fields)`` (None: unchanged)."""
    cols = raw_columns(lines)
    k = cols.index(column)
    out = list(lines)
    for i, ep, f in raw_records(lines):
        v = value_of(ep, f)
        if v is not None:
            g = list(f)
            g[k] = str(v)
            out[i] = ",".join(g)
    return out


def constellation_of(lines, fields) -> str:
    return LETTERS.get(fields[raw_columns(lines).index("ConstellationType")], "?")
