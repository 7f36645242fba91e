"""numba kernel of :mod:`gisvis.skymask.compact`: Douglas-Peucker on star-shaped rings."""

from __future__ import annotations

import numpy as np
from numba import prange

from gisvis._jit import jit


@jit(inline="always")
def _seg_dist2(px, py, ax, ay, bx, by):
    """Squared distance from (px, py) to the segment (a, b)."""
    dx = bx - ax
    dy = by - ay
    l2 = dx * dx + dy * dy
    t = 0.0
    if l2 > 0.0:
        t = ((px - ax) * dx + (py - ay) * dy) / l2
        t = min(max(t, 0.0), 1.0)
    qx = ax + t * dx - px
    qy = ay + t * dy - py
    return qx * qx + qy * qy


@jit
def _dp_ring(x, y, tol2, n_anchor, keep, stack):
    """Mark in ``keep`` the vertices of one closed ring that Douglas-Peucker keeps.

    ``n_anchor`` vertices spread evenly round the ring are always kept, and
    each span between two of them is simplified on its own, so every kept
    vertex lies within ``sqrt(tol2)`` of the dropped stretch it stands for.
    """
    m = x.shape[0]
    for a in range(n_anchor):
        keep[(a * m) // n_anchor] = True
    for a in range(n_anchor):
        i0 = (a * m) // n_anchor
        i1 = ((a + 1) * m) // n_anchor if a + 1 < n_anchor else m  # m is vertex 0 again
        top = 0
        stack[0, 0] = i0
        stack[0, 1] = i1
        top = 1
        while top > 0:
            top -= 1
            lo = stack[top, 0]
            hi = stack[top, 1]
            if hi - lo < 2:
                continue
            ax, ay = x[lo % m], y[lo % m]
            bx, by = x[hi % m], y[hi % m]
            best = -1.0
            bi = -1
            for k in range(lo + 1, hi):
                d2 = _seg_dist2(x[k], y[k], ax, ay, bx, by)
                if d2 > best:
                    best = d2
                    bi = k
            if best > tol2:
                keep[bi] = True
                stack[top, 0] = lo
                stack[top, 1] = bi
                stack[top + 1, 0] = bi
                stack[top + 1, 1] = hi
                top += 2


@jit(parallel=True)
def simplify_rings(x, y, rows, tol, n_anchor):
    """Vertices kept of the rings ``x[i], y[i]`` for ``i`` in ``rows``: (n, m) bool."""
    n, m = x.shape
    keep = np.zeros((n, m), dtype=np.bool_)
    tol2 = tol * tol
    for j in prange(rows.shape[0]):
        i = rows[j]
        stack = np.empty((m + 2, 2), dtype=np.int64)
        _dp_ring(x[i], y[i], tol2, n_anchor, keep[i], stack)
    return keep


@jit(parallel=True)
def svf_and_share(el, w):
    """Sky view factor (solid angle) and share of ``el > 0`` of each row, NaN left out.

    ``w``: each azimuth's weight; a row without a known sample gives NaN, NaN.
    """
    n, m = el.shape
    svf = np.empty(n)
    share = np.empty(n)
    to_rad = np.pi / 180.0
    for i in prange(n):
        sw = 0.0
        sf = 0.0
        so = 0.0
        for k in range(m):
            e = el[i, k]
            if np.isnan(e):
                continue
            sw += w[k]
            ec = min(max(e, 0.0), 90.0)
            sf += w[k] * (1.0 - np.sin(ec * to_rad))
            if e > 0.0:
                so += w[k]
        if sw > 0.0:
            svf[i] = sf / sw
            share[i] = so / sw
        else:
            svf[i] = np.nan
            share[i] = np.nan
    return svf, share
