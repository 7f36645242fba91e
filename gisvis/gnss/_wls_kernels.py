"""Numba kernels for the batch weighted-least-squares position solution.

Private: :mod:`gisvis.gnss.wls` validates the measurement table, packs it into
the ragged arrays below and unpacks the results.  Epoch ``e`` owns rows
``offsets[e]:offsets[e + 1]``; every row there is usable (finite pseudorange,
satellite position and a positive weight).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from gisvis.gnss.constants import C_MPS, OMEGA_E
_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3

#: Status codes per epoch.
OK, INSUFFICIENT, NOT_CONVERGED, SINGULAR = 0, 1, 2, 3


@njit(cache=True, inline="always")
def _design_row(sv, i, x, k, sagnac, H):
    """Fill row ``i`` of the design matrix (unit vector, clock column ``3 + k``); return the
    geometric range.  With ``sagnac`` the Earth turns by omega_E * tau during the flight,
    so the transmit-frame position is rotated into the receive-time frame first."""
    sx, sy, sz = sv[i, 0], sv[i, 1], sv[i, 2]
    if sagnac:
        tau = math.sqrt((sx - x[0]) ** 2 + (sy - x[1]) ** 2 + (sz - x[2]) ** 2) / C_MPS
        th = OMEGA_E * tau
        c, s = math.cos(th), math.sin(th)
        sx, sy = c * sx + s * sy, -s * sx + c * sy
    dx, dy, dz = sx - x[0], sy - x[1], sz - x[2]
    rho = math.sqrt(dx * dx + dy * dy + dz * dz)
    H[i, 0] = -dx / rho
    H[i, 1] = -dy / rho
    H[i, 2] = -dz / rho
    H[i, 3 + k] = 1.0
    return rho


@njit(cache=True)
def _cholesky_solve(A, b, n):
    """Solve ``A x = b`` for SPD ``A[:n, :n]`` in place of a copy; ok=False if not SPD."""
    L = np.zeros((n, n))
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 1e-300:
            return np.zeros(n), False
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    y = np.zeros(n)
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    x = np.zeros(n)
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    return x, True


@njit(cache=True)
def _geodetic_lat_lon(x, y, z):
    """Geodetic latitude/longitude (radians) by Bowring's formula (DOP rotation only)."""
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    b = _WGS84_A * math.sqrt(1.0 - _WGS84_E2)
    ep2 = _WGS84_E2 / (1.0 - _WGS84_E2)
    th = math.atan2(z * _WGS84_A, p * b)
    lat = math.atan2(z + ep2 * b * math.sin(th) ** 3, p - _WGS84_E2 * _WGS84_A * math.cos(th) ** 3)
    return lat, lon


@njit(cache=True)
def _epoch(sv, pr, w, grp, n_groups, x0, sagnac, max_iter, tol_m, pos_out, clk_out, dop_out, res_out):
    """One epoch, rows already sliced.  Returns (status, n_iter)."""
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
    x = np.zeros(nu)
    x[0], x[1], x[2] = x0[0], x0[1], x0[2]
    H = np.zeros((m, nu))
    r = np.zeros(m)
    status = NOT_CONVERGED
    it = 0
    for it in range(1, max_iter + 1):
        H[:, :] = 0.0
        for i in range(m):
            k = col[grp[i]]
            r[i] = pr[i] - (_design_row(sv, i, x, k, sagnac, H) + x[3 + k])
        N = np.zeros((nu, nu))
        b = np.zeros(nu)
        for i in range(m):
            for a in range(nu):
                ha = H[i, a] * w[i]
                if ha == 0.0:
                    continue
                b[a] += ha * r[i]
                for c2 in range(nu):
                    N[a, c2] += ha * H[i, c2]
        d, ok = _cholesky_solve(N, b, nu)
        if not ok:
            return SINGULAR, it
        nd = 0.0
        for a in range(nu):
            x[a] += d[a]
            nd += d[a] * d[a]
        if math.sqrt(nd) < tol_m:
            status = OK
            break
    # Final residuals and design at the solution.
    for i in range(m):
        k = col[grp[i]]
        res_out[i] = pr[i] - (_design_row(sv, i, x, k, sagnac, H) + x[3 + k])
    # DOP from the unweighted geometry (the usual definition).
    G = np.zeros((nu, nu))
    for i in range(m):
        for a in range(nu):
            for c2 in range(nu):
                G[a, c2] += H[i, a] * H[i, c2]
    Q = np.zeros((nu, nu))
    for a in range(nu):
        e = np.zeros(nu)
        e[a] = 1.0
        qa, ok = _cholesky_solve(G, e, nu)
        if not ok:
            return SINGULAR, it
        Q[:, a] = qa
    lat, lon = _geodetic_lat_lon(x[0], x[1], x[2])
    sl, cl, sp, cp = math.sin(lon), math.cos(lon), math.sin(lat), math.cos(lat)
    R = np.array([[-sl, cl, 0.0], [-sp * cl, -sp * sl, cp], [cp * cl, cp * sl, sp]])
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


@njit(cache=True, parallel=True)
def wls_batch(offsets, sv, pr, w, grp, n_groups, x0, sagnac, max_iter, tol_m):
    """All epochs at once.

    Returns
    -------
    pos (E, 3), clk (E, n_groups) [NaN where a group is absent], dop (E, 4)
    [gdop, pdop, hdop, vdop], status (E,) int8, n_iter (E,) int32, n_used (E,)
    int32, res (N,) [post-fit residuals, NaN for skipped epochs].
    """
    E = offsets.shape[0] - 1
    pos = np.full((E, 3), np.nan)
    clk = np.full((E, n_groups), np.nan)
    dop = np.full((E, 4), np.nan)
    status = np.zeros(E, np.int8)
    n_iter = np.zeros(E, np.int32)
    n_used = np.zeros(E, np.int32)
    res = np.full(pr.shape[0], np.nan)
    for e in prange(E):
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
    return pos, clk, dop, status, n_iter, n_used, res
