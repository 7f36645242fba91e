"""Which satellites the second WLS uses, and that WLS (layer 5, the method).

The last steps of the paper's method (sections 2.5 and 3.2): the satellites
whose Table 1 class is ``"selected"`` (:func:`selected_satellites`) give the
"SM technique" solution, a WLS with those satellites only
(:func:`solve_selected`).  With ``selected_clocks="held-isb"`` (the default of
:func:`gisvis.method.run.run_method` and ``gisvis position``) the
inter-system biases are estimated from the all-satellite fixes
(:func:`gisvis.gnss.wls.estimate_isb`) and held, so the selected solution has
4 unknowns (position + one clock) instead of 3 + the number of
constellations: in a canyon 5 selected satellites of 4 constellations still
give a fix.  ``"constellation"`` estimates one clock per constellation from
the selected satellites alone (the paper's literal method).

Too few satellites (fallback)
-----------------------------
In a deep canyon the inner mask of a 10 m region is almost the zenith, so
nearly every satellite is ``uncertain``, few or none are *common* (visible
and signal-visible), and the correlation test -- which needs common
satellites as its reference -- rejects every candidate: the selection leaves
fewer satellites than a fix needs.  A selection is *too small* when it has
fewer than ``min_selected`` satellites (default 4: position + one clock, the
need with the inter-system biases held, ``solve_wls(isb_m=...)``; pass ``3 +``
the number of constellations for one clock per constellation) or, when the
measurement table is given (``geometry=``), when its median GDOP over the
epochs exceeds ``max_gdop`` (default 10, the end of the "moderate" class of
the usual DOP scale: four satellites near the zenith are "enough" yet turn
the metre-level code errors of a phone into tens of metres, and
:func:`gisvis.gnss.wls.solve_wls` discards fixes above GDOP 50 altogether.
On the simulated high-rise canyon, 10 seeds, stopping the re-admission at
GDOP 50 instead of 10 gave 7.2 m instead of about 2.7 m median error, with
100 m outliers).
:func:`ensure_enough` (which
:func:`gisvis.method.uncertainty.combine_with_uncertainty` calls) then

1. **re-admits** signal-visible ``uncertain`` candidates that the
   correlation test excluded, best evidence first, one at a time until the
   selection is no longer too small.  The evidence, in this order (ties go to the
   next key; NaN ranks last): ``sky_los_frac`` (the geometry's own LOS
   probability over the region), the mean correlation ``candidate_corr``
   with the common satellites (the paper's test, where it could be run),
   the mean C/N0 ``cn0_mean_dbhz``, then the satellite name;
2. if even all re-admissible satellites leave it too small, falls back to
   the paper's **single-mask selection** (``single_predicted=``, the
   :func:`~gisvis.method.predict.predict_from_skymask` table at the initial
   position) when that one is not too small;
3. otherwise keeps the selection with every re-admissible satellite, flagged
   ``"insufficient"``.

Signal-invisible satellites and surely blocked ones are never re-admitted:
the fallback relaxes only the step that lacks a reference (the correlation
test), not the evidence against a satellite.

The table records it: ``readmitted`` (bool), ``readmit_rank`` and
``final_reason``; ``attrs`` hold ``fallback`` (``"none" | "readmit" |
"single-mask" | "insufficient"``), ``n_selected_raw``, ``n_readmitted``,
``readmitted`` (names), ``n_readmissible``, ``min_selected``, ``n_selected``,
``max_gdop``, ``gdop_raw`` and ``gdop`` (NaN without ``geometry``).
``min_selected=None`` (or 0) keeps the raw rule.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd

from gisvis._validate import finite as _finite, one_of, positive_int, sat_rows
from gisvis.errors import GisvisWarning, InsufficientSatellitesError, ParameterError
from gisvis.method.combine import combine_with_skymask

__all__ = ["selected_satellites", "ensure_enough", "session_gdop", "solve_selected", "FALLBACKS",
           "SELECTED_CLOCKS"]

#: How :func:`ensure_enough` ended (``attrs["fallback"]``).
FALLBACKS = ("none", "readmit", "single-mask", "insufficient")
#: Clock models of the selected solution.
SELECTED_CLOCKS = ("held-isb", "constellation")


def selected_satellites(combined: pd.DataFrame) -> list:
    """Names of the satellites whose final class is ``"selected"``, in table order.

    Parameters
    ----------
    combined : pandas.DataFrame
        A :func:`gisvis.method.combine.combine_with_skymask` (or
        :func:`~gisvis.method.uncertainty.combine_with_uncertainty`) table.

    Returns
    -------
    list of str
    """
    return combined.loc[combined["final"] == "selected", "sv"].astype(str).tolist()


def ensure_enough(table: pd.DataFrame, classes: pd.DataFrame, *, min_selected: int | None = 4,
                  single_predicted=None, geometry=None, max_gdop: float = 10.0, clocks: str = "held",
                  **combine_kwargs) -> pd.DataFrame:
    """Apply the "too few satellites" fallback (module docstring) to a combined table.

    Parameters
    ----------
    table : pandas.DataFrame
        A :func:`~gisvis.method.combine.combine_with_skymask` table with the
        columns ``sky_class``, ``sky_los_frac`` and ``cn0_mean_dbhz`` added
        (as :func:`~gisvis.method.uncertainty.combine_with_uncertainty`
        builds it); not modified.
    classes : pandas.DataFrame
        :func:`gisvis.method.classify.classify_signals` output.
    min_selected : int or None, default 4
        Fewest satellites the selection must leave; ``None`` or 0: no fallback.
    single_predicted : pandas.DataFrame, optional
        The single-mask prediction at the initial position (second fallback).
    geometry : pandas.DataFrame, optional
        The measurement table, for the GDOP test.
    max_gdop : float, default 10
    clocks : {"held", "constellation"}, default "held"
        Clock unknowns of that GDOP.
    **combine_kwargs
        Passed to ``combine_with_skymask`` for the single-mask fallback.

    Returns
    -------
    pandas.DataFrame
        The table plus ``readmitted`` and ``readmit_rank``; ``attrs`` add
        ``fallback`` (one of :data:`FALLBACKS`), ``n_selected_raw``,
        ``n_readmitted``, ``readmitted``, ``n_readmissible``,
        ``min_selected``, ``max_gdop``, ``gdop_raw``, ``gdop`` and
        ``n_selected``.

    Raises
    ------
    ParameterError
        Bad ``min_selected``, ``max_gdop``, ``clocks``, ``single_predicted``
        or ``geometry``.
    """
    need = 0 if min_selected is None else positive_int("min_selected", min_selected, minimum=0)
    if single_predicted is not None and not isinstance(single_predicted, pd.DataFrame):
        raise ParameterError("single_predicted must be a predict_from_skymask table (DataFrame)")
    gmax = _finite("max_gdop", max_gdop, positive=True)
    one_of("clocks", clocks, ("held", "constellation"))
    geo = None if geometry is None else _geometry_arrays(geometry)
    out = table.copy()
    attrs = dict(out.attrs)
    out["readmitted"] = False
    out["readmit_rank"] = np.nan
    n_raw = int((out["final"] == "selected").sum())

    def gdop_of(t):
        if geo is None:
            return np.nan
        return _gdop_median(geo, t.loc[t["final"] == "selected", "sv"].astype(str), clocks)

    def short(t):
        n = int((t["final"] == "selected").sum())
        return need > 0 and (n < need or (geo is not None and not gdop_of(t) <= gmax))

    attrs.update(n_selected_raw=n_raw, min_selected=need, fallback="none", n_readmitted=0,
                 readmitted=[], n_readmissible=0, max_gdop=gmax, gdop_raw=gdop_of(out))
    if short(out):
        out, attrs = _fallback(out, attrs, classes, need, single_predicted, combine_kwargs, short)
    attrs["n_selected"] = int((out["final"] == "selected").sum())
    attrs["gdop"] = gdop_of(out)
    out.attrs.update(attrs)
    return out


def solve_selected(obs: pd.DataFrame, sats, *, fixes_all=None, isb_m=None, weights: str = "sigma",
                   clocks: str = "constellation", selected_clocks: str = "held-isb", initial_ecef=None):
    """The second WLS: the selected satellites only (the paper's "SM technique").

    Parameters
    ----------
    obs : pandas.DataFrame
        Measurement table with satellite states.
    sats : iterable of str
        The selected satellites (:func:`selected_satellites`).
    fixes_all : pandas.DataFrame, optional
        All-satellite fixes; their inter-system biases are held
        (:func:`gisvis.gnss.wls.estimate_isb`) unless ``isb_m`` is given.
    isb_m : dict, optional
        Inter-system biases to hold (``{group: m}``).
    weights, clocks
        :func:`gisvis.gnss.wls.solve_wls` options (the same as the
        all-satellite solution's).
    selected_clocks : {"held-isb", "constellation"}, default "held-isb"
        Module docstring; ignored with ``clocks="single"``.
    initial_ecef : array_like (3,), optional
        Start of the iteration and reference of the outlier flag (> 1 km
        from it): the initial position.

    Returns
    -------
    fixes : pandas.DataFrame or None
        Per-epoch fixes; None (with a :class:`~gisvis.errors.GisvisWarning`)
        when no ISB can be held or the satellites give no usable fix.
    """
    from gisvis.gnss.wls import estimate_isb, session_mean, solve_wls

    one_of("selected_clocks", selected_clocks, SELECTED_CLOCKS)
    sats = [str(s) for s in sats]
    kw = {}
    if selected_clocks == "held-isb" and clocks != "single":
        if isb_m is None and fixes_all is not None:
            try:
                isb_m = estimate_isb(fixes_all)
            except InsufficientSatellitesError:  # no converged epoch: nothing to hold
                isb_m = None
        if isb_m is None:
            warnings.warn("no inter-system bias could be estimated from wls_all; 'selected' "
                          "is left out", GisvisWarning, stacklevel=2)
            return None
        kw["isb_m"] = dict(isb_m)
    try:
        f = solve_wls(obs, weights=weights, clocks=clocks, sats=sats, initial_ecef=initial_ecef,
                      reference_ecef=initial_ecef, **kw)
        session_mean(f)  # raises when every solved epoch is flagged
        return f
    except InsufficientSatellitesError as exc:
        warnings.warn(f"the {len(sats)} selected satellite(s) give no fix ({exc}); "
                      "'selected' is left out", GisvisWarning, stacklevel=2)
        return None


def _geometry_arrays(geometry):
    """(epoch codes, sv names, unit vectors ENU) of one row per epoch and satellite."""
    if not isinstance(geometry, pd.DataFrame):
        raise ParameterError("geometry must be the measurement table (a DataFrame)")
    key = "gps_time_ns" if "gps_time_ns" in geometry.columns else "epoch"
    t = sat_rows(geometry, key, "geometry")
    t = t[np.isfinite(t["az_deg"].to_numpy(float)) & np.isfinite(t["el_deg"].to_numpy(float))]
    a, e = np.radians(t["az_deg"].to_numpy(float)), np.radians(t["el_deg"].to_numpy(float))
    u = np.column_stack([np.cos(e) * np.sin(a), np.cos(e) * np.cos(a), np.sin(e)])
    ep = pd.factorize(t[key])[0]
    return ep, t["sv"].to_numpy(object), u


def session_gdop(geometry, sats, *, clocks: str = "held") -> float:
    """Median over epochs of the GDOP of the satellites ``sats``.

    Parameters
    ----------
    geometry : pandas.DataFrame
        ``sv, az_deg, el_deg`` and ``gps_time_ns`` (or ``epoch``) per row.
    sats : iterable of str
    clocks : {"held", "constellation"}
        One clock unknown, or one per constellation (first letter of the
        name) present in the epoch.

    Returns
    -------
    float
        ``median_t sqrt(trace((G^T G)^-1))``; an epoch with fewer satellites
        than unknowns, or a singular geometry, counts as infinite.
    """
    one_of("clocks", clocks, ("held", "constellation"))
    return _gdop_median(_geometry_arrays(geometry), sats, clocks)


def _gdop_median(geo, sats, clocks):
    ep, sv, u = geo
    sats = set(map(str, sats))
    use = np.array([s in sats for s in sv], bool)
    n_ep = int(ep.max()) + 1 if ep.size else 0
    if n_ep == 0:
        return np.inf
    out = np.full(n_ep, np.inf)
    for k in range(n_ep):
        m = use & (ep == k)
        if not m.any():
            continue
        if clocks == "held":
            C = np.ones((int(m.sum()), 1))
        else:
            con = np.array([s[:1] for s in sv[m]])
            C = (con[:, None] == np.unique(con)[None, :]).astype(float)
        G = np.hstack([-u[m], C])
        if G.shape[0] < G.shape[1]:
            continue
        try:
            Q = np.linalg.inv(G.T @ G)
        except np.linalg.LinAlgError:
            continue
        tr = float(np.trace(Q))
        if np.isfinite(tr) and tr > 0:
            out[k] = math.sqrt(tr)
    return float(np.median(out))


def _readmit_order(out, pool):
    """Pool indices, best evidence first (module docstring): LOS fraction, corr, C/N0, name."""
    def key(col):
        v = _num(out[col])[pool] if col in out.columns else np.full(len(pool), np.nan)
        return np.where(np.isfinite(v), -v, np.inf)  # descending, NaN last
    keys = [out["sv"].astype(str).to_numpy()[pool], key("cn0_mean_dbhz"),
            key("candidate_corr"), key("sky_los_frac")]
    return pool[np.lexsort(keys)]


def _num(s):
    return pd.to_numeric(s, errors="coerce").to_numpy(np.float64)


def _fmt(v, spec):
    return "nan" if not np.isfinite(v) else format(v, spec)


def _fallback(out, attrs, classes, need, single_predicted, kwargs, short):
    n_raw = attrs["n_selected_raw"]
    why = (f"{n_raw} selected < min_selected {need}" if n_raw < need else
           f"GDOP {attrs['gdop_raw']:.0f} > max_gdop {attrs['max_gdop']:g}")
    pool = np.flatnonzero(((out["category"] == "candidate") & (out["sky_class"] == "uncertain")
                           & (out["final"] == "excluded")).to_numpy())
    order = _readmit_order(out, pool)
    names = []
    for rank, i in enumerate(order, start=1):
        out.iat[i, out.columns.get_loc("readmit_rank")] = float(rank)
    for i in order:
        if not short(out):
            break
        r = out.iloc[i]
        out.iat[i, out.columns.get_loc("final")] = "selected"
        out.iat[i, out.columns.get_loc("readmitted")] = True
        out.iat[i, out.columns.get_loc("final_reason")] = (
            f"re-admitted (rank {int(r['readmit_rank'])}: LOS fraction "
            f"{_fmt(float(r['sky_los_frac']), '.2f')}, "
            f"corr {_fmt(float(r['candidate_corr']), '.2f')}, "
            f"C/N0 {_fmt(float(r.get('cn0_mean_dbhz', np.nan)), '.1f')} dB-Hz): "
            f"raw selection too small ({why}); was '{r['final_reason']}'")
        names.append(str(r["sv"]))
    attrs.update(n_readmitted=len(names), readmitted=names, n_readmissible=len(order))
    if not short(out):
        attrs["fallback"] = "readmit"
        return out, attrs
    if single_predicted is not None:
        single = combine_with_skymask(classes, single_predicted, **kwargs)
        if not short(single):
            single = single.copy()
            key = out.set_index(out["sv"].astype(str))
            sv = single["sv"].astype(str)
            for c in ("sky_class", "sky_los_frac", "cn0_mean_dbhz"):
                single[c] = key[c].reindex(sv).to_numpy()
            single["readmitted"] = False
            single["readmit_rank"] = np.nan
            single["final_reason"] = [
                f"single-mask fallback: {r} (uncertainty selection too small ({why}), "
                f"also with all {len(names)} re-admissible)" for r in single["final_reason"]]
            attrs.update({k: v for k, v in single.attrs.items()
                          if k in ("n_common", "n_candidates")})
            attrs.update(fallback="single-mask", n_readmitted=0, readmitted=[])
            return single, attrs
    attrs["fallback"] = "insufficient"
    return out, attrs
