"""Shared argument checks of the public functions (raise :class:`ParameterError`)."""

from __future__ import annotations

import math

from gisvis.errors import ParameterError


def finite(name, v, *, positive=False, nonneg=False) -> float:
    """``float(v)``, which must be finite (and ``> 0`` / ``>= 0`` when asked)."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number, got {v!r}") from None
    if not math.isfinite(f) or (positive and f <= 0) or (nonneg and f < 0):
        cond = " > 0" if positive else (" >= 0" if nonneg else "")
        raise ParameterError(f"{name} must be a finite number{cond}, got {v!r}")
    return f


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
