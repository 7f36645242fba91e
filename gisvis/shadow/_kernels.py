"""Numba kernels of grid shadow matching (private; see :mod:`gisvis.shadow`).

The scorer works on flat arrays: the horizon of every candidate node sampled
at uniform azimuths ``0, step, ..., 360 - step`` and one row per received (or
expected but missing) satellite measurement, already reduced to the
interpolation index/weight of its azimuth, its elevation, its observed LOS
probability and its epoch.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from gisvis._jit import jit


@jit
def azimuth_weights(az_deg, step_deg, n_az):
    """Index of the lower azimuth sample and the linear weight of the upper one."""
    m = az_deg.shape[0]
    i0 = np.empty(m, np.int64)
    t = np.empty(m, np.float64)
    for k in range(m):
        a = az_deg[k] % 360.0
        if a < 0.0:
            a += 360.0
        f = a / step_deg
        j = int(np.floor(f))
        w = f - j
        if j >= n_az:  # a == 360 after rounding
            j -= n_az
        i0[k] = j
        t[k] = w
    return i0, t


@jit(parallel=True)
def score_nodes(horizon_el, i0, t, el_deg, p_los, epoch, n_epochs, soft_deg, out):
    """Per-node, per-epoch shadow-matching score.

    Parameters
    ----------
    horizon_el : float64 (n_nodes, n_az)
        Horizon elevation of each node; NaN = unknown.
    i0, t : (m,)
        From :func:`azimuth_weights`.
    el_deg, p_los : float64 (m,)
        Satellite elevation and observed LOS probability of each measurement.
    epoch : int64 (m,)
        Epoch index of each measurement in ``[0, n_epochs)``.
    soft_deg : float
        0 -> hard prediction (LOS when ``el > horizon``); > 0 -> predicted LOS
        probability ``1 / (1 + exp(-(el - horizon) / soft_deg))``.
    out : float64 (n_nodes, n_epochs)
        Filled with ``sum_k  q_k p_k + (1 - q_k)(1 - p_k)`` per epoch, ``q`` the
        predicted LOS probability; an unknown horizon contributes 0.5.
    """
    n_nodes, n_az = horizon_el.shape
    m = el_deg.shape[0]
    for i in prange(n_nodes):
        for e in range(n_epochs):
            out[i, e] = 0.0
        for k in range(m):
            j0 = i0[k]
            j1 = j0 + 1
            if j1 == n_az:
                j1 = 0
            w = t[k]
            if w == 0.0:
                h = horizon_el[i, j0]
            else:
                h = (1.0 - w) * horizon_el[i, j0] + w * horizon_el[i, j1]
            p = p_los[k]
            if np.isnan(h):
                s = 0.5
            elif soft_deg > 0.0:
                q = 1.0 / (1.0 + np.exp(-(el_deg[k] - h) / soft_deg))
                s = q * p + (1.0 - q) * (1.0 - p)
            elif el_deg[k] > h:
                s = p
            else:
                s = 1.0 - p
            out[i, epoch[k]] += s
    return out
