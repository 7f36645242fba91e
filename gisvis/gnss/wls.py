"""Weighted-least-squares position, clock, velocity and clock-drift solutions.

Measurement model (one row per epoch x satellite x signal of the measurement
table, see :mod:`gisvis.gnss`)::

    pr_corr = pseudorange_m + sv_clock_m - iono_m - tropo_m
            = |R(omega_E tau) s - x| + b_g + noise

``sv_clock_m`` is *added* (convention of :mod:`gisvis.gnss.orbits`: it is
``c * dt_sv``); ``iono_m`` and ``tropo_m`` are positive delays and are
subtracted.  A missing correction column counts as 0, and so does a NaN
correction (the first fix of a session is computed before the receiver
position, hence the atmosphere, is known).  ``b_g`` is one receiver clock bias
per clock group: by default one per constellation (the inter-system biases
are estimated); ``clocks="signal"`` gives one per (constellation, signal) and
``clocks="single"`` one for all (use it when inter-system biases have already
been removed, e.g. with Google's ``IsrbMeters``).

Held inter-system biases (``isb_m=``): with ``b_g = b_ref + isb_g`` and the
ISBs known (e.g. from :func:`estimate_isb` of the all-satellite solution of
the same static session, where they are stable), ``pr_corr - isb_g = rho +
b_ref + noise`` exactly, so only one common clock ``b_ref`` is estimated (4
unknowns whatever the number of constellations).  Rows of a group without a
known ISB are dropped (counted in ``fixes.attrs``).

Nonsense-fix guard: a solved epoch is flagged ``outlier`` when it did not
converge, when its GDOP exceeds ``max_gdop`` (default 50: the geometry
amplifies metre-level errors into hundreds of metres) or when it lies more
than ``max_offset_m`` (default 1,000 m) from a reference position
(``reference_ecef``, default the component-wise median of the converged
fixes).  1 km is far beyond any genuine smartphone code-phase error in a
static session (urban NLOS errors are tens to a few hundred metres), yet far
below the kilometre-to-megametre blunders of a near-singular subset geometry.
:func:`session_mean` leaves flagged epochs out.

Sagnac: ``R(omega_E tau)`` rotates a satellite position given in the ECEF frame
of the transmit time into the frame of the reception time (``tau`` = geometric
travel time, recomputed each iteration).  ``sagnac="auto"`` applies it unless
the table comes from :func:`gisvis.gnss.geometry.add_sv_states` (recognised by
its ``tx_time_gps_s`` column), whose positions are already rotated.

Weights (``weights=``):

* ``"sigma"`` -- ``1 / pseudorange_sigma_m**2`` (Android: from
  ReceivedSvTimeUncertaintyNanos), the paper's choice (section 3.2);
* ``"cn0_el"`` -- ``1 / sigma**2`` with
  ``sigma**2 = a**2 / sin(el)**2 + b**2 * 10**(-cn0/10)``, ``a = 3 m``,
  ``b = 150 m sqrt(Hz)`` (``cn0_el_params=``), a standard elevation + C/N0
  model (RTKLIB-like; 30 dB-Hz at 90 deg -> sigma ~ 5.6 m);
* ``"equal"`` -- ordinary least squares.

Each epoch is solved by Gauss-Newton from ``initial_ecef`` (default the
Earth's centre, clocks 0) until the update norm is below ``tol_m``
(default 1e-4 m) or ``max_iter`` is reached.  An epoch with fewer usable rows
than unknowns (3 + number of clock groups present) is flagged
``status="insufficient"`` and skipped; :class:`InsufficientSatellitesError` is
raised only when no epoch at all can be solved.  DOPs come from the unweighted
geometry: ``gdop = sqrt(trace Q)`` over all unknowns (all clocks included),
``pdop`` over x, y, z, ``hdop``/``vdop`` in the local ENU frame.

Velocity (:func:`solve_velocity`)::

    prr_mps + sv_clock_drift_mps = (v_sv - v) . u + d + noise

with ``u`` the unit vector receiver -> satellite and ``d`` the receiver clock
drift (m/s), common to all constellations (one oscillator); a linear WLS
per epoch, weights ``1 / prr_sigma_mps**2``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from gisvis._validate import finite, one_of, positive, positive_int
from gisvis.errors import InsufficientSatellitesError, ParameterError
from gisvis.geo import ecef_to_geodetic
from gisvis.gnss import _wls_kernels as K

__all__ = [
    "C_MPS",
    "OMEGA_E",
    "SV_POS_COLS",
    "SV_VEL_COLS",
    "column_or",
    "require_columns",
    "corrected_pseudorange",
    "primary_signals",
    "wls_epoch",
    "solve_wls",
    "solve_velocity",
    "line_of_sight",
    "session_mean",
    "estimate_isb",
    "IsbEstimate",
    "ecef_to_geodetic",
]

C_MPS = K.C_MPS
OMEGA_E = K.OMEGA_E
_STATUS = {K.OK: "ok", K.INSUFFICIENT: "insufficient", K.NOT_CONVERGED: "not_converged",
           K.SINGULAR: "singular"}
#: Fewest epochs solved by the parallel kernel (below, one thread: same results, less overhead).
_PARALLEL_MIN_EPOCHS = 1000
_STATUS_NAMES = np.array([_STATUS[k] for k in range(len(_STATUS))], dtype=object)
#: Satellite ECEF position and velocity columns of the measurement table.
SV_POS_COLS = ("sv_x_m", "sv_y_m", "sv_z_m")
SV_VEL_COLS = ("sv_vx_mps", "sv_vy_mps", "sv_vz_mps")


# --------------------------------------------------------------------------- helpers

def column_or(obs, name, default=0.0):
    """A column of a table as float64, or ``default`` everywhere when it is absent.

    Parameters
    ----------
    obs : pandas.DataFrame
    name : str
        Column name.
    default : float
        Value of every row when the column is missing (corrections default to 0).

    Returns
    -------
    ndarray of float64, shape (len(obs),)
    """
    if name in obs.columns:
        return obs[name].to_numpy(np.float64)
    return np.full(len(obs), default, dtype=np.float64)


def require_columns(obs, cols, what):
    """Check that a measurement table is a DataFrame with the given columns.

    Parameters
    ----------
    obs : pandas.DataFrame
        The table to check.
    cols : iterable of str
        Columns that must be present.
    what : str
        The caller's name, which starts the error message.

    Raises
    ------
    ParameterError
        ``obs`` is not a DataFrame, or lacks some of ``cols`` (all missing ones are named).
    """
    if not isinstance(obs, pd.DataFrame):
        raise ParameterError(f"{what} expects a pandas DataFrame measurement table, got {type(obs).__name__}")
    missing = [c for c in cols if c not in obs.columns]
    if missing:
        raise ParameterError(f"{what}: measurement table lacks column(s) {missing}")


def corrected_pseudorange(obs: pd.DataFrame) -> np.ndarray:
    """``pseudorange_m + sv_clock_m - iono_m - tropo_m`` (missing/NaN corrections = 0)."""
    require_columns(obs, ["pseudorange_m"], "corrected_pseudorange")
    pr = obs["pseudorange_m"].to_numpy(np.float64)
    clk, iono, tropo = (np.nan_to_num(column_or(obs, c)) for c in ("sv_clock_m", "iono_m", "tropo_m"))
    return pr + clk - iono - tropo


def primary_signals(obs: pd.DataFrame) -> np.ndarray:
    """Row mask keeping one signal per satellite: the one with most rows
    (ties: highest carrier frequency, i.e. L1/E1/B1 before L5/E5a; then the
    signal seen first in the table).

    Satellites are judged per satellite (paper, section 2.5), so the
    classification and the default position solution use one signal each.
    Rows whose ``sv`` is missing are never kept.  Vectorised: integer codes of
    (satellite, signal) pairs, counted with ``np.bincount``, one lexicographic
    sort of the pairs.
    """
    require_columns(obs, ["sv"], "primary_signals")
    n = len(obs)
    if "signal" not in obs.columns:
        return np.ones(n, bool)
    if n == 0:
        return np.zeros(0, bool)
    sv_code, _ = pd.factorize(obs["sv"], use_na_sentinel=True)
    sig_code, sig_uni = pd.factorize(obs["signal"].astype(str), use_na_sentinel=True)
    f = column_or(obs, "carrier_hz", 0.0)
    ok = (sv_code >= 0) & (sig_code >= 0)        # groupby drops missing keys
    keep = np.zeros(n, bool)
    if not ok.any():
        return keep
    # (sv, signal) pairs numbered in order of first appearance (groupby(sort=False) order).
    pair_key = sv_code[ok].astype(np.int64) * (len(sig_uni) + 1) + sig_code[ok]
    pair = pd.factorize(pair_key)[0]
    n_pair = int(pair.max()) + 1
    count = np.bincount(pair, minlength=n_pair)
    fo = f[ok]
    fin = ~np.isnan(fo)                            # max ignores NaN (pandas' skipna)
    fmax = np.full(n_pair, -np.inf)
    np.maximum.at(fmax, pair[fin], fo[fin])
    fmax[np.bincount(pair[fin], minlength=n_pair) == 0] = np.nan
    pair_sv = np.empty(n_pair, np.int64)
    pair_sv[pair] = sv_code[ok]
    # Per satellite: most rows, then highest frequency (NaN last), then first seen.
    nan_f = np.isnan(fmax)
    order = np.lexsort((np.arange(n_pair), -np.where(nan_f, 0.0, fmax), nan_f, -count, pair_sv))
    head = np.ones(n_pair, bool)
    head[1:] = pair_sv[order][1:] != pair_sv[order][:-1]
    chosen = np.zeros(n_pair, bool)
    chosen[order[head]] = True
    keep[np.flatnonzero(ok)] = chosen[pair]
    return keep


def _sats_mask(obs, sats):
    if sats is None:
        return np.ones(len(obs), bool)
    if isinstance(sats, (pd.Series, np.ndarray)) and np.asarray(sats).dtype == bool:
        m = np.asarray(sats, bool)
        if m.shape != (len(obs),):
            raise ParameterError(f"sats mask has shape {m.shape}, expected ({len(obs)},)")
        return m
    if isinstance(sats, str):
        sats = [sats]
    names = set(map(str, sats))
    return obs["sv"].astype(str).isin(names).to_numpy()


def _weights(obs, mode, cn0_el_params):
    n = len(obs)
    if mode == "sigma":
        if "pseudorange_sigma_m" not in obs.columns:
            raise ParameterError("weights='sigma' needs a pseudorange_sigma_m column")
        s = obs["pseudorange_sigma_m"].to_numpy(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(s > 0, 1.0 / (s * s), np.nan)
    if mode == "cn0_el":
        a, b = cn0_el_params
        if "cn0_dbhz" not in obs.columns or "el_deg" not in obs.columns:
            raise ParameterError("weights='cn0_el' needs cn0_dbhz and el_deg columns")
        el = np.radians(obs["el_deg"].to_numpy(np.float64))
        sin_el = np.clip(np.sin(el), 0.05, 1.0)  # floor: 3 deg, avoids infinite variance
        var = a * a / sin_el ** 2 + b * b * 10.0 ** (-obs["cn0_dbhz"].to_numpy(np.float64) / 10.0)
        return 1.0 / var
    if mode == "equal":
        return np.ones(n)
    raise ParameterError(f"weights must be 'sigma', 'cn0_el' or 'equal', got {mode!r}")


def _groups(obs, clocks):
    if clocks == "constellation":
        if "constellation" in obs.columns:
            key = obs["constellation"].astype(str).to_numpy()
        else:
            key = obs["sv"].astype(str).str[0].to_numpy()
    elif clocks == "signal":
        const = (obs["constellation"] if "constellation" in obs.columns else obs["sv"].astype(str).str[0])
        sig = obs["signal"].astype(str) if "signal" in obs.columns else pd.Series("", index=obs.index)
        key = (const.astype(str) + "_" + sig).to_numpy()
    elif clocks == "single":
        key = np.full(len(obs), "all", dtype=object)
    else:
        raise ParameterError(f"clocks must be 'constellation', 'signal' or 'single', got {clocks!r}")
    # factorize(sort=True) == np.unique(return_inverse=True) on the str keys, without the
    # slow sort of a numpy string array.
    idx, names = pd.factorize(np.asarray(key).astype(str), sort=True)
    return [np.str_(v) for v in names], idx.astype(np.int64)


def _sagnac_flag(obs, sagnac):
    if sagnac == "auto":
        return "tx_time_gps_s" not in obs.columns
    if isinstance(sagnac, (bool, np.bool_)):
        return bool(sagnac)
    raise ParameterError(f"sagnac must be True, False or 'auto', got {sagnac!r}")


# --------------------------------------------------------------------------- reference kernel

def wls_epoch(sv_ecef_m, pr_m, weights=None, groups=None, *, x0=None, sagnac=True, max_iter=20, tol_m=1e-4):
    """Plain-numpy Gauss-Newton WLS for one epoch (reference for the numba batch kernel).

    Parameters
    ----------
    sv_ecef_m : ndarray, shape (M, 3)
        Satellite ECEF positions (transmit-time frame if ``sagnac``).
    pr_m : ndarray, shape (M,)
        Corrected pseudoranges.
    weights : ndarray, shape (M,), optional
        Inverse variances (default all 1).
    groups : ndarray of int, shape (M,), optional
        Clock group of each row (default all 0: one clock).
    x0 : array_like, shape (3,), optional
        Initial position (default the Earth's centre).
    sagnac : bool, default True
    max_iter : int, default 20
    tol_m : float, default 1e-4

    Returns
    -------
    dict
        ``x_ecef_m`` (3,), ``clock_m`` (dict group -> bias), ``residuals_m`` (M,),
        ``dop`` (gdop, pdop, hdop, vdop), ``n_iter``, ``converged``.

    Raises
    ------
    InsufficientSatellitesError
        Fewer rows than unknowns.
    """
    S = np.asarray(sv_ecef_m, dtype=np.float64).reshape(-1, 3)
    pr = np.asarray(pr_m, dtype=np.float64).ravel()
    m = len(pr)
    w = np.ones(m) if weights is None else np.asarray(weights, dtype=np.float64).ravel()
    g = np.zeros(m, np.int64) if groups is None else np.asarray(groups).ravel()
    ug, gi = np.unique(g, return_inverse=True)
    nu = 3 + len(ug)
    if m < nu:
        raise InsufficientSatellitesError(f"{m} measurements for {nu} unknowns (3 + {len(ug)} clocks)")
    x = np.zeros(nu)
    if x0 is not None:
        x[:3] = np.asarray(x0, dtype=np.float64)
    onehot = np.zeros((m, len(ug)))
    onehot[np.arange(m), gi] = 1.0

    def model(x):
        s = S
        if sagnac:
            tau = np.linalg.norm(S - x[:3], axis=1) / C_MPS
            th = OMEGA_E * tau
            c, sn = np.cos(th), np.sin(th)
            s = np.column_stack([c * S[:, 0] + sn * S[:, 1], -sn * S[:, 0] + c * S[:, 1], S[:, 2]])
        d = s - x[:3]
        rho = np.linalg.norm(d, axis=1)
        H = np.hstack([-d / rho[:, None], onehot])
        return pr - (rho + onehot @ x[3:]), H

    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        r, H = model(x)
        Hw = H * w[:, None]
        dx = np.linalg.solve(Hw.T @ H, Hw.T @ r)
        x += dx
        if np.linalg.norm(dx) < tol_m:
            converged = True
            break
    r, H = model(x)
    Q = np.linalg.inv(H.T @ H)
    lat, lon, _ = ecef_to_geodetic(*x[:3])
    la, lo = np.radians(lat), np.radians(lon)
    R = np.array([[-np.sin(lo), np.cos(lo), 0],
                  [-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)],
                  [np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)]])
    Qe = R @ Q[:3, :3] @ R.T
    dop = (np.sqrt(np.trace(Q)), np.sqrt(np.trace(Q[:3, :3])), np.sqrt(Qe[0, 0] + Qe[1, 1]), np.sqrt(Qe[2, 2]))
    return {"x_ecef_m": x[:3].copy(), "clock_m": {int(k) if np.issubdtype(type(k), np.integer) else k: x[3 + i]
                                                   for i, k in enumerate(ug)},
            "residuals_m": r, "dop": dop, "n_iter": it, "converged": converged}


# --------------------------------------------------------------------------- table drivers

def _pack(obs, use):
    """Sort usable rows by epoch; returns (order, epochs, offsets)."""
    t = obs["gps_time_ns"].to_numpy(np.int64)
    idx = np.flatnonzero(use)
    order = idx[np.argsort(t[idx], kind="stable")]
    epochs_all = np.unique(t)
    ts = t[order]
    offsets = np.searchsorted(ts, epochs_all, side="left")
    offsets = np.append(offsets, len(ts)).astype(np.int64)
    return order, epochs_all, offsets


def _isb_per_group(names, isb_m, clocks):
    """ISB (m) of each clock group (NaN where ``isb_m`` has none); signal groups
    ``"G_L1"`` fall back to their constellation's key ``"G"``."""
    if clocks == "single":
        raise ParameterError("isb_m needs clocks='constellation' or 'signal' (it names the groups)")
    try:
        d = {str(k): float(v) for k, v in dict(isb_m).items()}
    except (TypeError, ValueError):
        raise ParameterError(f"isb_m must map group names to biases in metres, got {isb_m!r}") from None
    bad = [k for k, v in d.items() if not np.isfinite(v)]
    if bad:
        raise ParameterError(f"isb_m has non-finite bias(es) for {bad}")
    out = np.full(len(names), np.nan)
    for i, nm in enumerate(names):
        nm = str(nm)
        if nm in d:
            out[i] = d[nm]
        elif clocks == "signal" and nm.split("_")[0] in d:
            out[i] = d[nm.split("_")[0]]
    return out


def _flag_outliers(pos, status, gdop, reference_ecef, max_offset_m, max_gdop):
    """(outlier flags, offset from the reference in m, reference used) per epoch."""
    solved = (status == K.OK) | (status == K.NOT_CONVERGED)
    ref = None
    if reference_ecef is not None:
        ref = np.asarray(reference_ecef, dtype=np.float64).reshape(-1)
        if ref.shape != (3,) or not np.isfinite(ref).all():
            raise ParameterError(f"reference_ecef must be a finite (x, y, z), got {reference_ecef!r}")
    else:
        good = (status == K.OK) & np.isfinite(pos).all(axis=1)
        if good.any():
            ref = np.median(pos[good], axis=0)
    off = np.full(len(status), np.nan)
    if ref is not None:
        off = np.linalg.norm(pos - ref, axis=1)
    bad = status != K.OK
    if max_gdop is not None:
        with np.errstate(invalid="ignore"):
            bad |= ~(gdop <= max_gdop)
    if max_offset_m is not None and ref is not None:
        with np.errstate(invalid="ignore"):
            bad |= ~(off <= max_offset_m)
    return solved & bad, off, ref


def solve_wls(obs: pd.DataFrame, *, weights: str = "sigma", sats=None, signals: str = "primary",
              clocks: str = "constellation", initial_ecef=None, sagnac="auto", max_iter: int = 20,
              tol_m: float = 1e-4, cn0_el_params=(3.0, 150.0), residuals: bool = False, isb_m=None,
              reference_ecef=None, max_offset_m: float | None = 1000.0, max_gdop: float | None = 50.0,
              mask_deg: float = 0.0):
    """Per-epoch WLS position fixes of a measurement table (numba batch kernel).

    Parameters
    ----------
    obs : pandas.DataFrame
        Measurement table with ``gps_time_ns, sv, pseudorange_m, sv_x_m,
        sv_y_m, sv_z_m`` and, as available, ``sv_clock_m, iono_m, tropo_m``,
        ``constellation, signal, carrier_hz``, ``pseudorange_sigma_m`` (for
        ``weights="sigma"``), ``cn0_dbhz, el_deg`` (for ``"cn0_el"``).
    weights : {"sigma", "cn0_el", "equal"}, default "sigma"
    sats : None, iterable of str, or ndarray of bool, shape (N,)
        Satellite subset: names (``"G10"``) or a row mask; None = all.
    signals : {"primary", "all"}, default "primary"
        One signal per satellite (:func:`primary_signals`) or every row.
    clocks : {"constellation", "signal", "single"}, default "constellation"
        Receiver clock grouping (module docstring).  With ``isb_m`` it says
        how the rows are grouped for the ISB look-up.
    isb_m : mapping, optional
        Known inter-system biases ``{group: metres}`` relative to a reference
        group (e.g. ``{"G": 0.0, "E": 12.3}``, or an :class:`IsbEstimate`);
        keys are constellation letters, or ``"G_L1"``-style groups with
        ``clocks="signal"`` (a constellation key also serves its signals).
        They are subtracted from the pseudoranges and one common clock is
        estimated (4 unknowns).  Rows of groups without a bias are dropped
        (``fixes.attrs["n_sats_no_isb"]``, ``["groups_no_isb"]``).
    reference_ecef : array_like, shape (3,), optional
        Reference of the outlier distance test (default the component-wise
        median of the converged fixes).
    max_offset_m : float or None, default 1000
        Epochs farther than this from the reference are flagged ``outlier``
        (None: no distance test).
    max_gdop : float or None, default 50
        Epochs with a larger GDOP are flagged ``outlier`` (None: no test).
        Non-converged epochs are always flagged.
    initial_ecef : array_like, shape (3,) or (E, 3), optional
        Gauss-Newton start (default the Earth's centre).
    sagnac : bool or "auto", default "auto"
    max_iter : int, default 20
    tol_m : float, default 1e-4
    cn0_el_params : (float, float), default (3.0, 150.0)
        ``(a_m, b)`` of the ``"cn0_el"`` model.
    residuals : bool, default False
        Also return post-fit residuals aligned with ``obs`` rows.
    mask_deg : float, default 0
        Elevation mask: rows whose ``el_deg`` is below it are not used (rows
        without an elevation are; a table without ``el_deg`` is used whole).
        ``fixes.attrs["n_rows_masked"]`` counts them.

    Returns
    -------
    fixes : pandas.DataFrame
        One row per epoch of ``obs``: ``gps_time_ns, x_ecef_m, y_ecef_m,
        z_ecef_m, lat_deg, lon_deg, h_m, clock_<group>_m ..., n_sats,
        n_iter, gdop, pdop, hdop, vdop, rms_residual_m, converged, status,
        offset_m, outlier`` (``status`` ``"ok" | "insufficient" |
        "not_converged" | "singular"``; ``offset_m`` the distance from the
        outlier reference; ``outlier`` the nonsense-fix flag, module
        docstring); skipped epochs hold NaN.  With ``isb_m`` the
        ``clock_<group>_m`` are the common clock plus each group's ISB (NaN
        where the group has no row in the epoch).  ``fixes.attrs``:
        ``n_epochs``, ``n_solved``, ``n_skipped``, ``n_outliers``,
        ``clock_groups``, ``clock_model`` (``"estimated"`` or
        ``"held-isb"``), ``isb_m`` (held biases or None), ``n_sats_no_isb``,
        ``groups_no_isb``, ``weights``, ``sagnac``, ``max_offset_m``,
        ``max_gdop``.
    resid : pandas.Series, only if ``residuals``
        Post-fit residual (m) per ``obs`` row, NaN for rows not used.

    Raises
    ------
    ParameterError
        Bad option or missing columns.
    InsufficientSatellitesError
        No epoch has enough usable measurements.
    """
    require_columns(obs, ["gps_time_ns", "sv", "pseudorange_m", *SV_POS_COLS], "solve_wls")
    if len(obs) == 0:
        raise InsufficientSatellitesError("empty measurement table: no epoch can be solved")
    one_of("signals", signals, ("primary", "all"))
    positive_int("max_iter", max_iter)
    positive("tol_m", tol_m)
    obs = obs.reset_index(drop=True)
    pr = corrected_pseudorange(obs)
    S = obs[list(SV_POS_COLS)].to_numpy(np.float64)
    w = _weights(obs, weights, cn0_el_params)
    positive("max_offset_m", max_offset_m, allow_none=True)
    positive("max_gdop", max_gdop, allow_none=True)
    mask_deg = finite("mask_deg", mask_deg)
    names, grp = _groups(obs, clocks)
    use = np.isfinite(pr) & np.isfinite(S).all(axis=1) & np.isfinite(w) & (w > 0) & _sats_mask(obs, sats)
    n_masked = 0
    if "el_deg" in obs:
        low = obs["el_deg"].to_numpy(np.float64) < mask_deg
        n_masked = int((use & low).sum())
        use &= ~low
    if signals == "primary":
        use &= primary_signals(obs)
    held = isb_m is not None
    n_no_isb, groups_no_isb = 0, []
    if held:
        isb_g = _isb_per_group(names, isb_m, clocks)
        miss = use & ~np.isfinite(isb_g[grp])
        if miss.any():
            n_no_isb = int(obs["sv"][miss].nunique())
            groups_no_isb = sorted({str(names[k]) for k in np.unique(grp[miss])})
        use &= ~miss
        pr = pr - np.nan_to_num(isb_g[grp])   # exact: b_g = b_ref + isb_g
        held_names, held_grp = names, grp
        names, grp = [np.str_("held")], np.zeros(len(obs), np.int64)
    order, epochs, offsets = _pack(obs, use)
    E = len(epochs)
    if initial_ecef is None:
        x0 = np.zeros((E, 3))
    else:
        x0 = np.broadcast_to(np.asarray(initial_ecef, dtype=np.float64), (E, 3)).copy()
    sg = _sagnac_flag(obs, sagnac)
    batch = K.wls_batch if E >= _PARALLEL_MIN_EPOCHS else K.wls_batch_serial
    pos, clk, dop, status, n_iter, n_used, res = batch(
        offsets, np.ascontiguousarray(S[order]), pr[order], w[order], grp[order], len(names), x0, sg,
        int(max_iter), float(tol_m))
    solved = (status == K.OK) | (status == K.NOT_CONVERGED)
    if not solved.any():
        raise InsufficientSatellitesError(
            f"no epoch can be solved: {E} epoch(s), at most {int(n_used.max(initial=0))} usable "
            f"measurement(s) per epoch; each needs >= 3 + number of clock groups")
    lat, lon, h = ecef_to_geodetic(pos[:, 0], pos[:, 1], pos[:, 2])
    out = {"gps_time_ns": epochs, "x_ecef_m": pos[:, 0], "y_ecef_m": pos[:, 1], "z_ecef_m": pos[:, 2],
           "lat_deg": lat, "lon_deg": lon, "h_m": h}
    epoch_of_row = np.repeat(np.arange(E), np.diff(offsets))
    if held:
        present = np.zeros((E, len(held_names)), bool)
        present[epoch_of_row, held_grp[order]] = True
        keep_g = present.any(axis=0)
        for k, nm in enumerate(held_names):
            if keep_g[k]:
                out[f"clock_{nm}_m"] = np.where(present[:, k], clk[:, 0] + isb_g[k], np.nan)
        names = [nm for k, nm in enumerate(held_names) if keep_g[k]]
    else:
        for k, nm in enumerate(names):
            out[f"clock_{nm}_m"] = clk[:, k]
    with np.errstate(invalid="ignore"):
        ss = np.bincount(epoch_of_row, weights=np.nan_to_num(res) ** 2, minlength=E)
        rms = np.where(solved, np.sqrt(ss / np.maximum(n_used, 1)), np.nan)
    out.update(n_sats=n_used.astype(np.int64), n_iter=n_iter.astype(np.int64), gdop=dop[:, 0],
               pdop=dop[:, 1], hdop=dop[:, 2], vdop=dop[:, 3], rms_residual_m=rms,
               converged=status == K.OK, status=_STATUS_NAMES[status])
    outlier, off, _ = _flag_outliers(pos, status, dop[:, 0], reference_ecef, max_offset_m, max_gdop)
    out.update(offset_m=off, outlier=outlier)
    fixes = pd.DataFrame(out)
    fixes.attrs.update(n_epochs=E, n_solved=int(solved.sum()), n_skipped=int(E - solved.sum()),
                       n_outliers=int(outlier.sum()), clock_groups=names,
                       clock_model="held-isb" if held else "estimated",
                       isb_m=({str(nm): float(isb_g[k]) for k, nm in enumerate(held_names)
                               if np.isfinite(isb_g[k])} if held else None),
                       n_sats_no_isb=n_no_isb, groups_no_isb=groups_no_isb, weights=weights, sagnac=sg,
                       max_offset_m=max_offset_m, max_gdop=max_gdop, mask_deg=mask_deg,
                       n_rows_masked=n_masked)
    if residuals:
        r = np.full(len(obs), np.nan)
        r[order] = res
        return fixes, pd.Series(r, index=obs.index, name="residual_m")
    return fixes


def _receiver_per_row(obs, receiver):
    """Receiver ECEF per obs row from a (3,) point, an (N, 3) array or a fixes table."""
    if isinstance(receiver, pd.DataFrame):
        require_columns(receiver, ["gps_time_ns", "x_ecef_m", "y_ecef_m", "z_ecef_m"], "receiver fixes")
        f = receiver.set_index("gps_time_ns")[["x_ecef_m", "y_ecef_m", "z_ecef_m"]]
        return f.reindex(obs["gps_time_ns"].to_numpy()).to_numpy(np.float64)
    r = np.asarray(receiver, dtype=np.float64)
    if r.shape == (3,):
        return np.broadcast_to(r, (len(obs), 3))
    if r.shape == (len(obs), 3):
        return r
    raise ParameterError(f"receiver must be shape (3,), ({len(obs)}, 3) or a fixes DataFrame, got {r.shape}")


def line_of_sight(obs: pd.DataFrame, receiver) -> np.ndarray:
    """Unit vectors receiver -> satellite, shape (N, 3) (NaN where unknown)."""
    rx = _receiver_per_row(obs, receiver)
    d = obs[list(SV_POS_COLS)].to_numpy(np.float64) - rx
    with np.errstate(invalid="ignore", divide="ignore"):
        return d / np.linalg.norm(d, axis=1)[:, None]


def solve_velocity(obs: pd.DataFrame, receiver, *, sats=None, signals: str = "primary", weights: str = "sigma",
                   residuals: bool = False):
    """Per-epoch receiver velocity and clock drift from pseudorange rates (linear WLS).

    Parameters
    ----------
    obs : pandas.DataFrame
        Needs ``gps_time_ns, sv, prr_mps, sv_x_m.. sv_z_m, sv_vx_mps..
        sv_vz_mps``; uses ``sv_clock_drift_mps`` (added, NaN = 0) and
        ``prr_sigma_mps`` (``weights="sigma"``).
    receiver : array_like, shape (3,) or (N, 3), or DataFrame of fixes
        Receiver ECEF position (a :func:`solve_wls` output works).
    sats, signals : see :func:`solve_wls`
    weights : {"sigma", "equal"}, default "sigma"
    residuals : bool, default False
        Also return residuals per ``obs`` row (prr minus the fitted model).

    Returns
    -------
    vel : pandas.DataFrame
        ``gps_time_ns, vx_mps, vy_mps, vz_mps, clock_drift_mps, n_sats, status``.
    resid : pandas.Series, only if ``residuals``

    Raises
    ------
    InsufficientSatellitesError
        No epoch has 4 usable rates.
    """
    require_columns(obs, ["gps_time_ns", "sv", "prr_mps", *SV_POS_COLS, *SV_VEL_COLS], "solve_velocity")
    obs = obs.reset_index(drop=True)
    u = line_of_sight(obs, receiver)
    vs = obs[list(SV_VEL_COLS)].to_numpy(np.float64)
    y = obs["prr_mps"].to_numpy(np.float64) + np.nan_to_num(column_or(obs, "sv_clock_drift_mps")) \
        - np.einsum("ij,ij->i", vs, u)
    if weights == "sigma":
        if "prr_sigma_mps" not in obs.columns:
            raise ParameterError("weights='sigma' needs a prr_sigma_mps column")
        s = obs["prr_sigma_mps"].to_numpy(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(s > 0, 1 / s ** 2, np.nan)
    elif weights == "equal":
        w = np.ones(len(obs))
    else:
        raise ParameterError(f"weights must be 'sigma' or 'equal', got {weights!r}")
    use = np.isfinite(y) & np.isfinite(u).all(axis=1) & np.isfinite(w) & (w > 0) & _sats_mask(obs, sats)
    if signals == "primary":
        use &= primary_signals(obs)
    order, epochs, offsets = _pack(obs, use)
    E = len(epochs)
    v = np.full((E, 4), np.nan)
    n = np.diff(offsets)
    res = np.full(len(obs), np.nan)
    # Epochs with the same number of rows are solved as one stack (batched matmul and
    # solve: the same BLAS/LAPACK calls per epoch as a per-epoch loop, hence the same bits;
    # zero-padding to one size would change the matrix-vector sums).
    for mm in np.unique(n[n >= 4]):
        es = np.flatnonzero(n == mm)
        rows = order[offsets[es][:, None] + np.arange(mm)]                # (Em, mm)
        H = np.empty((len(es), mm, 4))
        H[..., :3] = -u[rows]
        H[..., 3] = 1.0
        Hw = H * w[rows][..., None]
        HwT = np.swapaxes(Hw, 1, 2)
        A = HwT @ H
        b = HwT @ y[rows][..., None]
        try:
            sol = np.linalg.solve(A, b)[..., 0]
            good = np.ones(len(es), bool)
        except np.linalg.LinAlgError:  # a singular epoch in the stack: one by one
            sol = np.full((len(es), 4), np.nan)
            good = np.zeros(len(es), bool)
            for j in range(len(es)):
                try:
                    sol[j] = np.linalg.solve(A[j], b[j, :, 0])
                    good[j] = True
                except np.linalg.LinAlgError:
                    continue
        v[es[good]] = sol[good]
        rg = rows[good]
        res[rg] = y[rg] - (H[good] @ sol[good][..., None])[..., 0]
    ok = np.isfinite(v[:, 0])
    if not ok.any():
        raise InsufficientSatellitesError("no epoch has 4 usable pseudorange rates for a velocity solution")
    vel = pd.DataFrame({"gps_time_ns": epochs, "vx_mps": v[:, 0], "vy_mps": v[:, 1], "vz_mps": v[:, 2],
                        "clock_drift_mps": v[:, 3], "n_sats": n.astype(np.int64),
                        "status": np.where(ok, "ok", "insufficient")})
    vel.attrs.update(n_epochs=E, n_solved=int(ok.sum()), n_skipped=int(E - ok.sum()))
    if residuals:
        return vel, pd.Series(res, index=obs.index, name="prr_residual_mps")
    return vel


def session_mean(fixes: pd.DataFrame) -> dict:
    """Mean ECEF of the solved epochs of a static session, with its geodetic coordinates.

    Epochs flagged ``outlier`` (:func:`solve_wls`) are left out.

    Returns
    -------
    dict
        ``x_ecef_m, y_ecef_m, z_ecef_m, lat_deg, lon_deg, h_m, n_epochs`` (epochs averaged),
        ``n_outliers`` (solved epochs left out).

    Raises
    ------
    InsufficientSatellitesError
        No solved epoch, or every solved epoch is an outlier.
    """
    require_columns(fixes, ["x_ecef_m", "y_ecef_m", "z_ecef_m"], "session_mean")
    fin = np.isfinite(fixes["x_ecef_m"].to_numpy(np.float64))
    bad = fixes["outlier"].fillna(False).to_numpy(bool) if "outlier" in fixes.columns else np.zeros(len(fixes), bool)
    f = fixes[fin & ~bad]
    if len(f) == 0:
        raise InsufficientSatellitesError(
            "no solved epoch to average" if not (fin & bad).any() else
            f"all {int((fin & bad).sum())} solved epoch(s) are flagged outliers (not converged, "
            "GDOP or distance from the reference too large)")
    x, y, z = (float(f[c].mean()) for c in ("x_ecef_m", "y_ecef_m", "z_ecef_m"))
    lat, lon, h = ecef_to_geodetic(x, y, z)
    return {"x_ecef_m": x, "y_ecef_m": y, "z_ecef_m": z, "lat_deg": float(lat), "lon_deg": float(lon),
            "h_m": float(h), "n_epochs": int(len(f)), "n_outliers": int((fin & bad).sum())}


class IsbEstimate(dict):
    """Inter-system biases ``{group: metres}`` relative to :attr:`ref` (a plain dict to
    :func:`solve_wls` ``isb_m=``), with :attr:`n_epochs` (epochs behind each median) and
    :attr:`mad_m` (median absolute deviation, m) per group."""

    def __init__(self, isb_m, ref, n_epochs, mad_m):
        super().__init__(isb_m)
        self.ref = ref
        self.n_epochs = dict(n_epochs)
        self.mad_m = dict(mad_m)

    def to_json(self) -> dict:
        """``{"ref", "isb_m", "n_epochs", "mad_m"}`` (JSON-ready)."""
        return {"ref": self.ref, "isb_m": {k: float(v) for k, v in self.items()},
                "n_epochs": {k: int(v) for k, v in self.n_epochs.items()},
                "mad_m": {k: float(v) for k, v in self.mad_m.items()}}


def estimate_isb(fixes: pd.DataFrame, ref: str | None = None) -> IsbEstimate:
    """Inter-system biases of a static session from its per-group-clock WLS fixes.

    ``isb_g = median over epochs of (clock_<g>_m - clock_<ref>_m)``, over the
    converged (``status == "ok"``), non-outlier epochs where both clocks were
    estimated.  Receiver ISBs are hardware delays, stable over a session,
    whereas the common clock drifts; the difference cancels the drift.

    Parameters
    ----------
    fixes : pandas.DataFrame
        :func:`solve_wls` output with estimated clocks (``clocks=
        "constellation"`` or ``"signal"``).
    ref : str, optional
        Reference group (bias 0).  Default: ``"G"`` (or, for signal groups,
        the GPS group with most epochs) when present, else the group
        estimated in most epochs.

    Returns
    -------
    IsbEstimate
        ``{group: isb_m}`` (the reference included, 0.0); groups never
        estimated together with the reference are absent.

    Raises
    ------
    ParameterError
        Not a fixes table, held-ISB fixes, or an unknown ``ref``.
    InsufficientSatellitesError
        No converged epoch with a clock.
    """
    require_columns(fixes, ["status"], "estimate_isb")
    if fixes.attrs.get("clock_model") == "held-isb":
        raise ParameterError("estimate_isb needs fixes with estimated clocks, not held-ISB ones")
    cols = [c for c in fixes.columns if c.startswith("clock_") and c.endswith("_m")]
    groups = [c[len("clock_"):-len("_m")] for c in cols]
    if not groups:
        raise ParameterError("estimate_isb: the fixes have no clock_<group>_m column")
    ok = (fixes["status"].to_numpy() == "ok")
    if "outlier" in fixes.columns:
        ok &= ~fixes["outlier"].fillna(False).to_numpy(bool)
    C = fixes[cols].to_numpy(np.float64)[ok]
    n = np.isfinite(C).sum(axis=0)
    if not n.any():
        raise InsufficientSatellitesError("estimate_isb: no converged epoch with a receiver clock")
    if ref is None:
        gps = [i for i, g in enumerate(groups) if (g == "G" or g.startswith("G_")) and n[i] > 0]
        cand = gps if gps else range(len(groups))
        r = max(cand, key=lambda i: (n[i], -i))
    else:
        if str(ref) not in groups:
            raise ParameterError(f"estimate_isb: reference group {ref!r} not in {groups}")
        r = groups.index(str(ref))
    isb, cnt, mad = {}, {}, {}
    for i, g in enumerate(groups):
        d = C[:, i] - C[:, r]
        d = d[np.isfinite(d)]
        if len(d) == 0:
            continue
        med = float(np.median(d))
        isb[g], cnt[g], mad[g] = med, int(len(d)), float(np.median(np.abs(d - med)))
    return IsbEstimate(isb, groups[r], cnt, mad)
