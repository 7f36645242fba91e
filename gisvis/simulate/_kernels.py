"""Numba kernels of the simulator: exact DSM ray casting and the wall-reflection search.

The DSM is a field of flat-topped square cells with vertical walls (as in
:mod:`gisvis.horizon.sweep`).  Grid coordinates: column ``u = (x - x0) / res``,
row ``v = (y_top - y) / res``.  A ray is given by its start point, a unit
horizontal direction ``(dx, dy)`` in map axes and its slope ``dz/ds`` per
horizontal metre.  Cells are visited exactly (Amanatides-Woo).  A crossed
cell blocks when its top is above the lowest ray height inside it (the entry
point of a rising ray, the exit point of a falling one).  Nodata cells are
transparent; leaving the DSM means open sky.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from gisvis._jit import jit

# Facet table columns: axis (0: wall on a vertical grid line x = c, 1: on a
# horizontal grid line y = c), c, along-wall extent a0 < a1 (y for axis 0,
# x for axis 1), normal sign (+1 / -1 along the axis, pointing to the lower
# cell), z_low, z_high.
F_AXIS, F_C, F_A0, F_A1, F_SIGN, F_ZLO, F_ZHI = range(7)
N_FACET = 7
_BIG = 1e300


@jit(inline="always")
def _dda_axis(pos, cell, d, res):
    """Grid-walk setup along one axis: (cell step, distance to the first cell edge,
    distance between edges); ``d`` is the ray direction along that axis."""
    if d > 0.0:
        return 1, ((cell + 1) - pos) * res / d, res / d
    if d < 0.0:
        return -1, (pos - cell) * res / -d, res / -d
    return 0, _BIG, _BIG


@jit
def ray_blocked(dsm, x0, y_top, res, ox, oy, oz, dx, dy, slope, max_s, zmax, skip_first):
    """True if the ray from ``(ox, oy, oz)`` is blocked within horizontal range ``max_s``.

    ``skip_first`` skips the start cell (the observer's own cell).  The ray
    stops at horizontal distance ``max_s`` (cells entered at or beyond it are
    not tested), when it leaves the grid, or when a rising ray is above
    ``zmax`` (the DSM maximum).
    """
    nrow, ncol = dsm.shape
    u = (ox - x0) / res
    v = (y_top - oy) / res
    du = dx
    dv = -dy
    c = int(math.floor(u))
    r = int(math.floor(v))
    step_c, t_c, dt_c = _dda_axis(u, c, du, res)
    step_r, t_r, dt_r = _dda_axis(v, r, dv, res)
    t_in = 0.0
    first = True
    while True:
        if r < 0 or r >= nrow or c < 0 or c >= ncol:
            return False
        if t_in >= max_s:
            return False
        t_out = min(t_c, t_r)
        if not (first and skip_first):
            top = dsm[r, c]
            if top == top:  # not NaN
                s_low = t_in if slope >= 0.0 else min(t_out, max_s)
                if top > oz + slope * s_low:
                    return True
        first = False
        if slope >= 0.0 and oz + slope * t_in > zmax:
            return False
        if t_c < t_r:
            t_in = t_c
            t_c += dt_c
            c += step_c
        else:
            t_in = t_r
            t_r += dt_r
            r += step_r
    return False


@jit(parallel=True)
def los_batch(dsm, x0, y_top, res, ox, oy, oz, ux, uy, uz, zmax):
    """Direct line-of-sight test per row: ``True`` = visible (not blocked).

    ``ux, uy, uz``: unit vectors towards the satellites (map axes, up).
    """
    n = ox.shape[0]
    out = np.zeros(n, np.bool_)
    for j in prange(n):
        h = math.hypot(ux[j], uy[j])
        if uz[j] <= 0.0:
            out[j] = False
            continue
        if h < 1e-12:
            out[j] = True  # zenith: nothing above the own cell can block
            continue
        out[j] = not ray_blocked(dsm, x0, y_top, res, ox[j], oy[j], oz[j], ux[j] / h, uy[j] / h,
                                 uz[j] / h, _BIG, zmax, True)
    return out


@jit
def _leg_clear(dsm, x0, y_top, res, px, py, pz, rx, ry, rz, zmax):
    """Receiver -> reflection point: no cell between them rises above the segment."""
    ddx = rx - px
    ddy = ry - py
    L = math.hypot(ddx, ddy)
    if L < 1e-9:
        return True
    return not ray_blocked(dsm, x0, y_top, res, px, py, pz, ddx / L, ddy / L, (rz - pz) / L,
                           L - 1e-7, zmax, True)


@jit(parallel=True)
def reflect_batch(dsm, x0, y_top, res, facets, ox, oy, oz, ux, uy, uz, max_dist, zmax):
    """Image-method search of single specular wall reflections, per row.

    For every facet in front of the receiver and facing the satellite, the
    receiver is mirrored across the facet plane; the path satellite ->
    reflection point -> receiver exists when the point falls on the facet
    (within its extent and height) and both legs are unobstructed.  The
    satellite is at infinity (plane wave), so the extra path is exactly
    ``2 d (u . n)`` with ``d`` the receiver's distance to the plane.

    Returns
    -------
    extra_m : (n,) float64, NaN where no path exists (shortest extra path kept)
    refl : (n, 3) float64, reflection point (x, y, z)
    facet : (n,) int64, facet row (-1: none)
    """
    n = ox.shape[0]
    nf = facets.shape[0]
    extra = np.full(n, np.nan)
    refl = np.full((n, 3), np.nan)
    fidx = np.full(n, -1, np.int64)
    for j in prange(n):
        if uz[j] <= 0.0:
            continue
        best = _BIG
        hx = math.hypot(ux[j], uy[j])
        for f in range(nf):
            axis = facets[f, F_AXIS]
            cpl = facets[f, F_C]
            sgn = facets[f, F_SIGN]
            if axis < 0.5:
                d = (ox[j] - cpl) * sgn
                un = ux[j] * sgn
            else:
                d = (oy[j] - cpl) * sgn
                un = uy[j] * sgn
            if d <= 0.0 or un <= 1e-12 or d > max_dist:
                continue
            ex = 2.0 * d * un
            if ex >= best:
                continue
            # R = P - 2 d n + (d / un) u
            s = d / un
            if axis < 0.5:
                rx = cpl
                ry = oy[j] + s * uy[j]
                along = ry
                off = abs(ry - oy[j])
            else:
                ry = cpl
                rx = ox[j] + s * ux[j]
                along = rx
                off = abs(rx - ox[j])
            if along < facets[f, F_A0] or along > facets[f, F_A1]:
                continue
            if math.hypot(d, off) > max_dist:
                continue
            rz = oz[j] + s * uz[j]
            if rz < facets[f, F_ZLO] or rz > facets[f, F_ZHI]:
                continue
            if not _leg_clear(dsm, x0, y_top, res, ox[j], oy[j], oz[j], rx, ry, rz, zmax):
                continue
            # Leg to the satellite, from just in front of the wall.
            sx = rx + (1e-6 * sgn if axis < 0.5 else 0.0)
            sy = ry + (1e-6 * sgn if axis >= 0.5 else 0.0)
            if hx > 1e-12 and ray_blocked(dsm, x0, y_top, res, sx, sy, rz, ux[j] / hx, uy[j] / hx,
                                          uz[j] / hx, _BIG, zmax, False):
                continue
            best = ex
            extra[j] = ex
            refl[j, 0] = rx
            refl[j, 1] = ry
            refl[j, 2] = rz
            fidx[j] = f
    return extra, refl, fidx
