"""Numba kernels of the horizon engine (private; see :mod:`gisvis.horizon.sweep`).

All kernels work in *cell units* of a north-up grid: ``u`` is the column
coordinate (``u = (x - x0) / res``), ``v`` the row coordinate
(``v = (y_top - y) / res``); cell ``(r, c)`` covers ``[c, c+1] x [r, r+1]``.
A ray at azimuth ``az`` (clockwise from grid north) moves by
``(du, dv) = (sin az, -cos az)`` per cell unit of horizontal distance.

Elevations are carried as tangents and compared without division
(``num > best_tan * d``), so the inner loops only divide when the maximum
changes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from gisvis._jit import jit

# Two cell-boundary crossings closer than this (cell units) are one corner.
CORNER_EPS = 1e-8
# Rays along a grid line (observer within LINE_EPS of it) are traced on both
# sides, nudged by LINE_NUDGE cells.
LINE_EPS = 1e-9
LINE_NUDGE = 1e-9
# Distances are clamped to this (metres) so an obstruction touching the
# observer reads ~90 degrees instead of dividing by zero.
MIN_DIST_M = 1e-9


@jit(inline="always")  # a few lines: inlined, no compile of its own
def _target(h, z0, d_in, d_out, a):
    """Best point of a flat cell top seen over distances [d_in, d_out].

    Returns ``(num, d)`` with ``tan(el) = num / d``.  Above the eye the nearest
    point wins; below it the farthest, unless Earth curvature (``a`` =
    (1 - k) / 2R) makes an interior distance ``sqrt((z0 - h) / a)`` best.
    """
    dh = h - z0
    if dh >= 0.0:
        d = d_in
    else:
        d = d_out
        if a > 0.0:
            ds = math.sqrt(-dh / a)
            if ds < d_out:
                d = ds if ds > d_in else d_in
    if d < MIN_DIST_M:
        d = MIN_DIST_M
    return dh - a * d * d, d


@jit(inline="always")  # a few lines: inlined, no compile of its own
def _setup_axis(p0, dp, n):
    """Amanatides-Woo set-up along one axis.

    Returns (cell, step, t_max, t_delta, t_leave) for start ``p0``, direction
    component ``dp`` and ``n`` cells along the axis.
    """
    cell = int(math.floor(p0))
    if cell >= n:
        cell = n - 1
    if cell < 0:
        cell = 0
    if dp > 0.0:
        return cell, 1, (cell + 1 - p0) / dp, 1.0 / dp, (n - p0) / dp
    if dp < 0.0:
        return cell, -1, (p0 - cell) / -dp, -1.0 / dp, p0 / -dp
    return cell, 0, np.inf, np.inf, np.inf


@jit(inline="always")
def _dda_step(c, r, sc, sr, tmx, tmy, tdx, tdy, corner):
    """One Amanatides-Woo step: ``(c, r, tmx, tmy)`` of the next cell, across
    the column line, the row line, or both at once at a ``corner``."""
    if corner:
        return c + sc, r + sr, tmx + tdx, tmy + tdy
    if tmx < tmy:
        return c + sc, r, tmx + tdx, tmy
    return c, r + sr, tmx, tmy + tdy


@jit(inline="always")  # inlined: called with literal True/False (two compiles else)
def _cell_slab(p0, dp, cell, strict):
    """Ray parameters ``(ta, tb)`` over which ``p0 + dp * t`` lies in
    ``[cell, cell + 1]`` (slab method).  For ``dp == 0`` all or nothing:
    ``(-inf, inf)`` when ``p0`` is in the slab (strictly inside if
    ``strict``), else the empty ``(inf, -inf)``."""
    if dp == 0.0:
        inside = (cell < p0 < cell + 1) if strict else (cell <= p0 <= cell + 1)
        return (-np.inf, np.inf) if inside else (np.inf, -np.inf)
    ta = (cell - p0) / dp
    tb = (cell + 1 - p0) / dp
    return (ta, tb) if ta <= tb else (tb, ta)


@jit
def _nan_on_ray(u0, v0, du, dv, t_end, nan_r, nan_c, n):
    """Does the ray (closed cells, observer's cells excluded) touch a listed cell?"""
    for i in range(n):
        ta, tb = _cell_slab(u0, du, nan_c[i], False)
        sa, sb = _cell_slab(v0, dv, nan_r[i], False)
        ta = ta if ta > sa else sa
        tb = tb if tb < sb else sb
        if ta < 0.0:
            ta = 0.0
        if tb > t_end:
            tb = t_end
        # Touched only within CORNER_EPS of the end: out (see _trace_core).
        if ta <= tb + CORNER_EPS and ta < t_end - CORNER_EPS and ta > CORNER_EPS:
            return True
    return False


@jit
def near_nan_cells(nan_r, nan_c, u0, v0, t_max, out_r, out_c):
    """Copy the nodata cells within ``t_max`` (cells) of the observer to ``out``.

    Returns their number, or -1 if more than ``out`` holds.
    """
    m = 0
    for i in range(nan_r.shape[0]):
        r = nan_r[i]
        c = nan_c[i]
        dx = c - u0 if c > u0 else (u0 - c - 1 if u0 > c + 1 else 0.0)
        dy = r - v0 if r > v0 else (v0 - r - 1 if v0 > r + 1 else 0.0)
        if dx * dx + dy * dy >= t_max * t_max:
            continue
        if m >= out_r.shape[0]:
            return -1
        out_r[m] = r
        out_c[m] = c
        m += 1
    return m


@jit
def trace_ray(dsm, u0, v0, z0, res, de, dn, t_max, dh_max, a, has_nan, nan_r, nan_c,
              n_nan):
    """Exact horizon of one ray by cell-by-cell traversal (Amanatides-Woo).

    :func:`_trace_core` without the per-ray suffix bound; see there.
    """
    dummy = np.zeros(1)
    return _trace_core(dsm, u0, v0, z0, res, de, dn, t_max, dh_max, a, has_nan, nan_r, nan_c,
                       n_nan, np.zeros((1, 1)), 0, dummy, dummy, dummy, -1.0)


@jit
def ray_block_suffix(sbm, sshift, u0, v0, du, dv, t_end, z0, res, s_t, s_m, s_u):
    """Exact bounds of what lies ahead on a ray, from block maxima.

    The ray from ``(u0, v0)`` (cell units) is walked over the grid of
    ``2**sshift`` square blocks whose maximum heights (nodata ignored) are
    ``sbm``.  Entry ``j`` gets the block's exit distance ``s_t[j]`` (cells),
    its maximum height ``s_m[j]`` (blocks touched only at a corner are folded
    into the entry before them) and ``s_u[j]``, an upper bound of tan(el) of
    any cell top in entries ``j, j+1, ...`` (each block at its own nearest,
    or below the eye farthest, distance).  Returns the number of entries
    (-1 if the scratch arrays are too short).
    """
    nbr, nbc = sbm.shape
    bs = float(1 << sshift)
    c, sc, tmx, tdx, _ = _setup_axis(u0 / bs, du, nbc)
    r, sr, tmy, tdy, _ = _setup_axis(v0 / bs, dv, nbr)
    tb_end = t_end / bs
    n = 0
    cap = s_t.shape[0]
    while True:
        if n >= cap:
            return -1
        t_out = tmx if tmx < tmy else tmy
        m = sbm[r, c]
        corner = abs(tmx - tmy) <= 1e-6  # generous: extra blocks only loosen
        if corner and t_out < tb_end:
            for k in range(2):
                rr = r if k == 0 else r + sr
                cc = c + sc if k == 0 else c
                if 0 <= rr < nbr and 0 <= cc < nbc and sbm[rr, cc] > m:
                    m = sbm[rr, cc]
        s_m[n] = m
        s_t[n] = t_out * bs
        n += 1
        if t_out >= tb_end:
            break
        c, r, tmx, tmy = _dda_step(c, r, sc, sr, tmx, tmy, tdx, tdy, corner)
        if r < 0 or r >= nbr or c < 0 or c >= nbc:
            break
    nxt = -np.inf
    for j in range(n - 1, -1, -1):
        dh = s_m[j] - z0
        # Cells of entry j lie at t in [s_t[j-1], s_t[j]] (slack for rounding).
        if dh == -np.inf:
            v = -np.inf
        elif dh > 0.0:
            d = ((s_t[j - 1] if j > 0 else 0.0) - 1e-6) * res
            v = dh / d if d > 0.0 else np.inf
        else:
            v = dh / ((s_t[j] + 1e-6) * res)
        if v != np.inf and v != -np.inf:
            v = v + 1e-12 * abs(v)  # head-room for rounding: never exit on a tie
        nxt = v if v > nxt else nxt
        s_u[j] = nxt
    return n


@jit
def _ray_seed(dsm, u0, v0, du, dv, z0, res, t_seed, t_end, a):
    """A lower bound of a ray's horizon from cells near ``t_seed`` (cells) on it.

    The cells holding the ray points at ``t_seed - 0.5, t_seed, t_seed + 0.5``
    are evaluated as the traversal does (their interval from the slab
    method, not the traversal's sums, hence rounding ~1e-13) and the best
    value is lowered by a relative 1e-9 (+1e-15): strictly below what the
    traversal will compute for that cell, so that the traversal, started
    from it, still meets and picks every cell it would pick unseeded (same
    ties).  Slivers (< 1e-6 cells of ray), corner touches, the observer's
    cells and nodata are not used.  ``-inf`` if no cell qualifies.
    """
    nrow, ncol = dsm.shape
    best = -np.inf
    for j in range(3):
        t = t_seed + 0.5 * (j - 1)
        if t <= 1e-3 or t >= t_end:
            continue
        c = int(math.floor(u0 + du * t))
        r = int(math.floor(v0 + dv * t))
        if r < 0 or r >= nrow or c < 0 or c >= ncol:
            continue
        h = dsm[r, c]
        if h != h:
            continue
        ta, tb = _cell_slab(u0, du, c, True)
        sa, sb = _cell_slab(v0, dv, r, True)
        ti = max(0.0, ta, sa)
        to = min(t_end, tb, sb)
        if ti <= 1e-6 or to - ti < 1e-6:
            continue
        num, d = _target(h, z0, ti * res, to * res, a)
        v = num / d
        if v > best:
            best = v
    if best > -np.inf:
        best = best - (1e-9 * abs(best) + 1e-15)
    return best


@jit(inline="always")
def _side_cells(dsm, r, c, sr, sc, z0, dc, a, evaluate, best, best_d, best_h):
    """The two side cells ``(r, c + sc)`` and ``(r + sr, c)`` that a ray
    touches at a cell corner ``dc`` metres away; with ``evaluate``, each
    in-grid one with data may raise the maximum (strictly).  Returns
    ``(best, best_d, best_h, nodata_seen)``."""
    nrow, ncol = dsm.shape
    nan_seen = False
    for k in range(2):
        rr = r if k == 0 else r + sr
        cc = c + sc if k == 0 else c
        if rr < 0 or rr >= nrow or cc < 0 or cc >= ncol:
            continue
        h = dsm[rr, cc]
        if h != h:
            nan_seen = True
        elif evaluate:
            num, d = _target(h, z0, dc, dc, a)
            if num > best * d:
                best = num / d
                best_d = d
                best_h = h
    return best, best_d, best_h, nan_seen


@jit
def _exit_corner(dsm, u0, v0, du, dv, z0, res, t_leave, a, best, best_d, best_h):
    """Side cells of a ray that leaves the DSM exactly through a cell corner.

    The traversal stops at the DSM's edge, but the in-grid side cell of such
    a corner is touched at the corner point (closed cells), at ``t_leave``
    (cells).  Evaluated independently of any early exit (two reads); being
    the farthest points, they win only strictly (ties keep nearer cells).
    Nodata there needs no flag: the ray leaves the DSM, so ``edge`` is set.
    """
    if du == 0.0 or dv == 0.0 or t_leave <= CORNER_EPS:
        return best, best_d, best_h
    cu = math.floor(u0 + du * t_leave + 0.5)
    cv = math.floor(v0 + dv * t_leave + 0.5)
    # A corner: both grid lines are crossed within CORNER_EPS of the exit.
    if abs((cu - u0) / du - t_leave) > CORNER_EPS or abs((cv - v0) / dv - t_leave) > CORNER_EPS:
        return best, best_d, best_h
    sc = 1 if du > 0.0 else -1
    sr = 1 if dv > 0.0 else -1
    c = int(cu) - 1 if sc > 0 else int(cu)  # the cell the ray leaves from
    r = int(cv) - 1 if sr > 0 else int(cv)
    best, best_d, best_h, _ = _side_cells(dsm, r, c, sr, sc, z0, t_leave * res, a, True, best,
                                          best_d, best_h)
    return best, best_d, best_h


@jit(inline="always")  # a call per ray costs ~10 %
def _chunk_exact(dsm, r0, c0, z0, res, m0, m1, tin, tout, drow, dcol, t_end, a, scan_only,
                 best, best_d, best_m, edge):
    """Per-entry traversal of one chunk with every check (range ends, DSM
    bounds, curvature).  Returns ``(best, best_d, best_m, edge, done)``;
    ``done``: the range ended inside the chunk, or (``scan_only``) nodata
    was met."""
    nrow, ncol = dsm.shape
    for m in range(m0, m1):
        t_i = tin[m]
        if t_i >= t_end - CORNER_EPS:
            return best, best_d, best_m, edge, True  # half-open range
        if t_i <= CORNER_EPS:
            continue
        r = r0 + drow[m]
        c = c0 + dcol[m]
        if r < 0 or r >= nrow or c < 0 or c >= ncol:
            continue
        h = dsm[r, c]
        if h != h:
            edge = True
            if scan_only:
                return best, best_d, best_m, edge, True
            continue
        if scan_only:
            continue
        t_o = tout[m] if tout[m] < t_end else t_end
        num, d = _target(h, z0, t_i * res, t_o * res, a)
        if num > best * d:
            best = num / d
            best_d = d
            best_m = m
    return best, best_d, best_m, edge, False


@jit(inline="always")
def _flat_entry(dsf, base, z0, m, d_near, d_far, doff, best, best_d, best_m, edge):
    """One flat-Earth entry ``m`` read at ``base + doff[m]``, with its
    entry/exit distances ``d_near``/``d_far`` (m): the step of
    :func:`_chunk_flat` and of the grid kernel's chunks wholly in range.
    Returns ``(best, best_d, best_m, edge)``."""
    h = dsf[np.uint64(base + doff[np.uint64(m)])]
    if h != h:
        return best, best_d, best_m, True
    dh = h - z0  # = _target's num for a == 0
    d = d_near if dh >= 0.0 else d_far  # both already loaded: a select, not a branch
    if dh > best * d:
        return dh / d, d, m, edge
    return best, best_d, best_m, edge


@jit(inline="always")
def _chunk_flat(dsf, base, z0, m0, m1, tin, tout, din, dout, doff, t_end, res, best, best_d,
                best_m, edge):
    """:func:`_chunk_exact` for flat Earth on entries ``m0:m1`` that start
    beyond ``CORNER_EPS`` and ``MIN_DIST_M``: cells entered before the range
    end lie inside the DSM, so they are read from the C-ordered ``dsf`` at
    ``base + doff[m]`` with no bounds test (``din``, ``dout``: ``tin``,
    ``tout`` in metres).  Same results and return value."""
    t_lim = t_end - CORNER_EPS
    d_end = t_end * res
    for m in range(m0, m1):
        mu = np.uint64(m)
        if tin[mu] >= t_lim:
            return best, best_d, best_m, edge, True
        best, best_d, best_m, edge = _flat_entry(
            dsf, base, z0, m, din[mu], dout[mu] if tout[mu] < t_end else d_end, doff, best,
            best_d, best_m, edge)
    return best, best_d, best_m, edge, False


@jit
def _trace_core(dsm, u0, v0, z0, res, de, dn, t_max, dh_max, a, has_nan, nan_r, nan_c,
                n_nan, sbm, sshift, s_t, s_m, s_u, t_seed):
    """Exact horizon of one ray by cell-by-cell traversal (Amanatides-Woo).

    Parameters are in cell units except ``z0``/``dh_max`` (metres) and ``res``
    (metres per cell).  ``de, dn`` are the east/north components of the unit
    direction, ``t_max`` the range in cells, ``dh_max`` = (max DSM height -
    z0) for the exact early exit, ``a`` the curvature coefficient (1/m).

    Returns ``(tan_el, dist_m, h, edge)``; ``tan_el = -inf`` when no cell was
    seen.  Cells containing the observer are skipped.  A ray through a cell
    corner also touches the two side cells at the corner point, also where
    it leaves the DSM through a corner (:func:`_exit_corner`).  The range is
    half-open: a cell touched only within ``CORNER_EPS`` of ``t_max`` (e.g.
    the side cells of a corner exactly at ``max_distance_m``) is out.

    With nodata in the DSM (``has_nan``), the rest of a ray stopped by the
    early exit must still be checked for nodata (``edge``): against the list
    ``nan_r[:n_nan], nan_c[:n_nan]`` of nodata cells in range when
    ``n_nan >= 0``, else by scanning on.

    With ``sshift > 0``, ``sbm`` holds the maximum height (nodata ignored) of
    each block of ``2**sshift`` cells: the early exit then uses the maximum
    of the blocks still ahead on the ray (:func:`ray_block_suffix`, scratch
    ``s_t, s_m``) instead of ``dh_max``, which stops rays much sooner on
    sloped ground (exact for the same reason); and where the rest of the
    current entry cannot beat the maximum but a later one might, the ray
    steps to the entry's last cell without reading the cells in between
    (each axis's crossing times are the same running sums, so every later
    ``t`` is bit-identical; nodata stepped over is found with the list,
    so this needs ``n_nan >= 0`` when ``has_nan``).

    ``t_seed > 0`` (cells) starts the maximum from :func:`_ray_seed` of the
    cells near that distance (a strict lower bound of a cell of this ray:
    same result, same ties); ``<= 0`` starts from ``-inf``.
    """
    nrow, ncol = dsm.shape
    du = de
    dv = -dn
    c, sc, tmx, tdx, tlx = _setup_axis(u0, du, ncol)
    r, sr, tmy, tdy, tly = _setup_axis(v0, dv, nrow)
    t_leave = tlx if tlx < tly else tly
    edge = t_leave < t_max
    t_end = t_max if t_max < t_leave else t_leave
    d_end = t_end * res
    best = -np.inf
    best_d = np.nan
    best_h = np.nan
    scan_only = False
    skipped = False  # cells stepped over unread (nodata checked at the end)
    d_far = d_end  # farthest distance of a cell of the current entry
    n_sfx = 0
    j_sfx = 0
    nxt_t = np.inf  # t_in from which the suffix entry must advance
    ahead = -np.inf  # bound of tan(el) beyond the current entry
    if t_seed > 0.0:
        best = _ray_seed(dsm, u0, v0, du, dv, z0, res, t_seed, t_end, a)
    if sshift > 0:
        n_sfx = ray_block_suffix(sbm, sshift, u0, v0, du, dv, t_end, z0, res, s_t, s_m, s_u)
        if n_sfx > 0:
            nxt_t = -np.inf
    t_in = 0.0
    while True:
        t_out = tmx if tmx < tmy else tmy
        if t_in > CORNER_EPS:  # cells touching the observer are skipped
            h = dsm[r, c]
            if h != h:
                edge = True
                if scan_only:
                    break
            elif not scan_only:
                # Exact early exit: no later cell can rise above the max so far.
                d_in = t_in * res
                if t_in >= nxt_t:
                    # Entries left wholly behind (with slack for rounding).
                    while j_sfx < n_sfx - 1 and s_t[j_sfx] < t_in - 1e-6:
                        j_sfx += 1
                    nxt_t = s_t[j_sfx] - 1e-6 if j_sfx < n_sfx - 1 else np.inf
                    # The rest of this block at d >= d_in, the later ones
                    # each at its own distance.
                    dh_max = s_m[j_sfx] - z0
                    ahead = s_u[j_sfx + 1] if j_sfx + 1 < n_sfx else -np.inf
                    # Below the eye the entry's farthest cell binds: its exit.
                    d_far = (s_t[j_sfx] + 1e-6) * res if j_sfx < n_sfx - 1 else d_end
                    d_far = d_far if d_far < d_end else d_end
                bd = d_in if dh_max > 0.0 else d_far
                low = dh_max <= best * bd  # nothing left in this entry can win
                if low and ahead <= best:
                    if not has_nan:
                        break
                    if n_nan >= 0:
                        if not edge:
                            edge = _nan_on_ray(u0, v0, du, dv, t_end, nan_r, nan_c, n_nan)
                        break
                    scan_only = True
                elif (low and (n_nan >= 0 or not has_nan) and t_out < nxt_t
                      and t_out < t_end - CORNER_EPS):
                    # Step (without reading) to the entry's last cell: the
                    # same steps as below, so every t stays bit-identical.
                    # Skipped cells, corner side cells included, lie inside
                    # the entry's blocks; nodata among them is found by the
                    # list at the end.
                    lim = nxt_t if nxt_t < t_end - CORNER_EPS else t_end - CORNER_EPS
                    # Each axis's crossings are running sums that do not
                    # depend on the interleaving: take those before lim per
                    # axis (no unpredictable branch per cell).
                    px = -np.inf
                    nx = 0
                    while tmx < lim:
                        px = tmx
                        tmx += tdx
                        nx += 1
                    py = -np.inf
                    ny = 0
                    while tmy < lim:
                        py = tmy
                        tmy += tdy
                        ny += 1
                    # A corner pair straddling lim is one step of the traversal.
                    if ny > 0 and abs(tmx - py) <= CORNER_EPS:
                        px = tmx
                        tmx += tdx
                        nx += 1
                    elif nx > 0 and abs(tmy - px) <= CORNER_EPS:
                        py = tmy
                        tmy += tdy
                        ny += 1
                    c += sc * nx
                    r += sr * ny
                    # The traversal's t_in: its last step's time (a corner
                    # step's is the smaller of the pair).
                    if nx > 0 and ny > 0 and abs(px - py) <= CORNER_EPS:
                        t_in = px if px < py else py
                    else:
                        t_in = px if px > py else py
                    skipped = True
                    continue
                else:
                    t_o = t_out if t_out < t_end else t_end
                    num, d = _target(h, z0, d_in, t_o * res, a)
                    if num > best * d:
                        best = num / d
                        best_d = d
                        best_h = h
        if t_out >= t_end - CORNER_EPS:
            break  # a corner at the DSM's edge is left to _exit_corner
        if abs(tmx - tmy) <= CORNER_EPS and t_out > CORNER_EPS:
            # Corner: the two side cells are touched at the corner point.
            best, best_d, best_h, nan_seen = _side_cells(dsm, r, c, sr, sc, z0, t_out * res, a,
                                                         not scan_only, best, best_d, best_h)
            edge = edge or nan_seen
        c, r, tmx, tmy = _dda_step(c, r, sc, sr, tmx, tmy, tdx, tdy,
                                   abs(tmx - tmy) <= CORNER_EPS)
        if r < 0 or r >= nrow or c < 0 or c >= ncol:
            break
        t_in = t_out
    if t_leave < t_max - CORNER_EPS:
        best, best_d, best_h = _exit_corner(dsm, u0, v0, du, dv, z0, res, t_leave, a,
                                            best, best_d, best_h)
    if skipped and has_nan and not edge:
        edge = _nan_on_ray(u0, v0, du, dv, t_end, nan_r, nan_c, n_nan)
    return best, best_d, best_h, edge


@jit
def trace(dsm, u0, v0, z0, res, de, dn, t_max, dh_max, a, has_nan, nan_r, nan_c, n_nan,
          sbm, sshift, s_t, s_m, s_u, t_seed):
    """:func:`trace_ray` with closed cells also for rays along a grid line.

    A ray running exactly along a cell edge touches the cells on both sides;
    it is traced once nudged to each side (by 1e-9 cells) and the two merged.
    """
    if de == 0.0 and abs(u0 - math.floor(u0 + 0.5)) <= LINE_EPS:
        p = _trace_core(dsm, u0 - LINE_NUDGE, v0, z0, res, de, dn, t_max, dh_max, a, has_nan,
                       nan_r, nan_c, n_nan, sbm, sshift, s_t, s_m, s_u, t_seed)
        q = _trace_core(dsm, u0 + LINE_NUDGE, v0, z0, res, de, dn, t_max, dh_max, a, has_nan,
                       nan_r, nan_c, n_nan, sbm, sshift, s_t, s_m, s_u, t_seed)
    elif dn == 0.0 and abs(v0 - math.floor(v0 + 0.5)) <= LINE_EPS:
        p = _trace_core(dsm, u0, v0 - LINE_NUDGE, z0, res, de, dn, t_max, dh_max, a, has_nan,
                       nan_r, nan_c, n_nan, sbm, sshift, s_t, s_m, s_u, t_seed)
        q = _trace_core(dsm, u0, v0 + LINE_NUDGE, z0, res, de, dn, t_max, dh_max, a, has_nan,
                       nan_r, nan_c, n_nan, sbm, sshift, s_t, s_m, s_u, t_seed)
    else:
        return _trace_core(dsm, u0, v0, z0, res, de, dn, t_max, dh_max, a, has_nan, nan_r,
                         nan_c, n_nan, sbm, sshift, s_t, s_m, s_u, t_seed)
    edge = p[3] or q[3]
    if q[0] > p[0] or (q[0] == p[0] and q[1] < p[1]):
        return q[0], q[1], q[2], edge
    return p[0], p[1], p[2], edge


NAN_LIST_MAX = 256  # nodata cells in range checked per ray instead of scanning on


@jit
def block_prep(dsm, shift):
    """Block maxima and per-block nodata counts in one pass (``+-inf`` count as nodata).

    Returns ``(bm, bcnt)``: ``bm[br, bc]`` the maximum height of the finite
    cells of each ``2**shift`` square block (-inf if none), ``bcnt[br, bc]``
    the number of its non-finite cells.
    """
    nrow, ncol = dsm.shape
    b = 1 << shift
    nbr = (nrow + b - 1) >> shift
    nbc = (ncol + b - 1) >> shift
    bm = np.full((nbr, nbc), -np.inf)
    bcnt = np.zeros((nbr, nbc), np.int64)
    acc = np.empty(ncol)
    cnt = np.empty(ncol, np.int64)
    for br in range(nbr):
        acc[:] = -np.inf
        cnt[:] = 0
        for r in range(br << shift, min((br + 1) << shift, nrow)):
            # Element-wise over a row (vectorises); NaN compares false.
            for c in range(ncol):
                h = dsm[r, c]
                m = acc[c]
                fin = abs(h) < np.inf
                acc[c] = h if (h > m) & fin else m
                cnt[c] += not fin
        for bc in range(nbc):
            m = -np.inf
            n = 0
            for c in range(bc << shift, min((bc + 1) << shift, ncol)):
                m = acc[c] if acc[c] > m else m
                n += cnt[c]
            bm[br, bc] = m
            bcnt[br, bc] = n
    return bm, bcnt


@jit
def block_nodata_cells(dsm, shift, bcnt):
    """Rows and columns of the non-finite cells, row by row (as :func:`nan_cells`),
    reading only the blocks of :func:`block_prep` that hold any.

    Returns ``(rr, cc, n_inf)`` with ``n_inf`` the number of +-inf cells.
    """
    nrow, ncol = dsm.shape
    nbr, nbc = bcnt.shape
    n = 0
    for br in range(nbr):
        for bc in range(nbc):
            n += bcnt[br, bc]
    rr = np.empty(n, np.int64)
    cc = np.empty(n, np.int64)
    m = 0
    n_inf = 0
    for br in range(nbr):
        for r in range(br << shift, min((br + 1) << shift, nrow)):
            for bc in range(nbc):
                if bcnt[br, bc] == 0:
                    continue
                for c in range(bc << shift, min((bc + 1) << shift, ncol)):
                    h = dsm[r, c]
                    if not abs(h) < np.inf:
                        rr[m] = r
                        cc[m] = c
                        m += 1
                        n_inf += h == h
    return rr, cc, n_inf


@jit
def _station_rays(dsm, u0, v0, z0, res, dir_e, dir_n, t_max, hmax, a, has_nan, nan_r, nan_c,
                  sbm, sshift, seeded, o_tan, o_d, o_e, o_n, o_h, o_edge):
    cap = int(1.5 * t_max / (1 << sshift)) + 16
    s_t = np.empty(cap)
    s_m = np.empty(cap)
    s_u = np.empty(cap)
    near_r = np.empty(NAN_LIST_MAX, np.int64)
    near_c = np.empty(NAN_LIST_MAX, np.int64)
    n_nan = -1
    if has_nan:
        n_nan = near_nan_cells(nan_r, nan_c, u0, v0, t_max + 2.0, near_r, near_c)
    t_seed = -1.0
    for k in range(dir_e.shape[0]):
        de = dir_e[k]
        dn = dir_n[k]
        # The neighbouring azimuth's obstruction, a few cells over, seeds the
        # maximum (a valid lower bound: see _ray_seed).
        t, d, h, e = trace(dsm, u0, v0, z0, res, de, dn, t_max, hmax - z0, a, has_nan,
                           near_r, near_c, n_nan, sbm, sshift, s_t, s_m, s_u,
                           t_seed)
        t_seed = d / res if seeded and d == d else -1.0
        o_tan[k] = t
        o_d[k] = d
        o_e[k] = de * d
        o_n[k] = dn * d
        o_h[k] = h
        o_edge[k] = e


@jit(parallel=True)
def batch_rays(dsm, us, vs, zs, res, dir_e, dir_n, dir_idx, t_max, hmax, a, has_nan,
               nan_r, nan_c, sbm, sshift, seeded, o_tan, o_d, o_e, o_n, o_h,
               o_edge):
    """Ray-mode horizons of many stations; stations run in parallel.

    ``dir_e/dir_n`` have shape (m, n_az); station ``i`` uses row
    ``dir_idx[i]``.  Stations with a NaN ``zs`` are left untouched.  With
    ``seeded`` each ray starts from a lower bound taken at the previous
    azimuth's obstruction distance (:func:`_ray_seed`; same results).
    """
    for i in prange(us.shape[0]):
        if zs[i] != zs[i]:
            continue
        j = dir_idx[i]
        _station_rays(dsm, us[i], vs[i], zs[i], res, dir_e[j], dir_n[j], t_max, hmax, a,
                      has_nan, nan_r, nan_c, sbm, sshift, seeded, o_tan[i],
                      o_d[i], o_e[i], o_n[i], o_h[i], o_edge[i])


@jit
def batch_rays_serial(dsm, us, vs, zs, res, dir_e, dir_n, dir_idx, t_max, hmax, a,
                      has_nan, nan_r, nan_c, sbm, sshift, seeded, o_tan, o_d,
                      o_e, o_n, o_h, o_edge):
    """Serial :func:`batch_rays`, for a handful of stations."""
    for i in range(us.shape[0]):
        if zs[i] != zs[i]:
            continue
        j = dir_idx[i]
        _station_rays(dsm, us[i], vs[i], zs[i], res, dir_e[j], dir_n[j], t_max, hmax, a,
                      has_nan, nan_r, nan_c, sbm, sshift, seeded, o_tan[i],
                      o_d[i], o_e[i], o_n[i], o_h[i], o_edge[i])


# --------------------------------------------------------------------------
# Candidate grids: one offset table per azimuth, shared by all nodes that sit
# at cell centres.
# --------------------------------------------------------------------------

@jit
def build_offset_table(dir_e, dir_n, t_max):
    """Cells crossed by rays from a cell centre, for every azimuth.

    Returns ``(start, dcol, drow, t_in, t_out)``: the entries of azimuth ``k``
    are ``start[k]:start[k+1]``, in traversal order, with the same corner
    rule as :func:`trace_ray` (side cells get ``t_in == t_out``).
    """
    n_az = dir_e.shape[0]
    cap = 16
    for k in range(n_az):
        cap += int(2.5 * t_max * (abs(dir_e[k]) + abs(dir_n[k]))) + 8
    dcol = np.empty(cap, np.int32)
    drow = np.empty(cap, np.int32)
    tin = np.empty(cap, np.float64)
    tout = np.empty(cap, np.float64)
    start = np.zeros(n_az + 1, np.int64)
    m = 0
    big = 1 << 30
    for k in range(n_az):
        start[k] = m
        du = dir_e[k]
        dv = -dir_n[k]
        # Origin at the centre of cell (0, 0) of an unbounded grid, shifted
        # so that the set-up's clamping never bites.
        c, sc, tmx, tdx, _ = _setup_axis(big + 0.5, du, 2 * big)
        r, sr, tmy, tdy, _ = _setup_axis(big + 0.5, dv, 2 * big)
        c -= big
        r -= big
        t_in = 0.0
        first = True
        while True:
            t_out = tmx if tmx < tmy else tmy
            if not first:
                dcol[m] = c
                drow[m] = r
                tin[m] = t_in
                tout[m] = t_out if t_out < t_max else t_max
                m += 1
            first = False
            if t_out >= t_max:
                break
            corner = abs(tmx - tmy) <= CORNER_EPS
            if corner:
                dcol[m] = c + sc
                drow[m] = r
                tin[m] = t_out
                tout[m] = t_out
                dcol[m + 1] = c
                drow[m + 1] = r + sr
                tin[m + 1] = t_out
                tout[m + 1] = t_out
                m += 2
            c, r, tmx, tmy = _dda_step(c, r, sc, sr, tmx, tmy, tdx, tdy, corner)
            t_in = t_out
    start[n_az] = m
    return start, dcol[:m].copy(), drow[:m].copy(), tin[:m].copy(), tout[:m].copy()


@jit(parallel=True)
def grid_rays(dsm, rows, cols, zs, res, dir_e, dir_n, start, dcol, drow, tin, tout,
              t_max, hmax, a, has_nan, o_tan, o_d, o_edge):
    """Ray-mode horizons of nodes at cell centres ``(rows[i], cols[i])``.

    Each node's horizon is a gather over the shared offset table; the result
    equals :func:`trace_ray` from the same cell centre (half-open range,
    exit-corner side cells by :func:`_exit_corner`).
    """
    nrow, ncol = dsm.shape
    for i in prange(rows.shape[0]):
        z0 = zs[i]
        if z0 != z0:
            continue
        r0 = rows[i]
        c0 = cols[i]
        u0 = c0 + 0.5
        v0 = r0 + 0.5
        dh_max = hmax - z0
        for k in range(dir_e.shape[0]):
            de = dir_e[k]
            dn = dir_n[k]
            _, _, _, _, tlx = _setup_axis(u0, de, ncol)
            _, _, _, _, tly = _setup_axis(v0, -dn, nrow)
            t_leave = tlx if tlx < tly else tly
            edge = t_leave < t_max
            t_end = t_max if t_max < t_leave else t_leave
            d_end = t_end * res
            best = -np.inf
            best_d = np.nan
            best_m = -1
            scan_only = False
            m = start[k]
            while m < start[k + 1]:
                # Nothing higher than hmax: once that cannot win, only nodata matters.
                bd = tin[m] * res if dh_max > 0.0 else d_end
                if not scan_only and dh_max <= best * bd:
                    if not has_nan:
                        break
                    scan_only = True
                m1 = min(m + GRID_CHUNK, start[k + 1])
                best, best_d, best_m, edge, done = _chunk_exact(
                    dsm, r0, c0, z0, res, m, m1, tin, tout, drow, dcol, t_end, a, scan_only,
                    best, best_d, best_m, edge)
                if done:
                    break
                m = m1
            if t_leave < t_max - CORNER_EPS:
                best, best_d, _ = _exit_corner(dsm, u0, v0, de, -dn, z0, res, t_leave, a,
                                               best, best_d, 0.0)
            o_tan[i, k] = best
            o_d[i, k] = best_d
            o_edge[i, k] = edge


# --------------------------------------------------------------------------
# Sector mode: every cell inside the radius, clipped by each sector's wedge.
# --------------------------------------------------------------------------

@jit
def _clip(px, py, n, nx, ny, eps, qx, qy):
    """Clip polygon ``(px, py)[:n]`` to the half-plane ``nx*x + ny*y >= -eps``.

    Sutherland-Hodgman; writes the result to ``qx, qy`` and returns its size.
    The small ``eps`` keeps cells that touch the wedge's edge (closed sectors).
    """
    m = 0
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        sa = nx * px[i] + ny * py[i] + eps
        sb = nx * px[j] + ny * py[j] + eps
        if sa >= 0.0:
            qx[m] = px[i]
            qy[m] = py[i]
            m += 1
        if (sa >= 0.0) != (sb >= 0.0):
            f = sa / (sa - sb)
            qx[m] = px[i] + (px[j] - px[i]) * f
            qy[m] = py[i] + (py[j] - py[i]) * f
            m += 1
    return m


@jit
def _nearest_on_polygon(px, py, n):
    """Point of a convex polygon (origin outside or on it) nearest the origin."""
    bx = px[0]
    by = py[0]
    bd2 = bx * bx + by * by
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        ax = px[i]
        ay = py[i]
        ex = px[j] - ax
        ey = py[j] - ay
        l2 = ex * ex + ey * ey
        f = 0.0
        if l2 > 0.0:
            f = -(ax * ex + ay * ey) / l2
            if f < 0.0:
                f = 0.0
            elif f > 1.0:
                f = 1.0
        cx = ax + ex * f
        cy = ay + ey * f
        d2 = cx * cx + cy * cy
        if d2 < bd2:
            bd2 = d2
            bx = cx
            by = cy
    return bx, by, math.sqrt(bd2)


@jit
def _sector_span(x_lo, x_hi, y_lo, y_hi, az0, step, margin):
    """Sectors ``kmin..kmax`` (unwrapped) that a box not containing the origin overlaps."""
    xc = 0.5 * (x_lo + x_hi)
    yc = 0.5 * (y_lo + y_hi)
    phic = math.atan2(xc, yc)
    lo = 0.0
    hi = 0.0
    for k in range(4):
        cx = x_lo if k == 0 or k == 3 else x_hi
        cy = y_lo if k < 2 else y_hi
        if cx == 0.0 and cy == 0.0:
            continue
        dlt = math.atan2(cx, cy) - phic
        if dlt > math.pi:
            dlt -= 2 * math.pi
        elif dlt < -math.pi:
            dlt += 2 * math.pi
        if dlt < lo:
            lo = dlt
        if dlt > hi:
            hi = dlt
    kmin = int(math.ceil((phic + lo - az0) / step - 0.5 - margin))
    kmax = int(math.floor((phic + hi - az0) / step + 0.5 + margin))
    return kmin, kmax


@jit
def _sector_eval(h, x_lo, x_hi, y_lo, y_hi, z0, res, az0, step, k, kk, rad, a, best, bd,
                 be, bn, bh, edge, px, py, qx, qy, key, bkey):
    """Clip one cell square by sector ``k``'s wedge and update sector ``kk = k % n_az``.

    With ``key >= 0`` an exact tie in tan(el) goes to the smaller ``key`` (the
    visiting order of :func:`sector_station`), so pruned walks in another
    order pick the same cell; ``key = -1`` keeps the first one found.
    """
    a1 = az0 + (k - 0.5) * step
    a2 = az0 + (k + 0.5) * step
    px[0] = x_lo
    py[0] = y_lo
    px[1] = x_hi
    py[1] = y_lo
    px[2] = x_hi
    py[2] = y_hi
    px[3] = x_lo
    py[3] = y_hi
    # Clockwise of the sector's first edge: cos(a1)*x - sin(a1)*y >= 0.
    # np.int64(4), not a literal 4: _clip compiles once, for int64 (numba types a literal
    # argument as Literal[int](4) and compiles a second specialisation for it).
    m = _clip(px, py, np.int64(4), math.cos(a1), -math.sin(a1), CORNER_EPS * res, qx, qy)
    if m == 0:
        return
    # Counter-clockwise of its second edge: -cos(a2)*x + sin(a2)*y >= 0.
    m = _clip(qx, qy, m, -math.cos(a2), math.sin(a2), CORNER_EPS * res, px, py)
    if m == 0:
        return
    nx_, ny_, dmin = _nearest_on_polygon(px, py, m)
    if dmin >= rad:
        return
    if h != h:
        edge[kk] = True
        return
    dmax2 = 0.0
    fx = px[0]
    fy = py[0]
    for i in range(m):
        d2 = px[i] * px[i] + py[i] * py[i]
        if d2 > dmax2:
            dmax2 = d2
            fx = px[i]
            fy = py[i]
    dmax = math.sqrt(dmax2)
    d_out = dmax if dmax < rad else rad
    num, d = _target(h, z0, dmin, d_out, a)
    if key < 0:
        better = num > best[kk] * d  # visiting order decides ties
    else:
        v = num / d
        better = v > best[kk] or (v == best[kk] and key < bkey[kk])
    if better:
        best[kk] = num / d
        bd[kk] = d
        bh[kk] = h
        bkey[kk] = key
        if h - z0 >= 0.0:
            be[kk] = nx_
            bn[kk] = ny_
        elif dmax > 0.0:
            # Farthest point: along the direction of the farthest vertex.
            be[kk] = fx * d / dmax
            bn[kk] = fy * d / dmax
        else:
            be[kk] = fx
            bn[kk] = fy


@jit
def _sector_cell(dsm, r, c, u0, v0, z0, res, az0, step, n_az, rad, a, best, bd, be, bn, bh,
                 edge, px, py, qx, qy, bkey):
    h = dsm[r, c]
    x_lo = (c - u0) * res
    x_hi = (c + 1 - u0) * res
    y_lo = (v0 - r - 1) * res
    y_hi = (v0 - r) * res
    # Quick reject: nearest point of the whole cell beyond the radius.
    ddx = x_lo if x_lo > 0.0 else (-x_hi if x_hi < 0.0 else 0.0)
    ddy = y_lo if y_lo > 0.0 else (-y_hi if y_hi < 0.0 else 0.0)
    dd2 = ddx * ddx + ddy * ddy
    if dd2 >= rad * rad or dd2 <= (CORNER_EPS * res) ** 2:
        return  # out of range, or the cell contains the observer
    kmin, kmax = _sector_span(x_lo, x_hi, y_lo, y_hi, az0, step, 1e-9)
    for k in range(kmin, kmax + 1):
        _sector_eval(h, x_lo, x_hi, y_lo, y_hi, z0, res, az0, step, k, k % n_az, rad, a,
                     best, bd, be, bn, bh, edge, px, py, qx, qy, -1, bkey)


@jit
def _outside(x, y, xmin, xmax, ymin, ymax):
    return x < xmin or x > xmax or y < ymin or y > ymax


@jit
def _sector_init(nrow, ncol, u0, v0, res, az0, step, n_az, rad, best, bd, be, bn, bh, edge):
    """Reset the outputs; set ``edge`` where the wedge-disk reaches outside the DSM."""
    for k in range(n_az):
        best[k] = -np.inf
        bd[k] = np.nan
        be[k] = np.nan
        bn[k] = np.nan
        bh[k] = np.nan
        edge[k] = False
    # Edge flags: does the wedge-disk reach outside the DSM?
    xmin = -u0 * res
    xmax = (ncol - u0) * res
    ymin = (v0 - nrow) * res
    ymax = v0 * res
    for k in range(n_az):
        a1 = az0 + (k - 0.5) * step
        a2 = az0 + (k + 0.5) * step
        if _outside(rad * math.sin(a1), rad * math.cos(a1), xmin, xmax, ymin, ymax) or \
                _outside(rad * math.sin(a2), rad * math.cos(a2), xmin, xmax, ymin, ymax):
            edge[k] = True
            continue
        for q in range(-4, 9):
            ac = q * 0.5 * math.pi
            if a1 < ac < a2:
                if _outside(rad * math.sin(ac), rad * math.cos(ac), xmin, xmax, ymin, ymax):
                    edge[k] = True


@jit
def sector_station(dsm, u0, v0, z0, res, az0, step, n_az, rad, hmax, a, has_nan,
                   best, bd, be, bn, bh, edge):
    """Sector-mode horizon of one station (all angles in radians).

    Sector ``k`` spans azimuths ``az0 + (k -/+ 0.5) * step``; ``rad`` is the
    range in metres.  Cells are visited in square rings around the observer
    so the exact early exit can stop once no further ring can matter.
    """
    nrow, ncol = dsm.shape
    _sector_init(nrow, ncol, u0, v0, res, az0, step, n_az, rad, best, bd, be, bn, bh, edge)
    px = np.empty(8)
    py = np.empty(8)
    qx = np.empty(8)
    qy = np.empty(8)
    bkey = np.zeros(n_az, np.int64)
    r0 = int(math.floor(v0))
    c0 = int(math.floor(u0))
    r0 = min(max(r0, 0), nrow - 1)
    c0 = min(max(c0, 0), ncol - 1)
    dh_max = hmax - z0
    n_ring = int(math.ceil(rad / res)) + 1
    for ring in range(1, n_ring + 1):
        if not has_nan and dh_max > 0.0 and ring >= 2:
            lo = np.inf
            for k in range(n_az):
                if best[k] < lo:
                    lo = best[k]
            if dh_max <= lo * ((ring - 1) * res):
                break
        for dr in range(-ring, ring + 1):
            r = r0 + dr
            if r < 0 or r >= nrow:
                continue
            if dr == -ring or dr == ring:
                for dc in range(-ring, ring + 1):
                    c = c0 + dc
                    if 0 <= c < ncol:
                        _sector_cell(dsm, r, c, u0, v0, z0, res, az0, step, n_az, rad, a,
                                     best, bd, be, bn, bh, edge, px, py, qx, qy, bkey)
            else:
                for c in (c0 - ring, c0 + ring):
                    if 0 <= c < ncol:
                        _sector_cell(dsm, r, c, u0, v0, z0, res, az0, step, n_az, rad, a,
                                     best, bd, be, bn, bh, edge, px, py, qx, qy, bkey)


@jit(parallel=True)
def batch_sectors(dsm, us, vs, zs, res, az0s, step, n_az, rad, hmax, a, has_nan,
                  o_tan, o_d, o_e, o_n, o_h, o_edge):
    """Sector-mode horizons of many stations, in parallel."""
    for i in prange(us.shape[0]):
        if zs[i] != zs[i]:
            continue
        sector_station(dsm, us[i], vs[i], zs[i], res, az0s[i], step, n_az, rad, hmax, a,
                       has_nan, o_tan[i], o_d[i], o_e[i], o_n[i], o_h[i], o_edge[i])


# --------------------------------------------------------------------------
# Candidate grids, seeded: neighbouring nodes see nearly the same horizon, so
# each node's ray starts from the better of two cells of its *own* ray, at
# its neighbours' obstruction entries; shared (per tile) and per-node block bounds
# then skip almost every chunk of the offset table.  Exact: see
# :func:`grid_rays_seeded`.
# --------------------------------------------------------------------------

GRID_CHUNK = 12  # offset-table entries per chunk (their cells fit a 12 x 12 box; 8: 4-9 % slower)
GRID_GROUP = 8  # chunks per group: one tile bound skips a whole group
# Node-bound window shapes (rows, columns).  A chunk's cells nearly always span
# r rows and c columns with r + c <= 13 (each entry steps one row or one
# column), so its bound is read from the smallest of these that holds its box
# instead of the 12 x 12 square (last: it always fits).  With the final maximum
# as the seed, 2.0 chunks per Delft ray would still pass, against 3.1 with the
# square (exact boxes, 12 windows: 1.8).  Measured: 3, 7 or 12 shapes were
# 0.99-1.01x of these 5; tile bounds shaped the same way, 0.99-1.01x.
GRID_SHAPES = np.array([(3, 12), (5, 10), (7, 7), (10, 5), (12, 3), (12, 12)], np.int64)


@jit
def chunk_boxes(start, drow, dcol):
    """Top-left offsets of the cell box of each ``GRID_CHUNK``-entry chunk.

    Returns ``(cstart, cbr, cbc, csh)``: the chunks of azimuth ``k`` are
    ``cstart[k]:cstart[k+1]`` (chunk ``q`` holds entries ``start[k] +
    q * GRID_CHUNK ...``) and their cells lie in rows ``cbr + [0, GRID_CHUNK)``
    and columns ``cbc + [0, GRID_CHUNK)`` relative to the node; more tightly,
    in rows ``cbr + [0, R)`` and columns ``cbc + [0, C)`` with ``(R, C) =
    GRID_SHAPES[csh]``, the smallest of those shapes that holds them.
    """
    n_az = start.shape[0] - 1
    cstart = np.zeros(n_az + 1, np.int64)
    for k in range(n_az):
        cstart[k + 1] = cstart[k] + (start[k + 1] - start[k] + GRID_CHUNK - 1) // GRID_CHUNK
    cbr = np.empty(cstart[n_az], np.int64)
    cbc = np.empty(cstart[n_az], np.int64)
    csh = np.empty(cstart[n_az], np.int64)
    for k in range(n_az):
        for q in range(cstart[k + 1] - cstart[k]):
            m0 = start[k] + q * GRID_CHUNK
            m1 = min(m0 + GRID_CHUNK, start[k + 1])
            rlo = drow[m0]
            rhi = rlo
            clo = dcol[m0]
            chi = clo
            for m in range(m0, m1):
                rlo = min(rlo, drow[m])
                rhi = max(rhi, drow[m])
                clo = min(clo, dcol[m])
                chi = max(chi, dcol[m])
            # Each entry steps one cell in row or column: the box always fits.
            if rhi - rlo >= GRID_CHUNK or chi - clo >= GRID_CHUNK:
                raise ValueError("offset-table chunk wider than GRID_CHUNK cells")
            cbr[cstart[k] + q] = rlo
            cbc[cstart[k] + q] = clo
            best = -1
            for i in range(GRID_SHAPES.shape[0]):
                nr_i = GRID_SHAPES[i, 0]
                nc_i = GRID_SHAPES[i, 1]
                if nr_i > rhi - rlo and nc_i > chi - clo and (
                        best < 0 or nr_i * nc_i < GRID_SHAPES[best, 0] * GRID_SHAPES[best, 1]):
                    best = i
            csh[cstart[k] + q] = best  # the last shape (the square) always fits
    return cstart, cbr, cbc, csh


@jit(inline="always")
def _vmax(dst, a, b, n):
    """``dst[:n] = max(a[:n], b[:n])`` (a select LLVM turns into SIMD maxima)."""
    for c in range(n):
        x = a[c]
        y = b[c]
        dst[c] = x if x > y else y


@jit
def _up32(x):
    """Smallest float32 >= ``x`` (a bound stays a bound)."""
    f = np.float32(x)
    if f < x:
        f = np.nextafter(f, np.float32(np.inf))
    return f


@jit(parallel=True)
def window_max_shapes(a, pad, shapes):
    """Rectangular-window maxima of ``a`` padded with ``pad`` NaN cells per side.

    Returns ``out`` (float32, shape ``(n_shapes, nrow + 2 pad, ncol + 2 pad)``):
    ``out[s, R, C]`` is the maximum of the padded array over rows
    ``R : R + shapes[s, 0]`` and columns ``C : C + shapes[s, 1]`` (clipped to
    the frame; NaN ignored; ``-inf`` if none), rounded *up* to float32: half
    the memory of float64, and still an upper bound.  Row maxima of widths
    1, 2, 4, ... are built once; each shape then takes two of them per row
    and doubles over rows, in strips of rows that stay in cache.
    """
    nrow, ncol = a.shape
    nr = nrow + 2 * pad
    nc = ncol + 2 * pad
    ns = shapes.shape[0]
    n_lev = 1
    for s in range(ns):
        if shapes[s, 0] < 1 or shapes[s, 1] < 1:
            raise ValueError("window shapes must be at least 1 x 1")
        while (1 << n_lev) <= shapes[s, 1]:
            n_lev += 1
    rm = np.empty((n_lev, nr, nc), np.float32)  # rm[l]: row windows of width 2**l
    for rr in prange(nr):
        r = rr - pad
        row = rm[0, rr]
        row[:] = -np.inf
        if 0 <= r < nrow:
            for c in range(ncol):
                h = a[r, c]
                if h == h:
                    row[c + pad] = _up32(h)
        for lev in range(1, n_lev):
            sh = 1 << (lev - 1)
            src = rm[lev - 1, rr]
            dst = rm[lev, rr]
            m = max(nc - sh, 0)
            _vmax(dst, src, src[min(sh, nc):], m)
            dst[m:] = src[m:]  # clipped at the frame's right edge
    out = np.empty((ns, nr, nc), np.float32)
    strip = 32
    n_strip = (nr + strip - 1) // strip
    for j in prange(ns * n_strip):
        s = j // n_strip
        r0 = (j - s * n_strip) * strip
        r1 = min(r0 + strip, nr)
        hgt = shapes[s, 0]
        wid = shapes[s, 1]
        lw = 0
        while (2 << lw) <= wid:
            lw += 1
        ow = min(wid - (1 << lw), nc)  # width wid = two windows of 2**lw, ow apart
        ph = 1
        while 2 * ph <= hgt:
            ph *= 2
        nb = min(r1 + hgt - 1, nr) - r0
        buf = np.empty((nb, nc), np.float32)
        for i in range(nb):
            src = rm[lw, r0 + i]
            b = buf[i]
            _vmax(b, src, src[ow:], nc - ow)
            b[nc - ow:] = src[nc - ow:]
        st = 1
        while st < ph:  # buf[i] <- rows i .. i + 2 st - 1
            for i in range(nb - st):
                _vmax(buf[i], buf[i], buf[i + st], nc)
            st *= 2
        for rr in range(r0, r1):
            i = rr - r0
            i2 = i + hgt - ph
            if i2 < nb:
                _vmax(out[s, rr], buf[i], buf[i2], nc)
            else:
                out[s, rr, :] = buf[i]
    return out


@jit
def _ubound(hm, z0, d_near, d_far):
    """Upper bound of tan(el) of cell tops <= ``hm`` at distances [d_near, d_far].

    Also bounds curved-Earth values (curvature only lowers them).
    """
    dh = hm - z0
    if dh == -np.inf:
        return -np.inf
    if dh > 0.0:
        if d_near <= 0.0:
            return np.inf
        v = dh / d_near
    else:
        v = dh / d_far
    return v + 1e-12 * abs(v)  # head-room for rounding: never prune a tie


@jit(inline="always")  # a call per ray costs ~10 %
def _node_seed(dsm, dsf, base, seed_m, iy, ix, r0, c0, z0, res, s0, tin, tout, din, dout, drow,
               dcol, doff, t_end, a):
    """Seed tangent of node ``(iy, ix)`` (``-inf``: none).

    The better of two cells of this node's own ray: those at the table
    entries of its left and upper neighbours' obstructions (those it has),
    each evaluated exactly as the traversal
    does, lowered by a relative 1e-9 so that it stays strictly below the
    cell it came from.  Two single cells: spans around them, or a third
    neighbour, find better seeds but cost more than they save.
    """
    u1 = np.uint64(1)
    best = -np.inf
    bd = np.nan
    bm = -1
    left = seed_m[iy, ix - u1] if ix > 0 else -1  # iy, ix unsigned
    up = seed_m[iy - u1, ix] if iy > 0 else -1
    for mm in (left, up):
        if mm < 0:
            continue
        m = s0 + mm
        if a == 0.0 and tin[m] > CORNER_EPS and din[m] >= MIN_DIST_M:
            best, bd, bm, _, _ = _chunk_flat(dsf, base, z0, m, m + 1, tin, tout, din, dout, doff,
                                             t_end, res, best, bd, bm, False)
        else:
            best, bd, bm, _, _ = _chunk_exact(dsm, r0, c0, z0, res, m, m + 1, tin, tout, drow,
                                              dcol, t_end, a, False, best, bd, bm, False)
    if bm < 0:
        return -np.inf
    mg = 1e-9 * abs(best)
    return best - (mg if mg > 1e-200 else 1e-200)


@jit(parallel=True)
def grid_rays_seeded(dsm, wt, wn, wsh, pad, tile, tile_cells, rows, cols, zs, res, dir_e, dir_n,
                     start, dcol, drow, tin, tout, cstart, cbr, cbc, csh, t_max, a, has_nan,
                     az_order, o_tan, o_d, o_edge):
    """Ray-mode horizons of a grid of nodes at cell centres; equals :func:`grid_rays`.

    Node ``(iy, ix)`` sits at cell ``(rows[iy], cols[ix])`` of the C-ordered
    ``dsm`` with eye height ``zs[iy, ix]`` (NaN: skipped); outputs have shape
    ``(n_az, ny, nx)`` (``o_tan``, ``o_d`` in metres, ``o_edge``): azimuth
    first, so that each azimuth's writes are contiguous (node-major writes,
    one cache line per ray and array, cost 4-5 % of the kernel; see
    :func:`az_to_node_major`).  Azimuths
    run in parallel, in the order ``az_order`` (a permutation: interleaved,
    so that each thread's share of the range mixes directions and the load
    balances); per azimuth the nodes go tile by tile (``tile`` x ``tile``
    nodes whose cells span ``tile_cells`` rows/columns), row by row inside a
    tile.

    Pruning, all exact:

    * seed (:func:`_node_seed`): the better of the cells of this node's own
      ray at the table entries of its left and upper neighbours'
      obstructions, lowered by a relative 1e-9.
      That value is strictly below the cell's own, so the traversal meets
      that cell (or a better one) again: every pruning below only drops
      cells that cannot beat the current maximum, and once the running
      maximum passes the seed the traversal is the unseeded one (same cell,
      same ties: the nearest cell of equal tangent wins);
    * per tile and chunk of ``GRID_CHUNK`` table entries, a bound from
      ``wt`` (windows of ``tile_cells + GRID_CHUNK``) and the tile's lowest
      eye: a group of ``GRID_GROUP`` chunks is skipped when its largest
      bound cannot beat the maximum, and the ray stops once no chunk ahead
      can; ``wn`` (same windows of the nodata mask) keeps chunks that may
      hold nodata in play until ``edge`` is known;
    * per node and chunk, the same from ``wsh[csh[chunk]]``: float32
      windows (rounded up) of the smallest of :data:`GRID_SHAPES` that
      holds the chunk's cells (:func:`chunk_boxes`), rather than its
      ``GRID_CHUNK`` square, which holds three times as many cells
      (A/B against the square: Delft +6 %, Göteborg +10 %).

    ``wt`` (the DSM), ``wn`` (its nodata mask; a dummy unless ``has_nan``)
    and ``wsh`` are :func:`window_max_shapes` windows padded by ``pad``
    (>= ``tile_cells + GRID_CHUNK``) NaN cells on every side: the node and
    tile boxes of a chunk whose first cell is in range (for some valid node
    of the tile) lie inside them, so look-ups need no bounds test.

    A chunk wholly inside the range (so inside the DSM) is read through flat
    offsets without per-cell checks; the first and last chunks of a ray and
    curved-Earth runs take the checked path (:func:`_chunk_exact`).  Like
    :func:`grid_rays` and the per-station traversal, the range is half-open
    (cells touched only within ``CORNER_EPS`` of the end are out) and a ray
    leaving the DSM through a cell corner also sees the in-grid side cell
    there (:func:`_exit_corner`).
    """
    nrow, ncol = dsm.shape
    ny, nx = zs.shape
    n_az = dir_e.shape[0]
    n_chunk_max = 0
    for k in range(n_az):
        if cstart[k + 1] - cstart[k] > n_chunk_max:
            n_chunk_max = cstart[k + 1] - cstart[k]
    wbox = tile_cells + GRID_CHUNK
    dsf = dsm.ravel()
    wff = wsh.ravel()
    ncp = ncol + 2 * pad
    if wsh.shape[1] != nrow + 2 * pad or wsh.shape[2] != ncp:
        raise ValueError("grid_rays_seeded: wsh is not in the padded frame")
    doff = drow.astype(np.int64) * ncol + dcol.astype(np.int64)  # flat cell offsets
    cbo = cbr * ncp + cbc  # flat chunk-box offsets in the padded frame
    cso = csh * (wsh.shape[1] * ncp) + cbo  # the same in the chunk's own window
    wtf = wt.ravel()
    wnf = wn.ravel()
    if pad < wbox:
        raise ValueError("grid_rays_seeded needs pad >= tile_cells + GRID_CHUNK")
    din = tin * res
    dout = tout * res
    for j in prange(n_az):
        k = az_order[j]
        ku = np.uint64(k)
        cu = np.empty(n_chunk_max)
        ahead = np.empty(n_chunk_max + 1)
        cnan = np.zeros(n_chunk_max, np.bool_)
        nsuf = np.zeros(n_chunk_max + 1, np.bool_)
        n_grp_max = (n_chunk_max + GRID_GROUP - 1) // GRID_GROUP
        gu = np.empty(n_grp_max)
        gnan = np.zeros(n_grp_max, np.bool_)
        seed_m = np.full((ny, nx), -1, np.int64)
        s0 = start[k]
        s1 = start[k + 1]
        g0 = cstart[k]
        n_chunks = cstart[k + 1] - g0
        # Per chunk: t of its first entry, near / far distance (m), and t_in,
        # t_out of its last entry (is the chunk wholly in range?).
        cti = np.empty(n_chunks)
        cdn = np.empty(n_chunks)
        cdf = np.empty(n_chunks)
        ctl = np.empty(n_chunks)
        cto = np.empty(n_chunks)
        for q in range(n_chunks):
            m0 = s0 + q * GRID_CHUNK
            m1 = min(m0 + GRID_CHUNK, s1)
            cti[q] = tin[m0]
            cdn[q] = din[m0]
            cdf[q] = dout[m1 - 1]
            ctl[q] = tin[m1 - 1]
            cto[q] = tout[m1 - 1]
        de = dir_e[k]
        dn = dir_n[k]
        # Where each node column / row leaves the DSM along this azimuth.
        tlx = np.empty(nx)
        tly = np.empty(ny)
        for ix in range(nx):
            tlx[ix] = _setup_axis(cols[ix] + 0.5, de, ncol)[4]
        for iy in range(ny):
            tly[iy] = _setup_axis(rows[iy] + 0.5, -dn, nrow)[4]
        for ty in range(0, ny, tile):
            for tx in range(0, nx, tile):
                ey = min(ty + tile, ny)
                ex = min(tx + tile, nx)
                zmin = np.inf
                for iy in range(ty, ey):
                    for ix in range(tx, ex):
                        if zs[iy, ix] < zmin:
                            zmin = zs[iy, ix]
                if zmin == np.inf:
                    continue  # no valid node (seed_m stays -1)
                # Chunks any node of the tile can reach before its range ends.
                t_far = 0.0
                for iy in range(ty, ey):
                    for ix in range(tx, ex):
                        if zs[iy, ix] != zs[iy, ix]:
                            continue  # only valid nodes: they lie inside the DSM
                        tl = tlx[ix] if tlx[ix] < tly[iy] else tly[iy]
                        tl = tl if tl < t_max else t_max
                        if tl > t_far:
                            t_far = tl
                nq = 0
                while nq < n_chunks and cti[nq] < t_far:
                    nq += 1
                tr = rows[ty]
                tc = cols[tx]
                # Chunk q's first cell is in the DSM for some valid node of the
                # tile, so its tile box starts within wbox - 2 cells of the DSM:
                # inside the padded frame (pad >= wbox), no bounds test.
                tb = (tr + pad) * ncp + tc + pad
                for q in range(nq):
                    qu = np.uint64(q)
                    o = np.uint64(tb + cbo[np.uint64(g0 + q)])  # tile box from its first node
                    cnan[qu] = has_nan and wnf[o] > 0.0
                    cu[qu] = _ubound(wtf[o], zmin, cdn[qu], cdf[qu])
                ahead[nq] = -np.inf
                nsuf[nq] = False
                for q in range(nq - 1, -1, -1):
                    ahead[q] = cu[q] if cu[q] > ahead[q + 1] else ahead[q + 1]
                    nsuf[q] = nsuf[q + 1] or cnan[q]
                for g in range((nq + GRID_GROUP - 1) // GRID_GROUP):
                    qa = g * GRID_GROUP
                    qe = min(qa + GRID_GROUP, nq)
                    gm = -np.inf
                    gn = False
                    for q in range(qa, qe):
                        if cu[q] > gm:
                            gm = cu[q]
                        gn = gn or cnan[q]
                    gu[g] = gm
                    gnan[g] = gn
                for iy in range(ty, ey):
                    iyu = np.uint64(iy)
                    for ix in range(tx, ex):
                        ixu = np.uint64(ix)
                        z0 = zs[iyu, ixu]
                        if z0 != z0:
                            continue
                        r0 = rows[iyu]
                        c0 = cols[ixu]
                        t_leave = tlx[ixu] if tlx[ixu] < tly[iyu] else tly[iyu]
                        edge = t_leave < t_max
                        t_end = t_max if t_max < t_leave else t_leave
                        base = r0 * ncol + c0
                        basep = (r0 + pad) * ncp + c0 + pad
                        best = _node_seed(dsm, dsf, base, seed_m, iyu, ixu, r0, c0, z0, res, s0,
                                          tin, tout, din, dout, drow, dcol, doff, t_end, a)
                        best_d = np.nan
                        best_m = -1
                        scan_only = False  # max settled; only looking for nodata
                        q = 0
                        while q < nq:
                            qu = np.uint64(q)  # unsigned: no negative-index fix-ups
                            if cti[qu] >= t_end:
                                break
                            if not scan_only and ahead[qu] <= best:
                                if has_nan and not edge and nsuf[qu]:
                                    scan_only = True
                                else:
                                    break
                            if scan_only:
                                if not nsuf[qu]:
                                    break
                                if not cnan[qu]:
                                    q += 1
                                    continue
                            elif edge or not cnan[qu]:
                                if q % GRID_GROUP == 0:
                                    # Tile bounds per group only: per chunk they
                                    # cost more than the node test they spare.
                                    g = q // GRID_GROUP
                                    if gu[g] <= best and (edge or not gnan[g]):
                                        q += GRID_GROUP
                                        continue
                                fb = wff[np.uint64(basep + cso[np.uint64(g0 + q)])] - z0
                                dnq = cdn[qu]
                                dfq = cdf[qu]
                                if fb <= best * (dnq if fb > 0.0 else dfq):
                                    q += 1
                                    continue
                            m0 = s0 + q * GRID_CHUNK
                            m1 = min(m0 + GRID_CHUNK, s1)
                            if (not scan_only and a == 0.0 and cti[qu] > CORNER_EPS
                                    and cdn[qu] >= MIN_DIST_M and ctl[qu] < t_end - CORNER_EPS
                                    and cto[qu] <= t_end):
                                # Wholly in range, so inside the DSM; flat
                                # unsigned indices skip negative-index fix-ups.
                                if m1 - m0 == GRID_CHUNK:
                                    # A constant trip count: unrolled (Delft +6-11 %).
                                    for e in range(GRID_CHUNK):
                                        mu = np.uint64(m0 + e)
                                        best, best_d, best_m, edge = _flat_entry(
                                            dsf, base, z0, m0 + e, din[mu], dout[mu], doff, best,
                                            best_d, best_m, edge)
                                else:
                                    for m in range(m0, m1):
                                        mu = np.uint64(m)
                                        best, best_d, best_m, edge = _flat_entry(
                                            dsf, base, z0, m, din[mu], dout[mu], doff, best,
                                            best_d, best_m, edge)
                            elif not scan_only and a == 0.0 and cti[qu] > CORNER_EPS and \
                                    cdn[qu] >= MIN_DIST_M:  # the range ends in this chunk
                                best, best_d, best_m, edge, done = _chunk_flat(
                                    dsf, base, z0, m0, m1, tin, tout, din, dout, doff, t_end, res,
                                    best, best_d, best_m, edge)
                                if done:
                                    break
                            else:
                                best, best_d, best_m, edge, done = _chunk_exact(
                                    dsm, r0, c0, z0, res, m0, m1, tin, tout, drow, dcol, t_end,
                                    a, scan_only, best, best_d, best_m, edge)
                                if done:
                                    break
                            q += 1
                        if best_m < 0:
                            best = -np.inf  # no cell in range (a seed is always met again)
                        if t_leave < t_max - CORNER_EPS:
                            # A corner exit needs both exit coordinates on grid lines
                            # (to ~1e-8); most rays fail this cheap test.
                            ue = c0 + 0.5 + de * t_leave
                            ve = r0 + 0.5 - dn * t_leave
                            if (abs(ue - math.floor(ue + 0.5)) < 1e-6
                                    and abs(ve - math.floor(ve + 0.5)) < 1e-6):
                                best, best_d, _ = _exit_corner(dsm, c0 + 0.5, r0 + 0.5, de, -dn,
                                                               z0, res, t_leave, a, best, best_d,
                                                               0.0)
                        seed_m[iyu, ixu] = best_m - s0 if best_m >= 0 else -1
                        o_tan[ku, iyu, ixu] = best
                        o_d[ku, iyu, ixu] = best_d
                        o_edge[ku, iyu, ixu] = edge


# --------------------------------------------------------------------------
# Max-height pyramid and the fast (pruned) kernels.  Every pruning rule
# below compares an upper bound of what a block (or the rest of a ray) can
# reach with the maximum found so far, so results equal the plain kernels.
# --------------------------------------------------------------------------

@jit
def build_pyramid(dsm, n_lev):
    """Maxima and nodata flags of ``2**l`` square blocks, ``l = 1 .. n_lev``.

    Returns ``(hmx, nanf, off, nr, nc, n_nan)``: block ``(br, bc)`` of level
    ``l`` is entry ``off[l] + br * nc[l] + bc`` of the flat ``hmx`` (maximum
    height, NaN ignored, -inf if none) and ``nanf`` (1 if it holds nodata);
    ``n_nan`` counts the nodata cells.
    """
    nrow, ncol = dsm.shape
    off = np.zeros(n_lev + 1, np.int64)
    nr = np.zeros(n_lev + 1, np.int64)
    nc = np.zeros(n_lev + 1, np.int64)
    total = 0
    for lv in range(1, n_lev + 1):
        nr[lv] = (nrow + (1 << lv) - 1) >> lv
        nc[lv] = (ncol + (1 << lv) - 1) >> lv
        off[lv] = total
        total += nr[lv] * nc[lv]
    hmx = np.empty(total)
    nanf = np.empty(total, np.uint8)
    n_nan = 0
    w = nc[1]
    o = off[1]
    for br in range(nr[1]):
        ra = 2 * br
        rb = ra + 1 if ra + 1 < nrow else ra  # odd sizes: repeat the last row/col
        for bc in range(w):
            ca = 2 * bc
            cb = ca + 1 if ca + 1 < ncol else ca
            h0 = dsm[ra, ca]
            h1 = dsm[ra, cb]
            h2 = dsm[rb, ca]
            h3 = dsm[rb, cb]
            m = -np.inf
            m = h0 if h0 > m else m  # NaN compares false: ignored
            m = h1 if h1 > m else m
            m = h2 if h2 > m else m
            m = h3 if h3 > m else m
            hmx[o + br * w + bc] = m
            nanf[o + br * w + bc] = (h0 != h0) | (h1 != h1) | (h2 != h2) | (h3 != h3)
    for r in range(nrow):
        for c in range(ncol):
            n_nan += dsm[r, c] != dsm[r, c]
    for lv in range(2, n_lev + 1):
        o = off[lv]
        w = nc[lv]
        po = off[lv - 1]
        pw = nc[lv - 1]
        ph = nr[lv - 1]
        for br in range(nr[lv]):
            for bc in range(w):
                m = -np.inf
                f = 0
                for pr in range(2 * br, min(2 * br + 2, ph)):
                    for pc in range(2 * bc, min(2 * bc + 2, pw)):
                        j = po + pr * pw + pc
                        if hmx[j] > m:
                            m = hmx[j]
                        f |= nanf[j]
                hmx[o + br * w + bc] = m
                nanf[o + br * w + bc] = f
    return hmx, nanf, off, nr, nc, n_nan


@jit
def _box_dist(x_lo, x_hi, y_lo, y_hi):
    """Nearest and farthest distance of a box from the origin."""
    ddx = x_lo if x_lo > 0.0 else (-x_hi if x_hi < 0.0 else 0.0)
    ddy = y_lo if y_lo > 0.0 else (-y_hi if y_hi < 0.0 else 0.0)
    fx = x_hi if x_hi > -x_lo else -x_lo
    fy = y_hi if y_hi > -y_lo else -y_lo
    return math.sqrt(ddx * ddx + ddy * ddy), math.sqrt(fx * fx + fy * fy)


@jit
def _bound(hm, z0, d_in, d_out, a):
    """Upper bound of tan(el) of any cell top <= ``hm`` at distances [d_in, d_out]."""
    num, d = _target(hm, z0, d_in, d_out, a)
    v = num / d
    return v + 1e-12 * abs(v)  # head-room for rounding: never prune a tie


@jit
def _seed_ray(dsm, u0, v0, z0, res, de, dn, t_max, dh_max, a):
    """Cell of the highest elevation on one ray (simplified traversal), or (-1, -1).

    Only used to seed sector maxima, so corner side cells and nodata are
    ignored; the cell found is then evaluated exactly.
    """
    nrow, ncol = dsm.shape
    du = de
    dv = -dn
    c, sc, tmx, tdx, tlx = _setup_axis(u0, du, ncol)
    r, sr, tmy, tdy, tly = _setup_axis(v0, dv, nrow)
    t_leave = tlx if tlx < tly else tly
    t_end = t_max if t_max < t_leave else t_leave
    best = -np.inf
    br = -1
    bc = -1
    t_in = 0.0
    while True:
        t_out = tmx if tmx < tmy else tmy
        if t_in > CORNER_EPS:
            h = dsm[r, c]
            if h == h:
                d_in = t_in * res
                if dh_max > 0.0 and dh_max <= best * d_in:
                    break
                t_o = t_out if t_out < t_end else t_end
                num, d = _target(h, z0, d_in, t_o * res, a)
                if num > best * d:
                    best = num / d
                    br = r
                    bc = c
        if t_out >= t_end:
            break
        c, r, tmx, tmy = _dda_step(c, r, sc, sr, tmx, tmy, tdx, tdy, False)
        if r < 0 or r >= nrow or c < 0 or c >= ncol:
            break
        t_in = t_out
    return br, bc


@jit
def _fast_cell(dsm, r, c, r0, c0, u0, v0, z0, res, az0, step, n_az, rad, a, only_k, best, bd,
               be, bn, bh, edge, px, py, qx, qy, bkey):
    """:func:`_sector_cell` that skips sectors the cell cannot raise (exact).

    With ``only_k >= 0`` only that sector is updated.  Ties are broken by
    :func:`sector_station`'s ring order around cell ``(r0, c0)``.
    """
    h = dsm[r, c]
    x_lo = (c - u0) * res
    x_hi = (c + 1 - u0) * res
    y_lo = (v0 - r - 1) * res
    y_hi = (v0 - r) * res
    ddx = x_lo if x_lo > 0.0 else (-x_hi if x_hi < 0.0 else 0.0)
    ddy = y_lo if y_lo > 0.0 else (-y_hi if y_hi < 0.0 else 0.0)
    dd2 = ddx * ddx + ddy * ddy
    if dd2 >= rad * rad or dd2 <= (CORNER_EPS * res) ** 2:
        return
    bnd = np.inf
    if h == h:
        dmin, dmax = _box_dist(x_lo, x_hi, y_lo, y_hi)
        bnd = _bound(h, z0, dmin, dmax if dmax < rad else rad, a)
    dr = r - r0
    dc = c - c0
    ring = max(abs(dr), abs(dc))
    key = (ring << 40) + (dr + ring) * (2 * ring + 1) + dc + ring
    kmin, kmax = _sector_span(x_lo, x_hi, y_lo, y_hi, az0, step, 1e-9)
    for k in range(kmin, kmax + 1):
        kk = k % n_az
        if only_k >= 0 and kk != only_k:
            continue
        if h != h:
            if edge[kk]:
                continue
        elif bnd < best[kk]:
            continue
        _sector_eval(h, x_lo, x_hi, y_lo, y_hi, z0, res, az0, step, k, kk, rad, a,
                     best, bd, be, bn, bh, edge, px, py, qx, qy, key, bkey)


LEAF_LEVEL = 2  # pyramid level whose blocks are scanned cell by cell


@jit
def sector_station_fast(dsm, hmx, nanf, off, pnr, pnc, u0, v0, z0, res, az0, step, n_az,
                        rad, hmax, a, best, bd, be, bn, bh, edge):
    """:func:`sector_station` pruned with the max-height pyramid (same result).

    The cells crossed by each sector's boundary rays seed the maxima; then
    the pyramid is walked depth first, nearest blocks first, and a block is
    only opened if its maximum height, at its nearest distance, could beat
    the current maximum of one of the sectors it overlaps (or it holds
    nodata that could still set a sector's ``edge``).  Cells that pass are
    clipped exactly like :func:`sector_station` does.
    """
    nrow, ncol = dsm.shape
    n_lev = off.shape[0] - 1
    _sector_init(nrow, ncol, u0, v0, res, az0, step, n_az, rad, best, bd, be, bn, bh, edge)
    px = np.empty(8)
    py = np.empty(8)
    qx = np.empty(8)
    qy = np.empty(8)
    bkey = np.zeros(n_az, np.int64)
    r0 = min(max(int(math.floor(v0)), 0), nrow - 1)
    c0 = min(max(int(math.floor(u0)), 0), ncol - 1)
    t_max = rad / res
    for j in range(n_az):
        b = az0 + (j - 0.5) * step
        de = math.sin(b)
        dn = math.cos(b)
        if abs(de) < 1e-15:
            de = 0.0
        if abs(dn) < 1e-15:
            dn = 0.0
        rr, cc = _seed_ray(dsm, u0, v0, z0, res, de, dn, t_max, hmax - z0, a)
        if rr >= 0:
            for kk in (j - 1 if j > 0 else n_az - 1, j):
                _fast_cell(dsm, rr, cc, r0, c0, u0, v0, z0, res, az0, step, n_az, rad, a, kk,
                           best, bd, be, bn, bh, edge, px, py, qx, qy, bkey)
    # Depth-first walk; top blocks pushed farthest first.
    ntop = pnr[n_lev] * pnc[n_lev]
    cap = ntop + 4 * (n_lev + 1)
    s_l = np.empty(cap, np.int64)
    s_r = np.empty(cap, np.int64)
    s_c = np.empty(cap, np.int64)
    dtop = np.empty(ntop)
    for i in range(ntop):
        br = i // pnc[n_lev]
        bc = i % pnc[n_lev]
        sz = 1 << n_lev
        dmin, _ = _box_dist((bc * sz - u0) * res, ((bc + 1) * sz - u0) * res,
                            (v0 - (br + 1) * sz) * res, (v0 - br * sz) * res)
        dtop[i] = dmin
    order = np.argsort(-dtop)
    sp = 0
    for i in order:
        s_l[sp] = n_lev
        s_r[sp] = i // pnc[n_lev]
        s_c[sp] = i % pnc[n_lev]
        sp += 1
    cd = np.empty(4)
    ci = np.empty(4, np.int64)
    while sp > 0:
        sp -= 1
        lv = s_l[sp]
        br = s_r[sp]
        bc = s_c[sp]
        sz = 1 << lv
        r_lo = br * sz
        c_lo = bc * sz
        r_hi = min(r_lo + sz, nrow)
        c_hi = min(c_lo + sz, ncol)
        x_lo = (c_lo - u0) * res
        x_hi = (c_hi - u0) * res
        y_lo = (v0 - r_hi) * res
        y_hi = (v0 - r_lo) * res
        dmin, dmax = _box_dist(x_lo, x_hi, y_lo, y_hi)
        if dmin >= rad:
            continue
        idx = off[lv] + br * pnc[lv] + bc
        hm = hmx[idx]
        has_n = nanf[idx] != 0
        if hm == -np.inf and not has_n:
            continue
        if dmin > 2.0 * CORNER_EPS * res:
            bnd = -np.inf
            if hm > -np.inf:
                bnd = _bound(hm, z0, dmin, dmax if dmax < rad else rad, a)
            kmin, kmax = _sector_span(x_lo, x_hi, y_lo, y_hi, az0, step, 1e-6)
            need = False
            for k in range(kmin, kmax + 1):
                kk = k % n_az
                if bnd >= best[kk] or (has_n and not edge[kk]):
                    need = True
                    break
            if not need:
                continue
        if lv <= LEAF_LEVEL:
            for r in range(r_lo, r_hi):
                for c in range(c_lo, c_hi):
                    # np.int64, not a literal -1: one compile of _fast_cell, not two
                    _fast_cell(dsm, r, c, r0, c0, u0, v0, z0, res, az0, step, n_az, rad, a,
                               np.int64(-1), best, bd, be, bn, bh, edge, px, py, qx, qy, bkey)
            continue
        # Children, nearest on top of the stack.
        n_ch = 0
        for q in range(4):
            cr = 2 * br + (q >> 1)
            cc = 2 * bc + (q & 1)
            if cr >= pnr[lv - 1] or cc >= pnc[lv - 1]:
                continue
            h2 = sz >> 1
            d2, _ = _box_dist((cc * h2 - u0) * res, ((cc + 1) * h2 - u0) * res,
                              (v0 - (cr + 1) * h2) * res, (v0 - cr * h2) * res)
            cd[n_ch] = d2
            ci[n_ch] = q
            n_ch += 1
        for _ in range(n_ch):
            jmax = 0
            for j in range(1, n_ch):
                if cd[j] > cd[jmax]:
                    jmax = j
            q = ci[jmax]
            cd[jmax] = -1.0
            s_l[sp] = lv - 1
            s_r[sp] = 2 * br + (q >> 1)
            s_c[sp] = 2 * bc + (q & 1)
            sp += 1


@jit(parallel=True)
def batch_sectors_fast(dsm, hmx, nanf, off, pnr, pnc, us, vs, zs, res, az0s, step, n_az,
                       rad, hmax, a, o_tan, o_d, o_e, o_n, o_h, o_edge):
    """:func:`batch_sectors` through :func:`sector_station_fast`."""
    for i in prange(us.shape[0]):
        if zs[i] != zs[i]:
            continue
        sector_station_fast(dsm, hmx, nanf, off, pnr, pnc, us[i], vs[i], zs[i], res, az0s[i],
                            step, n_az, rad, hmax, a, o_tan[i], o_d[i], o_e[i], o_n[i],
                            o_h[i], o_edge[i])


@jit(parallel=True, serial_below=(0, 1 << 14))
def tan_to_deg(t):
    """``t[i] = degrees(atan(t[i]))`` in place (1-D); threads only for large arrays.

    libm's ``atan`` like the brute-force reference (and numpy on AVX2).
    """
    n = t.shape[0]
    if n < 1 << 14:  # a thread launch costs more
        for i in range(n):
            t[i] = _deg(t[i])
    else:
        for i in prange(n):
            t[i] = _deg(t[i])


@jit(inline="always")
def _deg(t):
    """The one tangent -> degrees conversion (every path agrees bit for bit)."""
    return math.degrees(math.atan(t))


@jit(parallel=True)
def az_to_node_major(tan, dist, edge, el_out, d_out, e_out):
    """Azimuth-major ``(n_az, n)`` grid outputs to node-major ``(n, n_az)``:
    ``el_out[i, k] = degrees(atan(tan[k, i]))`` (as :func:`tan_to_deg`),
    ``d_out[i, k] = dist[k, i]``, ``e_out[i, k] = edge[k, i]``."""
    n_az, n = tan.shape
    for b in prange((n + 7) // 8):  # 8 nodes: one cache line of each source row
        for i in range(8 * b, min(8 * b + 8, n)):
            for k in range(n_az):
                el_out[i, k] = _deg(tan[k, i])
                d_out[i, k] = dist[k, i]
                e_out[i, k] = edge[k, i]


@jit
def any_inf(arr):
    """Does the array hold +-inf?"""
    n = 0
    for v in arr.ravel():
        n += (v == np.inf) | (v == -np.inf)  # branch-free: vectorises
    return n > 0


@jit
def nan_cells(dsm, n):
    """Rows and columns of the ``n`` nodata cells, row by row."""
    rr = np.empty(n, np.int64)
    cc = np.empty(n, np.int64)
    m = 0
    for r in range(dsm.shape[0]):
        for c in range(dsm.shape[1]):
            if dsm[r, c] != dsm[r, c]:
                rr[m] = r
                cc[m] = c
                m += 1
    return rr, cc


@jit
def batch_sectors_fast_serial(dsm, hmx, nanf, off, pnr, pnc, us, vs, zs, res, az0s, step,
                              n_az, rad, hmax, a, o_tan, o_d, o_e, o_n, o_h, o_edge):
    """Serial :func:`batch_sectors_fast`, for a handful of stations."""
    for i in range(us.shape[0]):
        if zs[i] != zs[i]:
            continue
        sector_station_fast(dsm, hmx, nanf, off, pnr, pnc, us[i], vs[i], zs[i], res, az0s[i],
                            step, n_az, rad, hmax, a, o_tan[i], o_d[i], o_e[i], o_n[i],
                            o_h[i], o_edge[i])
