"""Table 1: the sky-mask prediction combined with the signal classification (layer 5, the method).

Step 3 of the paper's decision chain (sections 2.5 and 3.2, Table 1), after
:mod:`gisvis.method.predict` (sky-mask visibility) and
:mod:`gisvis.method.classify` (EA, C/N0 spread, Prc):

* predicted visible and signal-visible -> selected (``"common"``);
* predicted invisible but signal-visible -> *candidate*, selected when the
  mean Pearson correlation of its Prc series with the common satellites'
  series (:func:`candidate_correlation`) is >= ``corr_min`` (0.4, section 3.2);
* not observed, or signal-invisible -> excluded, even if predicted visible.

:func:`final_table` lays the selection out as the paper's Tables 17, 19, 21.
Which satellites the second WLS then uses (and the fallbacks of the
uncertainty-aware variant) is :mod:`gisvis.method.select`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from gisvis._validate import in_range
from gisvis.gnss import wls as _wls
from gisvis.gnss.signals import sort_by_sv
from gisvis.method.classify import _const_of

__all__ = ["candidate_correlation", "combine_with_skymask", "final_table", "CONSTELLATION_COLUMNS"]

#: Constellation letter -> column of the paper's Tables 17, 19, 21 (B/Q: paper letters).
CONSTELLATION_COLUMNS = {"G": "GPS", "R": "GLO", "J": "QZS", "Q": "QZS", "C": "BDS", "B": "BDS", "E": "GAL"}


def candidate_correlation(series: pd.DataFrame, candidate: str, common, *, column: str = "prc_raw_mps",
                          min_overlap: int = 3) -> float:
    """Mean Pearson correlation of a candidate's Prc series with the common satellites' series.

    Each pair uses the epochs where both series are finite (at least
    ``min_overlap``, both non-constant); pairs that fail are skipped.  NaN
    when no pair qualifies.
    """
    wide = series.pivot_table(index="gps_time_ns", columns="sv", values=column, aggfunc="mean")
    return _mean_corr(wide, candidate, list(common), min_overlap)


def _mean_corr(wide, cand, common, min_overlap):
    if cand not in wide.columns:
        return np.nan
    a = wide[cand].to_numpy(np.float64)
    rs = []
    for s in common:
        if s == cand or s not in wide.columns:
            continue
        b = wide[s].to_numpy(np.float64)
        m = np.isfinite(a) & np.isfinite(b)
        if m.sum() < min_overlap:
            continue
        x, y = a[m] - a[m].mean(), b[m] - b[m].mean()
        den = np.sqrt((x * x).sum() * (y * y).sum())
        if den > 0:
            rs.append(float((x * y).sum() / den))
    return float(np.mean(rs)) if rs else np.nan


def _predicted_frame(predicted):
    if isinstance(predicted, pd.DataFrame):
        _wls.require_columns(predicted, ["sv", "sky_visible"], "combine_with_skymask(predicted)")
        p = predicted.copy()
        p["sv"] = p["sv"].astype(str)
        return p, False
    if isinstance(predicted, pd.Series) and predicted.dtype == bool:
        return pd.DataFrame({"sv": predicted.index.astype(str), "sky_visible": predicted.to_numpy()}), False
    names = [predicted] if isinstance(predicted, str) else list(predicted)
    return pd.DataFrame({"sv": [str(s) for s in names], "sky_visible": True}), True


def combine_with_skymask(classes: pd.DataFrame, predicted, *, corr_min: float = 0.4, prc_series=None,
                         candidate_corr=None, corr_column: str = "prc_raw_mps",
                         min_overlap: int = 3) -> pd.DataFrame:
    """Table 1: combine the sky-mask prediction with the signal classification.

    Parameters
    ----------
    classes : pandas.DataFrame
        :func:`gisvis.method.classify.classify_signals` output (the observed satellites).
    predicted : DataFrame, bool Series or iterable of str
        Sky-mask prediction: a :func:`gisvis.method.predict.predict_from_skymask` table, a bool
        Series indexed by satellite, or the names of the predicted-visible
        satellites (every other observed satellite is then predicted
        invisible).
    corr_min : float, default 0.4
        Mean correlation at which a candidate is selected (section 3.2).
    prc_series : pandas.DataFrame, optional
        :func:`gisvis.method.classify.prc_series` table for the candidate correlations.
    candidate_corr : dict, optional
        Precomputed mean correlations ``{sv: r}`` (take precedence).
    corr_column : str, default "prc_raw_mps"
        Series column correlated (module docstring).
    min_overlap : int, default 3
        Fewest shared epochs per pair.

    Returns
    -------
    pandas.DataFrame
        One row per satellite observed or predicted: ``sv, constellation,
        observed, sky_visible, sky_visible_frac, sky_margin_med_deg,
        signal_visible, signal_reason, el_deg, prc_std_mps, cn0_std_dbhz,
        category`` (``"common" | "candidate" | "signal-invisible" |
        "not observed"``), ``candidate_corr, final`` (``"selected" |
        "excluded"``) and ``final_reason``.  ``attrs``: ``n_common``,
        ``n_candidates``, ``n_selected``, ``corr_min``.
    """
    _wls.require_columns(classes, ["sv", "signal_visible", "signal_reason"], "combine_with_skymask")
    in_range("corr_min", corr_min, -1.0, 1.0)
    pred, names_only = _predicted_frame(predicted)
    cl = classes.copy()
    cl["sv"] = cl["sv"].astype(str)
    keep = [c for c in ("sky_visible_frac", "sky_margin_med_deg") if c in pred.columns]
    df = cl.merge(pred[["sv", "sky_visible", *keep]], on="sv", how="outer", indicator=True)
    df["observed"] = df["_merge"].isin(["both", "left_only"])
    if names_only:
        df["sky_visible"] = df["sky_visible"].fillna(False)
    df = df.drop(columns="_merge")
    for c in ("sky_visible_frac", "sky_margin_med_deg", "el_deg", "prc_std_mps", "cn0_std_dbhz"):
        if c not in df.columns:
            df[c] = np.nan
    if "constellation" not in df.columns:
        df["constellation"] = _const_of(df["sv"])
    df["constellation"] = df["constellation"].fillna(pd.Series(_const_of(df["sv"]), index=df.index))
    sky = df["sky_visible"].astype("boolean")
    sig = df["signal_visible"].astype("boolean").fillna(False).to_numpy(bool)
    obs_ = df["observed"].to_numpy(bool)
    skyv = sky.fillna(False).to_numpy(bool)
    df["sky_visible"] = skyv  # unknown prediction = not predicted visible (a candidate)
    cat = np.where(~obs_, "not observed", np.where(~sig, "signal-invisible",
                                                   np.where(skyv, "common", "candidate")))
    df["category"] = cat
    common = df.loc[cat == "common", "sv"].tolist()
    corr = np.full(len(df), np.nan)
    wide = None
    if prc_series is not None:
        wide = prc_series.pivot_table(index="gps_time_ns", columns="sv", values=corr_column, aggfunc="mean")
    for i in np.flatnonzero(cat == "candidate"):
        s = df["sv"].iat[i]
        if candidate_corr is not None and s in candidate_corr:
            corr[i] = float(candidate_corr[s])
        elif wide is not None and common:
            corr[i] = _mean_corr(wide, s, common, min_overlap)
    df["candidate_corr"] = corr
    final = np.where(cat == "common", "selected", "excluded")
    reason = np.empty(len(df), dtype=object)
    sr = df["signal_reason"].fillna("").astype(str).to_numpy()
    for i in range(len(df)):
        if cat[i] == "not observed":
            reason[i] = "not observed"
        elif cat[i] == "signal-invisible":
            reason[i] = f"signal invisible ({sr[i]})"
        elif cat[i] == "common":
            reason[i] = "common"
        elif not common:
            reason[i] = "candidate: no common satellites"
        elif not np.isfinite(corr[i]):
            reason[i] = "candidate: no correlation"
        elif corr[i] >= corr_min:
            final[i] = "selected"
            reason[i] = f"candidate corr {corr[i]:.2f} >= {corr_min:g}"
        else:
            reason[i] = f"candidate corr {corr[i]:.2f} < {corr_min:g}"
    df["final"] = final
    df["final_reason"] = reason
    cols = ["sv", "constellation", "observed", "sky_visible", "sky_visible_frac", "sky_margin_med_deg",
            "signal_visible", "signal_reason", "el_deg", "prc_std_mps", "cn0_std_dbhz", "category",
            "candidate_corr", "final", "final_reason"]
    df["signal_visible"] = df["signal_visible"].astype("boolean").fillna(False).astype(bool)
    df["signal_reason"] = df["signal_reason"].fillna("not observed")
    out = sort_by_sv(df[cols])
    out.attrs.update(n_common=len(common), n_candidates=int((cat == "candidate").sum()),
                     n_selected=int((final == "selected").sum()), corr_min=float(corr_min))
    return out


def final_table(combined: pd.DataFrame) -> pd.DataFrame:
    """Selected satellites in the layout of the paper's Tables 17, 19, 21.

    Columns ``GPS, GLO, QZS, BDS, GAL``; each column lists that
    constellation's selected satellites from the top, padded with ``""``.
    """
    sel = sort_by_sv(combined[combined["final"] == "selected"][["sv"]].copy())
    cols = {k: [] for k in ("GPS", "GLO", "QZS", "BDS", "GAL")}
    for s in sel["sv"]:
        col = CONSTELLATION_COLUMNS.get(s[:1])
        if col:
            cols[col].append(s)
    n = max((len(v) for v in cols.values()), default=0)
    return pd.DataFrame({k: v + [""] * (n - len(v)) for k, v in cols.items()})
