"""Shared argument checks of the public functions (raise :class:`ParameterError`)."""

from __future__ import annotations

import math

from .errors import ParameterError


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
