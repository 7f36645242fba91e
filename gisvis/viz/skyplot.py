"""Sky plots: the horizon of a station and the satellite tracks on a polar chart.

Layout as the paper's Fig. 6: north up, azimuth clockwise, the zenith at the
centre and the horizon (el = 0) on the outer circle, the radius being the
zenith angle ``90 - el_deg``.  The obstructed sky -- between the horizon curve
and the outer circle -- is shaded; uncertainty bands (an object with
``.inner`` / ``.outer`` sky masks) are shaded between their two curves.

Satellite classes
-----------------
Tracks are coloured by the satellite's final class (:data:`SV_CLASSES`),
derived from :func:`gisvis.method.combine.combine_with_skymask` by
:func:`final_classes`:

=====================  ===============================================
class                  meaning
=====================  ===============================================
selected               above the mask and signal-visible ("common")
candidate accepted     behind the mask, signal-visible, correlation ok
candidate rejected     behind the mask, signal-visible, correlation low
excluded by signal     above the mask but signal-invisible (or unseen)
below the mask         behind the mask and signal-invisible
=====================  ===============================================

Without a classification the tracks are coloured by the mask alone
(``visible`` / ``below the mask``: at least half of the track's epochs above
the mask).
"""

from __future__ import annotations

import numpy as np

from gisvis.errors import ParameterError
from gisvis.viz.figure import CLASS_COLORS, SV_CLASSES, new_figure

__all__ = ["skyplot", "final_classes", "MASK_COLOR", "MASK_ALPHA", "BAND_COLOR"]

MASK_COLOR = "#5b5b5b"
MASK_ALPHA = 0.55
BAND_COLOR = "#E69F00"
_DENSE_STEP_DEG = 0.25


def final_classes(classes) -> dict:
    """Satellite -> final class (:data:`SV_CLASSES`) from a classification table.

    Parameters
    ----------
    classes : DataFrame, Series or dict
        A :func:`~gisvis.method.combine.combine_with_skymask` table (columns
        ``sv, category, final, sky_visible``), the ``sv_classes`` layer of a
        position GeoPackage (``sv, category, final_class, sky_class``), a
        table with ``sv`` and ``cls`` columns, or a mapping ``sv -> class``.

    Returns
    -------
    dict of str -> str
    """
    import pandas as pd

    if classes is None:
        return {}
    if isinstance(classes, dict):
        out = {str(k): str(v) for k, v in classes.items()}
    elif isinstance(classes, pd.Series):
        out = {str(k): str(v) for k, v in classes.items()}
    elif isinstance(classes, pd.DataFrame):
        if "sv" not in classes.columns:
            raise ParameterError("classes table needs an 'sv' column")
        if "final_class" in classes.columns and "final" not in classes.columns:
            # the sv_classes layer of a position GeoPackage (gisvis.pipelines.position_layers)
            classes = classes.assign(
                final=classes["final_class"].astype(str),
                sky_visible=(classes["sky_class"].astype(str) == "visible")
                if "sky_class" in classes.columns else True)
        if "cls" in classes.columns:
            out = dict(zip(classes["sv"].astype(str), classes["cls"].astype(str)))
        elif {"category", "final"} <= set(classes.columns):
            out = {}
            sky = (classes["sky_visible"] if "sky_visible" in classes.columns
                   else pd.Series(True, index=classes.index))
            for sv, cat, fin, vis in zip(classes["sv"].astype(str), classes["category"],
                                         classes["final"], sky):
                vis = bool(vis) if not pd.isna(vis) else False
                if cat == "common":
                    out[sv] = "selected"
                elif cat == "candidate":
                    out[sv] = "candidate accepted" if fin == "selected" else "candidate rejected"
                elif vis:
                    out[sv] = "excluded by signal"
                else:
                    out[sv] = "below the mask"
        else:
            raise ParameterError("classes table needs 'cls' or 'category' and 'final' columns")
    else:
        raise ParameterError(f"classes must be a DataFrame, Series or dict, got {type(classes)!r}")
    bad = sorted({v for v in out.values() if v not in CLASS_COLORS})
    if bad:
        raise ParameterError(f"unknown satellite class(es) {bad}; expected {list(SV_CLASSES)}")
    return out


def _dense(mask):
    az = np.arange(0.0, 360.0 + _DENSE_STEP_DEG / 2, _DENSE_STEP_DEG)
    el = mask.elevation_at(az % 360.0, interp="linear")
    return np.radians(az), el


def _zenith_r(el):
    return 90.0 - np.clip(el, 0.0, 90.0)


def _tracks_by_sv(tracks):
    import pandas as pd

    if not isinstance(tracks, pd.DataFrame):
        raise ParameterError("tracks must be a DataFrame with sv, az_deg, el_deg")
    missing = [c for c in ("sv", "az_deg", "el_deg") if c not in tracks.columns]
    if missing:
        raise ParameterError(f"tracks lack column(s) {missing}")
    t = tracks
    if "gps_time_ns" in t.columns:
        t = t.sort_values(["sv", "gps_time_ns"], kind="stable")
    for sv, g in t.groupby(t["sv"].astype(str), sort=True):
        yield sv, g["az_deg"].to_numpy(np.float64), g["el_deg"].to_numpy(np.float64)


def skyplot(mask, tracks=None, *, classes=None, bands=None, ax=None, title=None,
            label_tracks: bool = True, legend: bool = True, figsize=(6.4, 6.4)):
    """Draw a station's sky plot (paper Fig. 6 style).

    Parameters
    ----------
    mask : gisvis.skymask.SkyMask or None
        Horizon to shade (None: tracks only).
    tracks : pandas.DataFrame, optional
        Satellite positions ``sv, az_deg, el_deg`` (``gps_time_ns`` orders each
        track); rows below the horizon (``el_deg < 0``) are not drawn.
    classes : DataFrame, Series or dict, optional
        Final classes (see :func:`final_classes`); satellites missing from it
        are ``unclassified``.  Without it, tracks are coloured by the mask.
    bands : object with ``.inner`` and ``.outer`` SkyMask, optional
        Uncertainty of the mask; the sky between the two curves is hatched.
    ax : matplotlib polar Axes, optional
        Draw into it (must be polar); default: a new figure.
    title : str, optional
        Default: ``"Sky plot <station_id>"``.
    label_tracks : bool
        Write the satellite name at the end of each track.
    legend : bool
        Add a legend of the shaded regions and the classes present.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    if ax is None:
        fig, ax = new_figure(figsize=figsize, polar=True)
    else:
        if getattr(ax, "name", "") != "polar":
            raise ParameterError("skyplot needs polar axes (projection='polar')")
        fig = ax.figure
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    handles = []

    if mask is not None:
        th, el = _dense(mask)
        r = _zenith_r(el)
        known = np.isfinite(el)
        ax.fill_between(th, np.where(known, r, 90.0), 90.0, where=known, color=MASK_COLOR,
                        alpha=MASK_ALPHA, linewidth=0, zorder=1)
        ax.plot(th, np.where(known, r, np.nan), color="#222222", linewidth=1.0, zorder=3)
        handles.append(Patch(facecolor=MASK_COLOR, alpha=MASK_ALPHA, label="obstructed sky"))
    if bands is not None:
        inner, outer = getattr(bands, "inner", None), getattr(bands, "outer", None)
        if inner is None or outer is None:
            raise ParameterError("bands must have .inner and .outer sky masks")
        th, e1 = _dense(inner)
        _, e2 = _dense(outer)
        r1, r2 = _zenith_r(e1), _zenith_r(e2)
        ok = np.isfinite(r1) & np.isfinite(r2)
        ax.fill_between(th, np.where(ok, np.minimum(r1, r2), 0), np.where(ok, np.maximum(r1, r2), 0),
                        where=ok, facecolor=BAND_COLOR, alpha=0.35, hatch="///",
                        edgecolor=BAND_COLOR, linewidth=0, zorder=2)
        handles.append(Patch(facecolor=BAND_COLOR, alpha=0.35, hatch="///",
                             label="mask uncertainty"))

    if tracks is not None:
        cls = final_classes(classes) if classes is not None else None
        present = []
        for sv, az, el in _tracks_by_sv(tracks):
            up = np.isfinite(az) & np.isfinite(el) & (el >= 0)
            if not up.any():
                continue
            az, el = az[up], el[up]
            if cls is not None:
                c = cls.get(sv, "unclassified")
            elif mask is not None:
                vis, _ = mask.is_visible(az, el)
                c = "visible" if np.mean(vis) >= 0.5 else "below the mask"
            else:
                c = "unclassified"
            col = CLASS_COLORS[c]
            th, r = np.radians(az), 90.0 - el
            ax.plot(th, r, color=col, linewidth=1.6, zorder=4)
            ax.plot(th[-1:], r[-1:], marker="o", markersize=5, color=col, zorder=5,
                    markeredgecolor="white", markeredgewidth=0.6)
            if label_tracks:
                ax.annotate(sv, (th[-1], r[-1]), xytext=(4, 4), textcoords="offset points",
                            fontsize=7, color=col, zorder=6)
            if c not in present:
                present.append(c)
        for c in SV_CLASSES:
            if c in present:
                handles.append(Line2D([], [], color=CLASS_COLORS[c], marker="o", linewidth=1.6,
                                      label=c))

    ax.set_rlim(0.0, 90.0)
    ax.set_rticks([30.0, 60.0, 90.0])
    ax.set_yticklabels(["60°", "30°", "0°"], fontsize=7)
    ax.set_rlabel_position(22.5)
    ax.set_xticks(np.radians(np.arange(0, 360, 45)))
    ax.set_xticklabels(["N", "45°", "E", "135°", "S", "225°", "W", "315°"], fontsize=8)
    ax.grid(True, color="#bbbbbb", linewidth=0.5, zorder=0)
    ax.set_axisbelow(True)
    if title is None and mask is not None:
        title = f"Sky plot {mask.station_id}".strip()
    if title:
        ax.set_title(title, fontsize=10, pad=14)
    if legend and handles:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7,
                  frameon=False)
    return fig
