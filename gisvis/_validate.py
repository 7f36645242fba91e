"""Argument checks of the public functions, written once (layer 1, core).

Every public function of gisvis checks its arguments through these helpers, so one kind
of mistake gives one kind of message everywhere, always a
:class:`~gisvis.errors.ParameterError` naming the parameter and the value given:

* :func:`finite` -- a finite real number (optionally ``> 0`` or ``>= 0``);
* :func:`positive` -- a finite number ``> 0`` (``None`` allowed when asked);
* :func:`in_range` -- a finite number in an interval;
* :func:`positive_int` -- an integer ``>= 1`` (or ``>= minimum``);
* :func:`one_of` -- one of a set of choices;
* :func:`existing_file` -- an input file that exists (an
  :class:`~gisvis.errors.InputNotFoundError`, which is also a ``FileNotFoundError``);
* :func:`sat_rows` -- the satellite-direction columns of a measurement table.

A bool is never accepted as a number (``True`` is almost always a slipped argument).
"""

from __future__ import annotations

import math
import numbers
from pathlib import Path

import numpy as np

from gisvis.errors import InputNotFoundError, ParameterError

__all__ = ["finite", "positive", "in_range", "positive_int", "one_of", "existing_file",
           "sat_rows"]


def finite(name, v, *, positive=False, nonneg=False) -> float:
    """``float(v)``, which must be a finite real number (and ``> 0`` / ``>= 0`` when asked).

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    v : object
        The value given: a Python or numpy real number (not a bool, not a string).
    positive, nonneg : bool
        Also require ``v > 0`` (resp. ``v >= 0``).

    Returns
    -------
    float

    Raises
    ------
    ParameterError
        ``"{name} must be a number, got ..."``, ``"... a finite number ..."``,
        ``"... a positive number ..."`` or ``"... a non-negative number ..."``.
    """
    if isinstance(v, (bool, np.bool_, str, bytes)):
        raise ParameterError(f"{name} must be a number, got {v!r}")
    try:
        f = float(v)  # Python and numpy reals, 0-d arrays
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number, got {v!r}") from None
    if positive and not (math.isfinite(f) and f > 0):
        raise ParameterError(f"{name} must be a positive number, got {v!r}")
    if nonneg and not (math.isfinite(f) and f >= 0):
        raise ParameterError(f"{name} must be a non-negative number, got {v!r}")
    if not math.isfinite(f):
        raise ParameterError(f"{name} must be a finite number, got {v!r}")
    return f


def positive(name, v, *, allow_none=False) -> float | None:
    """:func:`finite` with ``positive=True``; ``None`` passes through when ``allow_none``."""
    if v is None and allow_none:
        return None
    return finite(name, v, positive=True)


def in_range(name, v, lo, hi, *, lo_open=False, hi_open=False) -> float:
    """A finite number in ``[lo, hi]`` (an end excluded where ``lo_open`` / ``hi_open``).

    Raises
    ------
    ParameterError
        ``"{name} must be in [lo, hi), got ..."`` (brackets as the interval).
    """
    f = finite(name, v)
    low_ok = f > lo if lo_open else f >= lo
    high_ok = f < hi if hi_open else f <= hi
    if not (low_ok and high_ok):
        raise ParameterError(f"{name} must be in {'(' if lo_open else '['}{lo:g}, {hi:g}"
                             f"{')' if hi_open else ']'}, got {v!r}")
    return f


def positive_int(name, v, *, minimum=1) -> int:
    """An integer (Python or numpy, not a bool) ``>= minimum``.

    Raises
    ------
    ParameterError
        ``"{name} must be a positive integer, got ..."`` (``minimum=1``), else
        ``"{name} must be an integer >= {minimum}, got ..."``.
    """
    if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < minimum:
        what = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
        raise ParameterError(f"{name} must be {what}, got {v!r}")
    return int(v)


def one_of(name, v, choices):
    """``v`` itself, which must be one of ``choices``.

    Raises
    ------
    ParameterError
        ``"{name} must be one of {choices}, got ..."``.
    """
    try:
        ok = v in choices
    except TypeError:  # unhashable value against a set
        ok = False
    if not ok:
        raise ParameterError(f"{name} must be one of {tuple(choices)}, got {v!r}")
    return v


def existing_file(path) -> Path:
    """``Path(path)``, which must be an existing file.

    Raises
    ------
    InputNotFoundError
        ``"{path}: no such file"``.
    """
    p = Path(path)
    if not p.is_file():
        raise InputNotFoundError(f"{p}: no such file")
    return p


def sat_rows(table, key, name):
    """Satellite directions of a measurement-like table: a copy of its columns
    ``key, sv, az_deg, el_deg``, ``sv`` as str, one row per ``(key, sv)``
    (the first).  ``name`` names the table in the error."""
    cols = [key, "sv", "az_deg", "el_deg"]
    miss = [c for c in cols if c not in table.columns]
    if miss:
        raise ParameterError(f"{name} lacks column(s) {miss}")
    t = table[cols].copy()
    t["sv"] = t["sv"].astype(str)
    return t.drop_duplicates([key, "sv"])
