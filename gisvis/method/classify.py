"""Satellite classification by signal characteristics (layer 5, the method).

Steps 1 and 2 of the paper's decision chain (sections 2.2.2, 2.2.3, 2.5.4);
step 3 lives in :mod:`gisvis.method.combine`, and :func:`gisvis.method.run.run_method`
chains them all:

1. **Signal characteristics** per satellite over a static session
   (:func:`signal_characteristics`): the median elevation angle (EA), the
   standard deviation of C/N0 and of the pseudorange-rate consistency Prc.
2. **Signal classification** (:func:`classify_signals`): a satellite with
   EA below ``mask_deg`` (15 deg) is invisible (reason ``"EA"``); the session
   averages of the two standard deviations are taken over the other
   satellites, and a satellite whose Prc std **and** C/N0 std are both >= their
   averages is invisible (reason ``"Prc+C/N0"``).
3. **Combination with the sky mask** (Table 1 and the candidate correlation,
   :func:`gisvis.method.combine.combine_with_skymask`), which correlates the
   Prc series computed here.

Prc (Eq. 4-6)
-------------
``method="geometry"`` (default)::

    prc_raw = prr_mps + sv_clock_drift_mps - (v_sv - v_user) . u

with ``u`` the unit line of sight receiver -> satellite and ``v_user = 0``
(static phone) unless ``velocity=`` is given.  What remains is the receiver
clock drift (common to all satellites of an epoch) plus noise, multipath and
diffraction.  The drift is removed by ``drift=``:

* ``"median"`` (default) -- subtract the epoch's median ``prc_raw`` over its
  satellites.  Chosen as default because it is robust: one multipath
  satellite does not move it, and it does not absorb satellite errors into a
  velocity estimate of a phone known to be static.
* ``"velocity"`` -- estimate ``v_user`` and the drift by a WLS velocity
  solution (:func:`gisvis.gnss.wls.solve_velocity`) and use its residuals.
* ``"none"`` -- keep ``prc_raw``.  The paper's printed values look like this:
  most satellites of a station share the same Prc std (e.g. 0.159 m/s for
  nine satellites at YU2, Table 8) and the correlations between satellites
  are 0.98-0.99 (section 3.2), both signs of a common clock-drift term.

``method="delta_pr"`` needs no satellite states: ``prc_raw`` is the mean of
two consecutive logged rates minus the time-differenced pseudorange
(``Delta p / Delta t`` of Eq. 5).  Receiver motion, satellite motion and the
clock drift cancel, so it suits moving receivers; a common clock jump is then
removed by ``drift="median"``.

The correlation of step 3 uses ``prc_raw_mps`` by default
(``corr_column=``): with the common drift removed, the series of clean
satellites are independent noise and correlate near 0, whereas the paper's
0.98-0.99 correlations come from series that share the receiver clock.

Standard deviations are sample standard deviations (``ddof=1``).  A
satellite with fewer than ``min_epochs`` values has NaN stds and is classified
invisible (reason ``"epochs"``).  A session with a single epoch raises
:class:`~gisvis.errors.ParameterError` (no standard deviation exists).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from gisvis._validate import finite, in_range, one_of, positive_int
from gisvis.errors import ParameterError
from gisvis.gnss import wls as _wls
from gisvis.gnss.signals import sort_by_sv

__all__ = [
    "prc_series",
    "signal_characteristics",
    "classify_signals",
    "classify_windows",
]


def _const_of(sv):
    return pd.Series(sv, dtype=str).str[0].to_numpy()


#: Columns :func:`prc_series` reads (itself or through the WLS fixes / velocity it may compute).
_PRC_COLUMNS = frozenset((
    "gps_time_ns", "sv", "constellation", "signal", "carrier_hz", "prr_mps", "prr_sigma_mps", "pseudorange_m",
    "pseudorange_sigma_m", "sv_clock_m", "iono_m", "tropo_m", "sv_clock_drift_mps", "tx_time_gps_s", "cn0_dbhz",
    "el_deg", *_wls.SV_POS_COLS, *_wls.SV_VEL_COLS))


def _sort_codes(values):
    """Integer codes ordered as the sorted unique values (a stable sort key, missing last)."""
    codes, uniq = pd.factorize(values, sort=True, use_na_sentinel=True)
    return np.where(codes < 0, len(uniq), codes)


# --------------------------------------------------------------------------- Prc series

def prc_series(obs: pd.DataFrame, *, method: str = "geometry", drift: str = "median", receiver=None,
               velocity=None, signals: str = "primary") -> pd.DataFrame:
    """Prc per epoch and satellite (Eq. 4-6), before and after removing the clock drift.

    Parameters
    ----------
    obs : pandas.DataFrame
        Measurement table.  ``method="geometry"`` needs ``prr_mps``, satellite
        positions and velocities (``sv_clock_drift_mps`` used when present,
        NaN = 0); ``"delta_pr"`` needs ``prr_mps`` and ``pseudorange_m``.
    method : {"geometry", "delta_pr"}, default "geometry"
    drift : {"median", "velocity", "none"}, default "median"
        Receiver clock drift removal (module docstring); ``"velocity"`` only
        with ``method="geometry"``.
    receiver : array_like (3,) / (N, 3) or DataFrame of fixes, optional
        Receiver ECEF for the lines of sight; default: per-epoch
        :func:`gisvis.gnss.wls.solve_wls` fixes of ``obs``.
    velocity : array_like (3,) or DataFrame from ``solve_velocity``, optional
        Known receiver velocity (``drift="median"``/``"none"``); default 0.
    signals : {"primary", "all"}, default "primary"
        One signal per satellite (:func:`gisvis.gnss.wls.primary_signals`).

    Returns
    -------
    pandas.DataFrame
        ``gps_time_ns, sv, constellation, signal, prc_raw_mps, drift_mps,
        prc_mps, cn0_dbhz, el_deg`` (the last two NaN when absent).
    """
    _wls.require_columns(obs, ["gps_time_ns", "sv", "prr_mps"], "prc_series")
    one_of("method", method, ("geometry", "delta_pr"))
    if drift not in ("median", "velocity", "none"):
        raise ParameterError(f"drift must be 'median', 'velocity' or 'none', got {drift!r}")
    if drift == "velocity" and method != "geometry":
        raise ParameterError("drift='velocity' needs method='geometry' (satellite states)")
    one_of("signals", signals, ("primary", "all"))
    # Only the columns used below (and by solve_wls / solve_velocity) are carried through the
    # selection and the sort: one take of a narrow table instead of copies of the full one.
    obs = obs[[c for c in obs.columns if c in _PRC_COLUMNS]]
    rows = np.flatnonzero(_wls.primary_signals(obs)) if signals == "primary" else np.arange(len(obs))
    sub = obs.iloc[rows]
    by_sv = np.lexsort((sub["gps_time_ns"].to_numpy(np.int64), _sort_codes(sub["sv"])))
    obs = obs.iloc[rows[by_sv]].reset_index(drop=True)
    t = obs["gps_time_ns"].to_numpy(np.int64)
    prr = obs["prr_mps"].to_numpy(np.float64)
    drift_v = None

    if method == "geometry":
        _wls.require_columns(obs, [*_wls.SV_POS_COLS, *_wls.SV_VEL_COLS], "prc_series(method='geometry')")
        if receiver is None:
            receiver = _wls.solve_wls(obs, weights="sigma" if "pseudorange_sigma_m" in obs else "equal",
                                      signals="all")
        u = _wls.line_of_sight(obs, receiver)
        vs = obs[list(_wls.SV_VEL_COLS)].to_numpy(np.float64)
        if drift == "velocity":
            vel, res = _wls.solve_velocity(obs, receiver, signals="all", residuals=True,
                                           weights="sigma" if "prr_sigma_mps" in obs else "equal")
            d = vel.set_index("gps_time_ns")["clock_drift_mps"].reindex(t).to_numpy(np.float64)
            vr = vel.set_index("gps_time_ns")[["vx_mps", "vy_mps", "vz_mps"]].reindex(t).to_numpy(np.float64)
            # Raw = residual + drift + v_user . (-u) moved back: the series before the drift removal.
            raw = res.to_numpy(np.float64) + d - np.einsum("ij,ij->i", vr, u)
            drift_v = d - np.einsum("ij,ij->i", vr, u)
        else:
            raw = prr + np.nan_to_num(_wls.column_or(obs, "sv_clock_drift_mps")) - np.einsum("ij,ij->i", vs, u)
            if velocity is not None:
                if isinstance(velocity, pd.DataFrame):
                    vu = velocity.set_index("gps_time_ns")[["vx_mps", "vy_mps", "vz_mps"]].reindex(t)
                    vu = vu.to_numpy(np.float64)
                else:
                    vu = np.broadcast_to(np.asarray(velocity, dtype=np.float64), (len(obs), 3))
                raw = raw + np.einsum("ij,ij->i", vu, u)
    else:
        _wls.require_columns(obs, ["pseudorange_m"], "prc_series(method='delta_pr')")
        pr = obs["pseudorange_m"].to_numpy(np.float64)
        sv = obs["sv"].to_numpy()
        same = np.zeros(len(obs), bool)
        same[1:] = sv[1:] == sv[:-1]
        dt = np.full(len(obs), np.nan)
        dt[1:] = (t[1:] - t[:-1]) / 1e9
        with np.errstate(invalid="ignore", divide="ignore"):
            rate = np.full(len(obs), np.nan)
            rate[1:] = (pr[1:] - pr[:-1]) / dt[1:]
            mean_prr = np.full(len(obs), np.nan)
            mean_prr[1:] = 0.5 * (prr[1:] + prr[:-1])
        raw = np.where(same & (dt > 0), mean_prr - rate, np.nan)

    out = pd.DataFrame({
        "gps_time_ns": t, "sv": obs["sv"].astype(str).to_numpy(),
        "constellation": (obs["constellation"].astype(str).to_numpy() if "constellation" in obs
                          else _const_of(obs["sv"])),
        "signal": obs["signal"].astype(str).to_numpy() if "signal" in obs else "",
        "prc_raw_mps": raw,
        "cn0_dbhz": _wls.column_or(obs, "cn0_dbhz", np.nan), "el_deg": _wls.column_or(obs, "el_deg", np.nan),
    })
    if drift_v is None:
        if drift == "median":
            drift_v = out.groupby("gps_time_ns")["prc_raw_mps"].transform("median").to_numpy(np.float64)
        else:
            drift_v = np.zeros(len(out))
    out["drift_mps"] = drift_v
    out["prc_mps"] = out["prc_raw_mps"] - out["drift_mps"]
    cols = ["gps_time_ns", "sv", "constellation", "signal", "prc_raw_mps", "drift_mps", "prc_mps", "cn0_dbhz",
            "el_deg"]
    out = out[cols].sort_values(["gps_time_ns", "sv"], kind="stable").reset_index(drop=True)
    out.attrs.update(method=method, drift=drift)
    return out


# --------------------------------------------------------------------------- characteristics

def signal_characteristics(obs: pd.DataFrame, *, mask_deg: float = 15.0, drift: str = "median",
                           method: str = "geometry", receiver=None, velocity=None, min_epochs: int = 2,
                           signals: str = "primary", return_series: bool = False):
    """Per-satellite signal characteristics of a session: EA, C/N0 std, Prc std.

    Parameters
    ----------
    obs : pandas.DataFrame
        Measurement table (``el_deg`` and ``cn0_dbhz`` needed; Prc columns as
        :func:`prc_series`).
    mask_deg : float, default 15
        Elevation mask, stored for :func:`classify_signals`.
    drift, method, receiver, velocity, signals
        See :func:`prc_series`.
    min_epochs : int, default 2
        Fewest values for a standard deviation.
    return_series : bool, default False
        Also return the :func:`prc_series` table (needed for the candidate
        correlations of :func:`gisvis.method.combine.combine_with_skymask`).

    Returns
    -------
    chars : pandas.DataFrame
        One row per satellite: ``sv, constellation, signal, n_epochs, el_deg``
        (median), ``el_min_deg, el_max_deg, cn0_mean_dbhz, cn0_std_dbhz,
        prc_mean_mps, prc_std_mps, n_prc``.  ``attrs``: ``mask_deg``,
        ``drift``, ``method``, ``n_epochs_session``.
    series : pandas.DataFrame, only if ``return_series``

    Raises
    ------
    ParameterError
        A single-epoch session, ``min_epochs < 2``, or missing columns.
    """
    _wls.require_columns(obs, ["gps_time_ns", "sv", "cn0_dbhz", "el_deg"], "signal_characteristics")
    positive_int("min_epochs", min_epochs, minimum=2)
    in_range("mask_deg", mask_deg, -90.0, 90.0)
    n_ep = obs["gps_time_ns"].nunique()
    if n_ep < 2:
        raise ParameterError(
            f"signal characteristics need a session of >= 2 epochs (standard deviations over time); "
            f"got {n_ep} epoch(s)")
    ser = prc_series(obs, method=method, drift=drift, receiver=receiver, velocity=velocity, signals=signals)
    g = ser.groupby("sv", sort=False)
    agg = g.agg(constellation=("constellation", "first"), signal=("signal", "first"),
                n_epochs=("gps_time_ns", "nunique"), el_deg=("el_deg", "median"), el_min_deg=("el_deg", "min"),
                el_max_deg=("el_deg", "max"), cn0_mean_dbhz=("cn0_dbhz", "mean"),
                prc_mean_mps=("prc_mps", "mean"), n_prc=("prc_mps", "count"))
    # Sample stds with np.std on each satellite's finite values in table order (as a
    # per-group apply would, without building a Series per group).
    code = pd.factorize(ser["sv"], use_na_sentinel=True)[0]   # groupby(sort=False) order
    keep = np.flatnonzero(code >= 0)
    order = keep[np.argsort(code[keep], kind="stable")]
    bounds = np.searchsorted(code[order], np.arange(len(agg) + 1))
    for col, name in (("cn0_dbhz", "cn0_std_dbhz"), ("prc_mps", "prc_std_mps")):
        v = ser[col].to_numpy(np.float64)[order]
        out = np.full(len(agg), np.nan)
        for k in range(len(agg)):
            x = v[bounds[k]:bounds[k + 1]]
            x = x[np.isfinite(x)]
            if len(x) >= min_epochs:
                out[k] = float(np.std(x, ddof=1))
        agg[name] = out
    chars = agg.reset_index()
    chars = chars[["sv", "constellation", "signal", "n_epochs", "el_deg", "el_min_deg", "el_max_deg",
                   "cn0_mean_dbhz", "cn0_std_dbhz", "prc_mean_mps", "prc_std_mps", "n_prc"]]
    chars = sort_by_sv(chars)
    chars.attrs.update(mask_deg=float(mask_deg), drift=drift, method=method, n_epochs_session=int(n_ep))
    return (chars, ser) if return_series else chars


def classify_signals(chars: pd.DataFrame, *, mask_deg: float | None = None, prc_avg: float | None = None,
                     cn0_avg: float | None = None, rule: str = "both") -> pd.DataFrame:
    """Visible/invisible by signal characteristics (paper section 2.5.4).

    Parameters
    ----------
    chars : pandas.DataFrame
        Columns ``sv, el_deg, prc_std_mps, cn0_std_dbhz`` (e.g.
        :func:`signal_characteristics`).
    mask_deg : float, optional
        Elevation mask; default ``chars.attrs["mask_deg"]`` or 15.
    prc_avg, cn0_avg : float, optional
        Override the session averages (default: the mean over the satellites
        with ``el_deg >= mask_deg`` and finite standard deviations).
    rule : {"both", "prc", "cn0", "either"}, default "both"
        Invisible when Prc std *and* C/N0 std are >= their averages (the
        paper), or only Prc, only C/N0, or either of them (for comparison).

    Returns
    -------
    pandas.DataFrame
        ``chars`` plus ``prc_high, cn0_high`` (std >= average),
        ``signal_visible`` (bool) and ``signal_reason`` (``""``, ``"EA"``,
        ``"Prc+C/N0"`` (or the ``rule``'s label) or ``"epochs"``).  ``attrs``: ``prc_avg_mps``,
        ``cn0_avg_dbhz``, ``mask_deg``.
    """
    _wls.require_columns(chars, ["sv", "el_deg", "prc_std_mps", "cn0_std_dbhz"], "classify_signals")
    if mask_deg is None:
        mask_deg = chars.attrs.get("mask_deg", 15.0)
    out = chars.copy()
    el = out["el_deg"].to_numpy(np.float64)
    p = out["prc_std_mps"].to_numpy(np.float64)
    c = out["cn0_std_dbhz"].to_numpy(np.float64)
    low = ~(el >= mask_deg)  # NaN elevation counts as below the mask
    valid = np.isfinite(p) & np.isfinite(c)
    pool = ~low & valid
    if prc_avg is None:
        prc_avg = float(p[pool].mean()) if pool.any() else np.nan
    if cn0_avg is None:
        cn0_avg = float(c[pool].mean()) if pool.any() else np.nan
    with np.errstate(invalid="ignore"):
        ph, ch = p >= prc_avg, c >= cn0_avg
    rules = {"both": (ph & ch, "Prc+C/N0"), "prc": (ph, "Prc"), "cn0": (ch, "C/N0"), "either": (ph | ch, "Prc|C/N0")}
    one_of("rule", rule, rules)
    hit, label = rules[rule]
    reason = np.where(low, "EA", np.where(~valid, "epochs", np.where(hit, label, "")))
    out["prc_high"] = ph
    out["cn0_high"] = ch
    out["signal_visible"] = reason == ""
    out["signal_reason"] = reason
    out.attrs.update(chars.attrs)
    out.attrs.update(prc_avg_mps=prc_avg, cn0_avg_dbhz=cn0_avg, mask_deg=float(mask_deg))
    return out


def classify_windows(obs: pd.DataFrame, window_s: float, *, mask_deg: float = 15.0, rule: str = "both",
                     **kwargs) -> pd.DataFrame:
    """Signal classification over consecutive time windows (for a moving receiver).

    The session is cut into windows of ``window_s`` seconds from its first
    epoch; each window with at least 2 epochs is classified on its own
    (:func:`signal_characteristics` + :func:`classify_signals`, ``kwargs``
    passed to the former).

    Returns
    -------
    pandas.DataFrame
        Aligned with ``obs`` rows: ``window`` (int), ``signal_visible``
        (boolean, NA where the window could not be classified, or the row's
        signal is not its satellite's primary one) and ``signal_reason``.
    """
    _wls.require_columns(obs, ["gps_time_ns", "sv"], "classify_windows")
    finite("window_s", window_s, positive=True)
    t = obs["gps_time_ns"].to_numpy(np.int64)
    win = ((t - t.min()) // int(round(window_s * 1e9))).astype(np.int64)
    vis = pd.Series(pd.NA, index=obs.index, dtype="boolean")
    why = pd.Series("", index=obs.index, dtype=object)
    for w in np.unique(win):
        sub = obs[win == w]
        if sub["gps_time_ns"].nunique() < 2:
            continue
        cl = classify_signals(signal_characteristics(sub, mask_deg=mask_deg, **kwargs), rule=rule).set_index("sv")
        sv = sub["sv"].astype(str)
        ok = sv.isin(cl.index)
        vis.loc[sub.index[ok]] = cl.loc[sv[ok], "signal_visible"].to_numpy(bool)
        why.loc[sub.index[ok]] = cl.loc[sv[ok], "signal_reason"].to_numpy()
    return pd.DataFrame({"window": win, "signal_visible": vis, "signal_reason": why}, index=obs.index)
