"""Satellite states from precise products: SP3 orbits and RINEX clocks, interpolated.

Layer 4 (GNSS engine), beside :mod:`gisvis.gnss.orbits` (broadcast ephemerides); the
files are read by :mod:`gisvis.gnss.readers.sp3`.

* Positions: Lagrange interpolation of the Earth-fixed samples over the ``order + 1``
  nearest epochs (default order 10, i.e. 11 points over the 5/15-min samples); velocity is
  the analytic derivative of the same polynomial.  Outside the sample span, or where a
  sample in the window is missing, the result is NaN (``eph_ok`` False).
* Clocks: linear interpolation of the CLK (or SP3) clock samples between the two
  bracketing samples (gap at most ``max_clock_gap_s``).
* Precise clocks omit the periodic relativistic term, so ``-2 r.v / c^2`` is added
  (``relativity=True``), giving the same meaning as the broadcast clock:
  ``sv_clock_m = c*dt_sv``, added to the pseudorange.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from gisvis.errors import EphemerisError, ParameterError
from gisvis.gnss import _kernels as K
from gisvis.gnss import timesys as ts
from gisvis.gnss.constants import STATE_COLUMNS
from gisvis.gnss.readers.sp3 import ClkData, SP3Data
from gisvis.gnss.signals import normalize_sv

__all__ = ["sp3_states", "sp3_states_rel", "clk_interp"]


def _interp_linear_grouped(keys_sv, keys_t, values, q_sv, q_t, max_gap_s):
    """Linear interpolation per group (sorted by sv, t); NaN across large gaps."""
    cats = pd.Index(sorted(set(keys_sv).union(q_sv.tolist())))
    rc = cats.get_indexer(keys_sv)
    qc = cats.get_indexer(q_sv)
    base = float(np.min(keys_t))
    span = 1e10
    rk = rc * span + (keys_t - base)
    order = np.argsort(rk, kind="stable")
    rk, rc, kt, kv = rk[order], rc[order], keys_t[order], values[order]
    qk = qc * span + (q_t - base)
    hi = np.clip(np.searchsorted(rk, qk, side="right"), 1, len(rk) - 1) if len(rk) > 1 else np.zeros(len(qk), int)
    lo = hi - 1
    ok = (rc[lo] == qc) & (rc[hi] == qc) & (kt[lo] <= q_t) & (q_t <= kt[hi]) & (kt[hi] - kt[lo] <= max_gap_s)
    w = np.where(ok, (q_t - kt[lo]) / np.where(kt[hi] > kt[lo], kt[hi] - kt[lo], 1.0), 0.0)
    val = np.where(ok, kv[lo] + w * (kv[hi] - kv[lo]), np.nan)
    rate = np.where(ok, (kv[hi] - kv[lo]) / np.where(kt[hi] > kt[lo], kt[hi] - kt[lo], 1.0), np.nan)
    # A query exactly on a sample needs no neighbour (isolated samples, last sample).
    for idx in (lo, hi):
        exact = ~ok & (rc[idx] == qc) & (kt[idx] == q_t)
        val = np.where(exact, kv[idx], val)
    return val, rate


def clk_interp(clk: ClkData, sv, gps_time_s, *, max_gap_s=300.0):
    """Linearly interpolated satellite clocks ``(clock_s, drift_sps)``, NaN where unknown.

    ``sv`` may be spelled any way :func:`gisvis.gnss.signals.normalize_sv` accepts.
    """
    r = clk.records
    return _interp_linear_grouped(
        normalize_sv(r["sv"].to_numpy()).astype(str), r["gps_time_s"].to_numpy(np.float64),
        r["clock_s"].to_numpy(np.float64),
        np.atleast_1d(normalize_sv(np.asarray(sv))).astype(str), np.asarray(gps_time_s, np.float64), max_gap_s,
    )


def sp3_states(sp3: SP3Data, sv, gps_time_s, *, clk: ClkData | None = None, order=10, relativity=True,
               max_clock_gap_s=None):
    """Satellite states from precise products.

    Parameters
    ----------
    sp3 : SP3Data
    sv : array_like of str, shape (N,)
        Satellite names, any spelling :func:`gisvis.gnss.signals.normalize_sv`
        accepts ("G5", "G05", "J193", "J01").
    gps_time_s : array_like of float, shape (N,)
        GPS seconds at which to evaluate (the transmit time).
    clk : ClkData, optional
        Clocks to use; default the SP3 clock samples.
    order : int, default 10
        Lagrange polynomial order (``order + 1`` samples; fewer when the
        product is shorter).
    relativity : bool, default True
        Add the periodic relativistic clock term ``-2 r.v / c^2``.
    max_clock_gap_s : float, optional
        Largest gap bridged by the clock interpolation; default 300 s for CLK
        and 1.5 SP3 intervals for SP3 clocks.

    Returns
    -------
    pandas.DataFrame
        Same columns as :func:`gisvis.gnss.orbits.sv_states` (``eph_ok`` True
        where the position is known).

    Raises
    ------
    EphemerisError
        No row can be interpolated.
    ParameterError
        ``order < 1`` or mismatched shapes.
    """
    if int(order) < 1:
        raise ParameterError(f"order must be >= 1, got {order}")
    sv = np.atleast_1d(np.asarray(sv)).astype(str)
    t = np.atleast_1d(np.asarray(gps_time_s, dtype=np.float64))
    if sv.shape != t.shape or sv.ndim != 1:
        raise ParameterError(f"sv and times must be 1-D of equal length, got {sv.shape} and {t.shape}")
    t_ref = float(np.floor(sp3.epochs_gps_s[0]))
    out, ok = sp3_states_rel(sp3, sv, t_ref, t - t_ref, clk, order, relativity, max_clock_gap_s)
    df = pd.DataFrame(out, columns=STATE_COLUMNS)
    df["eph_ok"] = ok
    df.attrs["n_missing"] = int((~ok).sum())
    return df


def sp3_states_rel(sp3, sv, t_ref, dt, clk=None, order=10, relativity=True, max_clock_gap_s=None):
    """:func:`sp3_states` at ``t_ref + dt`` (times relative to a reference, for light-time loops).

    Parameters
    ----------
    sp3 : gisvis.gnss.readers.sp3.SP3Data
    sv : array_like of str, shape (N,)
    t_ref : float
        Reference GPS seconds.
    dt : array_like of float, shape (N,)
        Seconds after ``t_ref``.
    clk, order, relativity, max_clock_gap_s
        As in :func:`sp3_states`.

    Returns
    -------
    out : ndarray, shape (N, 8)
        ``x, y, z`` (m), ``vx, vy, vz`` (m/s), clock (m) and clock drift (m/s) per row,
        in the order of :data:`gisvis.gnss.constants.STATE_COLUMNS`.
    ok : ndarray of bool, shape (N,)
        The position is known.
    """
    sv = np.atleast_1d(normalize_sv(np.asarray(sv))).astype(str)
    dt = np.asarray(dt, dtype=np.float64)
    t = t_ref + dt
    sp3_svs = normalize_sv(np.asarray(sp3.svs, dtype=object)).astype(str)
    isv = pd.Index(sp3_svs).get_indexer(sv).astype(np.int64)
    res = K.lagrange_states(sp3.epochs_gps_s - t_ref, sp3.pos_m, isv, dt, int(order))
    ok = np.all(np.isfinite(res[:, :3]), axis=1)
    if len(sv) and not ok.any():
        raise EphemerisError(f"no row lies within the precise orbits of {', '.join(sp3.files)}")
    if clk is not None:
        c, drift = clk_interp(clk, sv, t, max_gap_s=300.0 if max_clock_gap_s is None else max_clock_gap_s)
    else:
        m, s = np.nonzero(np.isfinite(sp3.clock_s))
        step = np.median(np.diff(sp3.epochs_gps_s)) if len(sp3.epochs_gps_s) > 1 else 0.0
        c, drift = _interp_linear_grouped(
            sp3_svs[s], sp3.epochs_gps_s[m], sp3.clock_s[m, s], sv, t,
            1.5 * step if max_clock_gap_s is None else max_clock_gap_s,
        ) if len(m) else (np.full(len(t), np.nan), np.full(len(t), np.nan))
    if relativity:
        c = c - 2.0 * np.einsum("ij,ij->i", res[:, :3], res[:, 3:6]) / ts.C_MPS**2
    return np.column_stack([res, c * ts.C_MPS, drift * ts.C_MPS]), ok
