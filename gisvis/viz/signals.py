"""Signal-characteristic figures in the style of the paper's Figs. 7-10.

* ``cn0_elevation`` -- C/N0 against elevation, signal-visible and -invisible
  satellites in two colours (Fig. 7).
* ``prc_std`` -- standard deviation of Prc per satellite with the session
  average (the classification threshold, Fig. 8).
* ``visible_series`` / ``invisible_series`` -- Prc and C/N0 time series of the
  visible and of the invisible satellites (Figs. 9 and 10).  Without a
  classification, one ``series`` figure holds every satellite.
"""

from __future__ import annotations

import numpy as np

from gisvis.errors import ParameterError
from gisvis.viz.figure import new_figure

__all__ = ["signal_figures", "invisible_satellites", "VISIBLE_COLOR", "INVISIBLE_COLOR"]

VISIBLE_COLOR = "#0072B2"
INVISIBLE_COLOR = "#D55E00"


def invisible_satellites(chars) -> set:
    """Signal-invisible satellites of a classification table.

    ``chars`` is a :func:`~gisvis.method.classify.classify_signals` table
    (``signal_visible``), a :func:`~gisvis.method.combine.combine_with_skymask`
    table (``final``: the excluded ones count as invisible), or an iterable of
    names.
    """
    if chars is None:
        return set()
    cols = set(getattr(chars, "columns", []))
    if "signal_visible" in cols and "final" not in cols:
        return set(chars.loc[~chars["signal_visible"].astype(bool), "sv"].astype(str))
    if "final" in cols:
        return set(chars.loc[chars["final"] != "selected", "sv"].astype(str))
    if cols:
        raise ParameterError("chars needs a 'signal_visible' or 'final' column")
    return {str(s) for s in chars}


def _with_prc(obs):
    """``obs`` with a ``prc_mps`` column (computed by ``prc_series`` if needed), or None."""
    if "prc_mps" in obs.columns:
        return obs
    try:
        from gisvis.method.classify import prc_series
        return prc_series(obs)
    except Exception:  # no Prc possible (no Doppler / satellite states): C/N0 only
        return None


def _time_s(df):
    t = df["gps_time_ns"].to_numpy(np.int64)
    return (t - t.min()) / 1e9


def _series_figure(df, svs, title, color_cycle):
    have_prc = "prc_mps" in df.columns
    fig, ax = new_figure(figsize=(7.5, 5.5 if have_prc else 3.2))
    axes = [ax]
    if have_prc:
        ax.remove()
        axes = [fig.add_subplot(2, 1, 1), fig.add_subplot(2, 1, 2)]
    t = _time_s(df)
    for i, sv in enumerate(sorted(svs)):
        m = (df["sv"].astype(str) == sv).to_numpy()
        col = color_cycle[i % len(color_cycle)]
        order = np.argsort(t[m], kind="stable")
        if have_prc:
            axes[0].plot(t[m][order], df["prc_mps"].to_numpy(float)[m][order], color=col,
                         linewidth=1.0, label=sv)
        axes[-1].plot(t[m][order], df["cn0_dbhz"].to_numpy(float)[m][order], color=col,
                      linewidth=1.0, label=sv)
    if have_prc:
        axes[0].set_ylabel("Prc [m/s]", fontsize=8)
        axes[0].tick_params(labelsize=7, labelbottom=False)
    axes[-1].set_ylabel("C/N0 [dB-Hz]", fontsize=8)
    axes[-1].set_xlabel("time since start [s]", fontsize=8)
    axes[-1].tick_params(labelsize=7)
    axes[0].set_title(title, fontsize=10)
    if svs:
        axes[0].legend(fontsize=6, ncol=max(1, min(6, len(svs) // 4 + 1)), loc="upper right",
                       framealpha=0.7)
    for a in axes:
        a.grid(True, color="#dddddd", linewidth=0.5)
    return fig


def signal_figures(obs, chars=None) -> dict:
    """Figures of the signal characteristics of one session.

    Parameters
    ----------
    obs : pandas.DataFrame
        Per-epoch measurements: ``gps_time_ns, sv, cn0_dbhz, el_deg`` and
        either ``prc_mps`` (e.g. :func:`~gisvis.method.classify.prc_series`
        output) or what ``prc_series`` needs to compute it; without Prc only
        the C/N0 panels are drawn.
    chars : pandas.DataFrame, optional
        Classification (see :func:`invisible_satellites`); with ``prc_std_mps``
        the Prc-std figure uses its values, otherwise they are computed from
        ``obs`` (sample std).

    Returns
    -------
    dict of str -> matplotlib.figure.Figure
        Keys ``cn0_elevation``, ``prc_std`` (when Prc is known) and
        ``visible_series`` + ``invisible_series`` (with ``chars``) or ``series``.
    """
    missing = [c for c in ("gps_time_ns", "sv", "cn0_dbhz", "el_deg") if c not in obs.columns]
    if missing:
        raise ParameterError(f"signal_figures: obs lacks column(s) {missing}")
    if len(obs) == 0:
        raise ParameterError("signal_figures: obs is empty")
    df = _with_prc(obs)
    if df is None:
        df = obs
    inv = invisible_satellites(chars)
    svs = sorted(df["sv"].astype(str).unique())
    visible = [s for s in svs if s not in inv]
    invisible = [s for s in svs if s in inv]
    figs = {}

    fig, ax = new_figure(figsize=(6.0, 4.2))
    is_inv = df["sv"].astype(str).isin(inv).to_numpy()
    el, cn0 = df["el_deg"].to_numpy(float), df["cn0_dbhz"].to_numpy(float)
    # rasterized: an SVG of ~10k markers is slow to write and to open
    ax.scatter(el[~is_inv], cn0[~is_inv], s=8, color=VISIBLE_COLOR, alpha=0.7, rasterized=True,
               label="visible" if chars is not None else "all satellites")
    if is_inv.any():
        ax.scatter(el[is_inv], cn0[is_inv], s=8, color=INVISIBLE_COLOR, alpha=0.7, rasterized=True,
                   label="invisible")
    ax.set_xlabel("elevation [°]", fontsize=8)
    ax.set_ylabel("C/N0 [dB-Hz]", fontsize=8)
    ax.set_xlim(0, 90)
    ax.set_title("C/N0 against elevation", fontsize=10)
    ax.tick_params(labelsize=7)
    ax.grid(True, color="#dddddd", linewidth=0.5)
    ax.legend(fontsize=7)
    figs["cn0_elevation"] = fig

    if "prc_mps" in df.columns:
        if chars is not None and "prc_std_mps" in getattr(chars, "columns", []):
            std = dict(zip(chars["sv"].astype(str), chars["prc_std_mps"].astype(float)))
        else:
            std = {s: float(np.nanstd(g.to_numpy(float), ddof=1)) if g.notna().sum() > 1
                   else np.nan for s, g in df.groupby(df["sv"].astype(str))["prc_mps"]}
        fig, ax = new_figure(figsize=(7.5, 3.6))
        vals = np.array([std.get(s, np.nan) for s in svs])
        cols = [INVISIBLE_COLOR if s in inv else VISIBLE_COLOR for s in svs]
        ax.bar(np.arange(len(svs)), np.nan_to_num(vals), color=cols)
        avg = (chars.attrs.get("prc_avg_mps") if chars is not None and hasattr(chars, "attrs")
               else None)
        if avg is None or not np.isfinite(avg):
            avg = float(np.nanmean(vals)) if np.isfinite(vals).any() else None
        if avg is not None:
            ax.axhline(avg, color="k", linestyle="--", linewidth=0.8,
                       label=f"average {avg:.3f} m/s")
            ax.legend(fontsize=7)
        ax.set_xticks(np.arange(len(svs)))
        ax.set_xticklabels(svs, rotation=90, fontsize=6)
        ax.set_ylabel("std of Prc [m/s]", fontsize=8)
        ax.set_title("Standard deviation of Prc per satellite", fontsize=10)
        ax.tick_params(axis="y", labelsize=7)
        figs["prc_std"] = fig

    blues = ("#0072B2", "#56B4E9", "#009E73", "#332288", "#117733", "#44AA99", "#88CCEE")
    reds = ("#D55E00", "#E69F00", "#CC79A7", "#AA4499", "#882255", "#CC6677", "#DDCC77")
    if chars is not None:
        figs["visible_series"] = _series_figure(df, visible, "Signal characteristics: visible",
                                                blues)
        figs["invisible_series"] = _series_figure(df, invisible,
                                                  "Signal characteristics: invisible", reds)
    else:
        figs["series"] = _series_figure(df, svs, "Signal characteristics", blues + reds)
    return figs
