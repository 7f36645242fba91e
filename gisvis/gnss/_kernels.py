"""Numba kernels for satellite states (private; see orbits.py / sp3.py).

Times are float64 seconds relative to a caller-chosen integer reference epoch,
so they stay small and keep sub-nanosecond resolution.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from gisvis._jit import jit
from gisvis.gnss.constants import GLO_AE_M as GLO_AE
from gisvis.gnss.constants import GLO_GM as GLO_MU
from gisvis.gnss.constants import GLO_J2
from gisvis.gnss.constants import GLO_OMEGA_E as GLO_WE

# Columns of the Keplerian parameter matrix built by orbits._kepler_params.
K_TOE, K_TOC, K_AF0, K_AF1, K_AF2, K_CRS, K_DN, K_M0, K_CUC, K_E, K_CUS, K_SQA = range(12)
K_CIC, K_OM0, K_CIS, K_I0, K_CRC, K_OMG, K_OMD, K_IDOT, K_TOESOW, K_MU, K_WE, K_F, K_GEO = range(12, 25)
N_KEPLER = 25

# GLONASS parameter matrix: toe, clock bias (-tau_n), gamma_n, x y z, vx vy vz, ax ay az.
N_GLONASS = 12

_SIN5 = math.sin(math.radians(-5.0))
_COS5 = math.cos(math.radians(-5.0))

# GLONASS ICD (PZ-90) constants: GLO_MU, GLO_AE, GLO_J2, GLO_WE (from gisvis.gnss.constants).
GLO_STEP_S = 60.0


@jit(inline="always")
def _kepler_one(p, t, out):
    tk = t - p[K_TOE]
    mu = p[K_MU]
    we = p[K_WE]
    sqa = p[K_SQA]
    a = sqa * sqa
    n0 = math.sqrt(mu / (a * a * a))
    n = n0 + p[K_DN]
    m = p[K_M0] + n * tk
    e = p[K_E]
    ek = m
    for _ in range(30):
        d = (ek - e * math.sin(ek) - m) / (1.0 - e * math.cos(ek))
        ek -= d
        if abs(d) < 1e-15:
            break
    sin_e = math.sin(ek)
    cos_e = math.cos(ek)
    one_ecos = 1.0 - e * cos_e
    sq1e2 = math.sqrt(1.0 - e * e)
    vk = math.atan2(sq1e2 * sin_e, cos_e - e)
    phi = vk + p[K_OMG]
    s2 = math.sin(2.0 * phi)
    c2 = math.cos(2.0 * phi)
    u = phi + p[K_CUS] * s2 + p[K_CUC] * c2
    r = a * one_ecos + p[K_CRS] * s2 + p[K_CRC] * c2
    inc = p[K_I0] + p[K_IDOT] * tk + p[K_CIS] * s2 + p[K_CIC] * c2
    # Rates (analytic derivatives of the IS-GPS-200 equations).
    ek_dot = n / one_ecos
    vk_dot = ek_dot * sq1e2 / one_ecos
    u_dot = vk_dot * (1.0 + 2.0 * (p[K_CUS] * c2 - p[K_CUC] * s2))
    r_dot = a * e * sin_e * ek_dot + 2.0 * vk_dot * (p[K_CRS] * c2 - p[K_CRC] * s2)
    i_dot = p[K_IDOT] + 2.0 * vk_dot * (p[K_CIS] * c2 - p[K_CIC] * s2)
    geo = p[K_GEO] > 0.5
    if geo:
        om = p[K_OM0] + p[K_OMD] * tk - we * p[K_TOESOW]
        om_dot = p[K_OMD]
    else:
        om = p[K_OM0] + (p[K_OMD] - we) * tk - we * p[K_TOESOW]
        om_dot = p[K_OMD] - we
    cu = math.cos(u)
    su = math.sin(u)
    xp = r * cu
    yp = r * su
    xp_dot = r_dot * cu - r * u_dot * su
    yp_dot = r_dot * su + r * u_dot * cu
    co = math.cos(om)
    so = math.sin(om)
    ci = math.cos(inc)
    si = math.sin(inc)
    x = xp * co - yp * ci * so
    y = xp * so + yp * ci * co
    z = yp * si
    vx = xp_dot * co - yp_dot * ci * so + yp * si * i_dot * so - om_dot * y
    vy = xp_dot * so + yp_dot * ci * co - yp * si * i_dot * co + om_dot * x
    vz = yp_dot * si + yp * ci * i_dot
    if geo:
        # BeiDou GEO: orbit given in a frame tilted by -5 deg about x, then Earth rotation.
        y1 = _COS5 * y + _SIN5 * z
        z1 = -_SIN5 * y + _COS5 * z
        vy1 = _COS5 * vy + _SIN5 * vz
        vz1 = -_SIN5 * vy + _COS5 * vz
        th = we * tk
        ct = math.cos(th)
        st = math.sin(th)
        x2 = ct * x + st * y1
        y2 = -st * x + ct * y1
        vx2 = ct * vx + st * vy1 + we * (-st * x + ct * y1)
        vy2 = -st * vx + ct * vy1 + we * (-ct * x - st * y1)
        x, y, z, vx, vy, vz = x2, y2, z1, vx2, vy2, vz1
    out[0] = x
    out[1] = y
    out[2] = z
    out[3] = vx
    out[4] = vy
    out[5] = vz
    dtc = t - p[K_TOC]
    rel = p[K_F] * e * sqa * sin_e
    out[6] = p[K_AF0] + p[K_AF1] * dtc + p[K_AF2] * dtc * dtc + rel
    out[7] = p[K_AF1] + 2.0 * p[K_AF2] * dtc + p[K_F] * e * sqa * cos_e * ek_dot


@jit(parallel=True, serial_below=(2, 1 << 15))
def kepler_states(params, rec, t):
    """States from Keplerian records: ``params[rec[j]]`` at time ``t[j]``.

    Returns (n, 8): x y z [m], vx vy vz [m/s], clock [s] (no group delay),
    clock drift [s/s]; NaN where ``rec[j] < 0``.
    """
    n = t.shape[0]
    out = np.full((n, 8), np.nan)
    for j in prange(n):
        k = rec[j]
        if k >= 0:
            _kepler_one(params[k], t[j], out[j])
    return out


@jit(inline="always")
def _glo_deriv(s, acc, d):
    x, y, z, vx, vy, vz = s[0], s[1], s[2], s[3], s[4], s[5]
    r2 = x * x + y * y + z * z
    r = math.sqrt(r2)
    r3 = r2 * r
    a = 1.5 * GLO_J2 * GLO_MU * GLO_AE * GLO_AE / (r2 * r3)
    b = 5.0 * z * z / r2
    c = -GLO_MU / r3 - a * (1.0 - b)
    w2 = GLO_WE * GLO_WE
    d[0] = vx
    d[1] = vy
    d[2] = vz
    d[3] = (c + w2) * x + 2.0 * GLO_WE * vy + acc[0]
    d[4] = (c + w2) * y - 2.0 * GLO_WE * vx + acc[1]
    d[5] = (c - 2.0 * a) * z + acc[2]


@jit
def _glo_one(p, t, out):
    dt = t - p[0]
    nstep = max(1, int(math.ceil(abs(dt) / GLO_STEP_S)))
    h = dt / nstep
    s = np.empty(6)
    for i in range(6):
        s[i] = p[3 + i]
    acc = p[9:12]
    k1 = np.empty(6)
    k2 = np.empty(6)
    k3 = np.empty(6)
    k4 = np.empty(6)
    w = np.empty(6)
    for _ in range(nstep):
        _glo_deriv(s, acc, k1)
        for i in range(6):
            w[i] = s[i] + 0.5 * h * k1[i]
        _glo_deriv(w, acc, k2)
        for i in range(6):
            w[i] = s[i] + 0.5 * h * k2[i]
        _glo_deriv(w, acc, k3)
        for i in range(6):
            w[i] = s[i] + h * k3[i]
        _glo_deriv(w, acc, k4)
        for i in range(6):
            s[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    for i in range(6):
        out[i] = s[i]
    out[6] = p[1] + p[2] * dt
    out[7] = p[2]


@jit(parallel=True, serial_below=(2, 1 << 15))
def glonass_states(params, rec, t):
    """GLONASS states by RK4 integration (60 s steps) from the record's epoch."""
    n = t.shape[0]
    out = np.full((n, 8), np.nan)
    for j in prange(n):
        k = rec[j]
        if k >= 0:
            _glo_one(params[k], t[j], out[j])
    return out


@jit(parallel=True, serial_below=(3, 1 << 15))
def lagrange_states(epochs, pos, isv, t, order):
    """Lagrange interpolation of sampled positions and their time derivative.

    ``epochs`` (m,) increasing, relative seconds; ``pos`` (m, nsv, 3);
    ``isv[j]`` the satellite column (-1 = unknown).  The ``order + 1`` samples
    nearest to ``t[j]`` are used (fewer when the product is shorter); any NaN
    among them, or ``t`` outside the sample span, gives NaN.
    Returns (n, 6): x y z, vx vy vz.
    """
    n = t.shape[0]
    m = epochs.shape[0]
    npts = min(order + 1, m)
    out = np.full((n, 6), np.nan)
    for j in prange(n):
        s = isv[j]
        tj = t[j]
        if s < 0 or m < 2 or tj < epochs[0] or tj > epochs[m - 1]:
            continue
        # First sample of the window: centre it on tj.
        lo, hi = 0, m
        while lo < hi:
            mid = (lo + hi) // 2
            if epochs[mid] < tj:
                lo = mid + 1
            else:
                hi = mid
        i0 = lo - (npts + 1) // 2
        if npts % 2 == 1 and lo < m and lo > 0 and (tj - epochs[lo - 1]) > (epochs[lo] - tj):
            i0 += 1
        i0 = min(max(i0, 0), m - npts)
        for c in range(3):
            val = 0.0
            der = 0.0
            for a in range(npts):
                ta = epochs[i0 + a]
                la = 1.0
                dla = 0.0
                for b in range(npts):
                    if b == a:
                        continue
                    tb = epochs[i0 + b]
                    den = ta - tb
                    # Product rule for the derivative of prod (t - tb)/(ta - tb).
                    dla = dla * (tj - tb) / den + la / den
                    la = la * (tj - tb) / den
                y = pos[i0 + a, s, c]
                val += la * y
                der += dla * y
            out[j, c] = val
            out[j, 3 + c] = der
    return out
