"""Numba kernels for the batch weighted-least-squares position solution.

Private: :mod:`gisvis.gnss.wls` validates the measurement table, packs it into
the ragged arrays below and unpacks the results.  Epoch ``e`` owns rows
``offsets[e]:offsets[e + 1]``; every row there is usable (finite pseudorange,
satellite position and a positive weight).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from gisvis._jit import jit
from gisvis.geo import WGS84_A_M as _WGS84_A
from gisvis.geo import WGS84_E2 as _WGS84_E2
from gisvis.gnss.constants import C_MPS, OMEGA_E

# _geodetic_lat_lon: the compiled epoch loop needs the geodetic latitude inline (Bowring);
# everywhere else the one ECEF -> geodetic conversion is gisvis.geo.ecef_to_geodetic.

#: Status codes per epoch.
OK, INSUFFICIENT, NOT_CONVERGED, SINGULAR = 0, 1, 2, 3


@jit(inline="always")
def _design_row(sv, i, x, sagnac, U):
    """Row ``i`` of the geometric part of the design matrix (``U[i] = -unit vector``); return
    the geometric range.  The clock part of the row is one-hot (a 1 in column ``3 + k``), so
    it is never stored.  With ``sagnac`` the Earth turns by omega_E * tau during the flight,
    so the transmit-frame position is rotated into the receive-time frame first."""
    sx, sy, sz = sv[i, 0], sv[i, 1], sv[i, 2]
    if sagnac:
        tau = math.sqrt((sx - x[0]) ** 2 + (sy - x[1]) ** 2 + (sz - x[2]) ** 2) / C_MPS
        th = OMEGA_E * tau
        c, s = math.cos(th), math.sin(th)
        sx, sy = c * sx + s * sy, -s * sx + c * sy
    dx, dy, dz = sx - x[0], sy - x[1], sz - x[2]
    rho = math.sqrt(dx * dx + dy * dy + dz * dz)
    U[i, 0] = -dx / rho
    U[i, 1] = -dy / rho
    U[i, 2] = -dz / rho
    return rho


@jit(inline="always")
def _accumulate(N, b, U, i, k, wi, ri):
    """Add row ``i`` (geometric part ``U[i]``, clock column ``3 + k``, weight ``wi``) to the lower
    triangle of ``N = H^T W H`` and to ``b = H^T W r``.

    Same products, same row order as the dense ``N[a, c] += (H[i, a] w) H[i, c]`` loop: the
    skipped terms are exact zeros, so the sums are bitwise those of the dense loop."""
    c = 3 + k
    h0, h1, h2 = U[i, 0] * wi, U[i, 1] * wi, U[i, 2] * wi
    N[0, 0] += h0 * U[i, 0]
    N[1, 0] += h1 * U[i, 0]
    N[1, 1] += h1 * U[i, 1]
    N[2, 0] += h2 * U[i, 0]
    N[2, 1] += h2 * U[i, 1]
    N[2, 2] += h2 * U[i, 2]
    N[c, 0] += wi * U[i, 0]
    N[c, 1] += wi * U[i, 1]
    N[c, 2] += wi * U[i, 2]
    N[c, c] += wi * 1.0
    b[0] += h0 * ri
    b[1] += h1 * ri
    b[2] += h2 * ri
    b[c] += wi * ri


@jit
def _cholesky(A, n, L):
    """Lower Cholesky factor of SPD ``A[:n, :n]`` (lower triangle read) into ``L``; False if not SPD."""
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 1e-300:
            return False
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    return True


@jit
def _cholesky_backsolve(L, b, n, x, y):
    """Solve ``L L^T x = b`` (``y`` is scratch)."""
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]


@jit
def _geodetic_lat_lon(x, y, z):
    """Geodetic latitude/longitude (radians) by Bowring's formula (DOP rotation only)."""
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    b = _WGS84_A * math.sqrt(1.0 - _WGS84_E2)
    ep2 = _WGS84_E2 / (1.0 - _WGS84_E2)
    th = math.atan2(z * _WGS84_A, p * b)
    lat = math.atan2(z + ep2 * b * math.sin(th) ** 3, p - _WGS84_E2 * _WGS84_A * math.cos(th) ** 3)
    return lat, lon


@jit
def _epoch(sv, pr, w, grp, n_groups, x0, sagnac, max_iter, tol_m, pos_out, clk_out, dop_out, res_out):
    """One epoch, rows already sliced.  Returns (status, n_iter).

    The design matrix is ``[U | one-hot clocks]``; only ``U`` (M, 3) and the clock column
    of each row are kept, and the normal equations are accumulated sparsely (lower
    triangle only, all the Cholesky factorisation reads)."""
    m = pr.shape[0]
    col = np.full(n_groups, -1, np.int64)
    ng = 0
    for i in range(m):
        if col[grp[i]] < 0:
            col[grp[i]] = ng
            ng += 1
    nu = 3 + ng
    if m < nu:
        return INSUFFICIENT, 0
    kk = np.empty(m, np.int64)
    for i in range(m):
        kk[i] = col[grp[i]]
    x = np.zeros(nu)
    x[0], x[1], x[2] = x0[0], x0[1], x0[2]
    U = np.empty((m, 3))
    N = np.empty((nu, nu))
    L = np.zeros((nu, nu))
    b = np.empty(nu)
    d = np.empty(nu)
    y = np.empty(nu)
    status = NOT_CONVERGED
    it = 0
    for it in range(1, max_iter + 1):
        N[:, :] = 0.0
        b[:] = 0.0
        for i in range(m):
            k = kk[i]
            ri = pr[i] - (_design_row(sv, i, x, sagnac, U) + x[3 + k])
            _accumulate(N, b, U, i, k, w[i], ri)
        if not _cholesky(N, nu, L):
            return SINGULAR, it
        _cholesky_backsolve(L, b, nu, d, y)
        nd = 0.0
        for a in range(nu):
            x[a] += d[a]
            nd += d[a] * d[a]
        if math.sqrt(nd) < tol_m:
            status = OK
            break
    # Final residuals and design at the solution; DOP from the unweighted geometry
    # (the usual definition): G = H^T H, Q = G^-1 column by column from one factorisation.
    N[:, :] = 0.0
    for i in range(m):
        k = kk[i]
        ri = pr[i] - (_design_row(sv, i, x, sagnac, U) + x[3 + k])
        res_out[i] = ri
        _accumulate(N, b, U, i, k, 1.0, 0.0)
    if not _cholesky(N, nu, L):
        return SINGULAR, it
    Q = np.zeros((nu, nu))
    e = np.zeros(nu)
    qa = np.empty(nu)
    for a in range(nu):
        e[:] = 0.0
        e[a] = 1.0
        _cholesky_backsolve(L, e, nu, qa, y)
        # An element loop, not ``Q[:, a] = qa``: numba's slice copy brings a shape check
        # whose error message compiles numba's string formatting (~2.5 s of a first run).
        for r in range(nu):
            Q[r, a] = qa[r]
    lat, lon = _geodetic_lat_lon(x[0], x[1], x[2])
    sl, cl, sp, cp = math.sin(lon), math.cos(lon), math.sin(lat), math.cos(lat)
    R = np.empty((3, 3))  # not np.array of nested lists: that compiles numba's list code
    R[0, 0], R[0, 1], R[0, 2] = -sl, cl, 0.0
    R[1, 0], R[1, 1], R[1, 2] = -sp * cl, -sp * sl, cp
    R[2, 0], R[2, 1], R[2, 2] = cp * cl, cp * sl, sp
    Qe = np.zeros((3, 3))
    for a in range(3):
        for c2 in range(3):
            acc = 0.0
            for k1 in range(3):
                for k2 in range(3):
                    acc += R[a, k1] * Q[k1, k2] * R[c2, k2]
            Qe[a, c2] = acc
    tr = 0.0
    for a in range(nu):
        tr += Q[a, a]
    dop_out[0] = math.sqrt(tr)
    dop_out[1] = math.sqrt(Q[0, 0] + Q[1, 1] + Q[2, 2])
    dop_out[2] = math.sqrt(Qe[0, 0] + Qe[1, 1])
    dop_out[3] = math.sqrt(Qe[2, 2])
    pos_out[0], pos_out[1], pos_out[2] = x[0], x[1], x[2]
    for g in range(n_groups):
        if col[g] >= 0:
            clk_out[g] = x[3 + col[g]]
    return status, it


@jit(inline="always")
def _solve_epoch(e, offsets, sv, pr, w, grp, n_groups, x0, sagnac, max_iter, tol_m, pos, clk, dop, status,
                 n_iter, n_used, res):
    a, b = offsets[e], offsets[e + 1]
    n_used[e] = b - a
    st, it = _epoch(sv[a:b], pr[a:b], w[a:b], grp[a:b], n_groups, x0[e], sagnac, max_iter, tol_m,
                    pos[e], clk[e], dop[e], res[a:b])
    status[e] = st
    n_iter[e] = it
    if st == INSUFFICIENT or st == SINGULAR:
        pos[e, :] = np.nan
        clk[e, :] = np.nan
        dop[e, :] = np.nan
        for i in range(a, b):
            res[i] = np.nan


@jit
def _outputs(E, n_groups, n_rows):
    return (np.full((E, 3), np.nan), np.full((E, n_groups), np.nan), np.full((E, 4), np.nan),
            np.zeros(E, np.int8), np.zeros(E, np.int32), np.zeros(E, np.int32), np.full(n_rows, np.nan))


@jit(parallel=True)
def wls_batch(offsets, sv, pr, w, grp, n_groups, x0, sagnac, max_iter, tol_m):
    """All epochs at once, epochs in parallel.

    Returns
    -------
    pos (E, 3), clk (E, n_groups) [NaN where a group is absent], dop (E, 4)
    [gdop, pdop, hdop, vdop], status (E,) int8, n_iter (E,) int32, n_used (E,)
    int32, res (N,) [post-fit residuals, NaN for skipped epochs].
    """
    E = offsets.shape[0] - 1
    pos, clk, dop, status, n_iter, n_used, res = _outputs(E, n_groups, pr.shape[0])
    for e in prange(E):
        _solve_epoch(e, offsets, sv, pr, w, grp, n_groups, x0, sagnac, max_iter, tol_m, pos, clk, dop, status,
                     n_iter, n_used, res)
    return pos, clk, dop, status, n_iter, n_used, res


@jit
def wls_batch_serial(offsets, sv, pr, w, grp, n_groups, x0, sagnac, max_iter, tol_m):
    """:func:`wls_batch` on one thread (same results): for a few hundred epochs (~1 ms of work)
    waking the thread pool costs more than it saves, and on a shared machine a parallel loop
    waits for its slowest thread."""
    E = offsets.shape[0] - 1
    pos, clk, dop, status, n_iter, n_used, res = _outputs(E, n_groups, pr.shape[0])
    for e in range(E):
        _solve_epoch(e, offsets, sv, pr, w, grp, n_groups, x0, sagnac, max_iter, tol_m, pos, clk, dop, status,
                     n_iter, n_used, res)
    return pos, clk, dop, status, n_iter, n_used, res
