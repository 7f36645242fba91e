"""Map figure: DSM hillshade with stations, fixes, session means, error vectors and scores.

Everything is drawn in the DSM's CRS (metres).  Fixes given as ``lat_deg`` /
``lon_deg`` are projected into it with pyproj.  The scale bar and the north
arrow are drawn in axes coordinates (grid north: the DSM is north-up).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from gisvis.errors import ParameterError
from gisvis.viz.figure import new_figure, solution_color

__all__ = ["map_figure", "hillshade", "load_grid_array", "STATION_COLOR"]

STATION_COLOR = "#FFD400"


def load_grid_array(src):
    """``(array, Grid)`` from a GeoTIFF path or an ``(array, Grid)`` pair
    (:func:`gisvis.io.raster.read_dsm`, +-inf kept as given)."""
    from gisvis.io.raster import read_dsm

    if isinstance(src, (str, Path, tuple)):
        return read_dsm(src, finite=False)
    raise ParameterError("expected a raster path or an (array, Grid) pair")


def hillshade(dem, res_m: float, *, azdeg: float = 315.0, altdeg: float = 45.0,
              vert_exag: float = 1.0) -> np.ndarray:
    """Hillshade in [0, 1] (matplotlib ``LightSource``); NaN cells stay NaN."""
    from matplotlib.colors import LightSource

    dem = np.asarray(dem, dtype=np.float64)
    nan = ~np.isfinite(dem)
    filled = dem
    if nan.any():
        if nan.all():
            return np.full(dem.shape, np.nan)
        filled = np.where(nan, np.nanmedian(dem), dem)
    hs = LightSource(azdeg=azdeg, altdeg=altdeg).hillshade(filled, vert_exag=vert_exag,
                                                           dx=res_m, dy=res_m)
    hs[nan] = np.nan
    return hs


def _xy_table(df, crs, what):
    """(x, y) arrays of a table: x_m/y_m, geometry, or lat_deg/lon_deg projected to crs."""
    cols = set(getattr(df, "columns", []))
    if {"x_m", "y_m"} <= cols:
        return df["x_m"].to_numpy(np.float64), df["y_m"].to_numpy(np.float64)
    if hasattr(df, "geometry") and "geometry" in cols:
        g = df.geometry
        if getattr(df, "crs", None) is not None and crs is not None:
            g = g.to_crs(crs)
        return g.x.to_numpy(np.float64), g.y.to_numpy(np.float64)
    if {"lat_deg", "lon_deg"} <= cols:
        if crs is None:
            raise ParameterError(f"{what}: lat/lon given but the DSM has no CRS")
        from gisvis.geo import transform_xy
        x, y = transform_xy(df["lon_deg"].to_numpy(np.float64), df["lat_deg"].to_numpy(np.float64),
                            "EPSG:4326", crs)
        return np.asarray(x, float), np.asarray(y, float)
    raise ParameterError(f"{what} needs x_m/y_m, a geometry, or lat_deg/lon_deg columns")


def _station_points(stations, crs):
    """[(id, x, y)] from SkyMasks, a table, or (id, x, y) tuples."""
    from gisvis.skymask import SkyMask

    if stations is None:
        return []
    if isinstance(stations, SkyMask):
        stations = [stations]
    if hasattr(stations, "columns"):
        x, y = _xy_table(stations, crs, "stations")
        ids = (stations["station_id"].astype(str).tolist() if "station_id" in stations.columns
               else [str(i) for i in range(len(x))])
        return list(zip(ids, x, y))
    out = []
    for s in stations:
        if isinstance(s, SkyMask):
            out.append((s.station_id, s.observer[0], s.observer[1]))
        else:
            sid, x, y = s
            out.append((str(sid), float(x), float(y)))
    return out


def _nice_length(target):
    if not target > 0:
        return 1.0
    p = 10 ** math.floor(math.log10(target))
    for m in (5, 2, 1):
        if m * p <= target:
            return m * p
    return p


def _scale_bar(ax, width_m):
    """A black/white bar of a round length at the lower left, labelled in metres."""
    from matplotlib.patches import Rectangle

    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    length = _nice_length(0.25 * width_m)
    bx = x0 + 0.05 * (x1 - x0)
    by = y0 + 0.05 * (y1 - y0)
    h = 0.012 * (y1 - y0)
    for i in range(2):
        ax.add_patch(Rectangle((bx + i * length / 2, by), length / 2, h, facecolor="k" if i == 0
                               else "w", edgecolor="k", linewidth=0.8, zorder=20))
    label = f"{length:g} m" if length < 1000 else f"{length / 1000:g} km"
    ax.text(bx + length / 2, by + 1.8 * h, label, ha="center", va="bottom", fontsize=8,
            zorder=20, bbox=dict(facecolor="white", alpha=0.7, edgecolor="none", pad=1))
    return length


def _north_arrow(ax):
    ax.annotate("N", xy=(0.93, 0.95), xytext=(0.93, 0.82), xycoords="axes fraction",
                textcoords="axes fraction", ha="center", va="center", fontsize=11,
                fontweight="bold", zorder=20,
                arrowprops=dict(facecolor="black", edgecolor="black", width=4, headwidth=11,
                                headlength=10),
                bbox=dict(facecolor="white", alpha=0.7, edgecolor="none", pad=1))


def _crop(a, grid, extent, pad_cells=4):
    """The DSM window under ``extent`` (plus a few cells: the hillshade needs neighbours).

    Drawing only the visible part keeps zoomed station maps fast; a window
    outside the DSM leaves the array as is.
    """
    try:
        ex0, ey0, ex1, ey1 = (float(v) for v in extent)
    except (TypeError, ValueError):
        raise ParameterError(f"extent must be (xmin, ymin, xmax, ymax), got {extent!r}") from None
    c0 = max(0, int(math.floor((ex0 - grid.x0) / grid.res)) - pad_cells)
    c1 = min(grid.width, int(math.ceil((ex1 - grid.x0) / grid.res)) + pad_cells)
    r0 = max(0, int(math.floor((grid.y_top - ey1) / grid.res)) - pad_cells)
    r1 = min(grid.height, int(math.ceil((grid.y_top - ey0) / grid.res)) + pad_cells)
    if c1 <= c0 or r1 <= r0:
        return a, grid
    return a[r0:r1, c0:c1], grid.window(r0, c0, r1 - r0, c1 - c0)


def _as_dict(x, what):
    if x is None:
        return {}
    if isinstance(x, dict):
        return x
    raise ParameterError(f"{what} must be a dict name -> table/point")


def map_figure(dsm, *, stations=None, fixes=None, means=None, truth=None, score=None,
               masks=None, extent=None, title=None, ax=None, figsize=(7.5, 7.0),
               score_label: str = "score", legend: bool = True):
    """Map of the DSM hillshade with the GNSS results.

    Parameters
    ----------
    dsm : path-like or (ndarray, Grid)
        Surface model (its CRS is the map CRS).
    stations : sequence of SkyMask, table or ``(id, x, y)`` tuples, optional
        Drawn as yellow triangles with labels.
    fixes : dict name -> DataFrame, optional
        Per-epoch fixes of each solution (``x_m, y_m`` or ``lat_deg, lon_deg``).
    means : dict name -> (x, y), optional
        Session mean of each solution; default the mean of its ``fixes``.
    truth : (x, y), optional
        True position; error vectors are drawn from it to each mean.
    score : path-like or (ndarray, Grid), optional
        Shadow-matching score surface, drawn with a heat ramp.
    masks : sequence of SkyMask, optional
        Their visible-range footprints are outlined.
    extent : (xmin, ymin, xmax, ymax), optional
        Map window; default the whole DSM.
    ax : Axes, optional
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
        ``fig.axes[0]`` is the map; the hillshade is its first image.
    """
    from matplotlib.lines import Line2D

    from gisvis.grid import to_crs

    a, grid = load_grid_array(dsm)
    crs = None if grid.crs is None else to_crs(grid.crs)
    if extent is not None:
        a, grid = _crop(a, grid, extent)
    if ax is None:
        fig, ax = new_figure(figsize=figsize)
    else:
        fig = ax.figure
    xmin, ymin, xmax, ymax = grid.bounds
    ext = (xmin, xmax, ymin, ymax)
    hs = hillshade(a, grid.res)
    ax.imshow(np.ma.masked_invalid(hs), cmap="gray", vmin=0, vmax=1, extent=ext,
              origin="upper", interpolation="nearest", zorder=0)
    finite = a[np.isfinite(a)]
    if finite.size:
        ax.imshow(np.ma.masked_invalid(a), cmap="terrain", alpha=0.35, extent=ext,
                  origin="upper", interpolation="nearest", zorder=1,
                  vmin=float(finite.min()), vmax=float(finite.max()))
    handles = []
    if score is not None:
        s, sg = load_grid_array(score)
        sxmin, symin, sxmax, symax = sg.bounds
        im = ax.imshow(np.ma.masked_invalid(s), cmap="hot", alpha=0.6,
                       extent=(sxmin, sxmax, symin, symax), origin="upper",
                       interpolation="nearest", zorder=2)
        fig.colorbar(im, ax=ax, shrink=0.6, label=score_label)
    for m in masks or []:
        try:
            fp = m.footprint()
        except Exception:  # degenerate footprints are skipped on the map
            continue
        for poly in getattr(fp, "geoms", [fp]):
            xs, ys = poly.exterior.xy
            ax.fill(xs, ys, facecolor="#56B4E9", alpha=0.18, edgecolor="#0072B2",
                    linewidth=0.8, zorder=3)
    if masks:
        handles.append(Line2D([], [], color="#0072B2", linewidth=0.8, label="visible range"))

    fixes = _as_dict(fixes, "fixes")
    means = dict(_as_dict(means, "means"))
    for i, (name, f) in enumerate(fixes.items()):
        if f is None or len(f) == 0:
            continue
        x, y = _xy_table(f, crs, f"fixes[{name!r}]")
        col = solution_color(name, i)
        ax.plot(x, y, linestyle="none", marker=".", markersize=3, color=col, alpha=0.6,
                zorder=5)
        handles.append(Line2D([], [], linestyle="none", marker=".", color=col,
                              label=f"{name} fixes"))
        if name not in means:
            ok = np.isfinite(x) & np.isfinite(y)
            if ok.any():
                means[name] = (float(x[ok].mean()), float(y[ok].mean()))
    for i, (name, (mx, my)) in enumerate(means.items()):
        col = solution_color(name, i)
        ax.plot([mx], [my], marker="X", markersize=10, color=col, markeredgecolor="k",
                markeredgewidth=0.7, linestyle="none", zorder=8)
        handles.append(Line2D([], [], linestyle="none", marker="X", color=col,
                              markeredgecolor="k", label=f"{name} mean"))
        if truth is not None:
            ax.annotate("", xy=(mx, my), xytext=(truth[0], truth[1]), zorder=7,
                        arrowprops=dict(arrowstyle="-|>", color=col, linewidth=1.6))
    if truth is not None:
        ax.plot([truth[0]], [truth[1]], marker="*", markersize=14, color="white",
                markeredgecolor="k", linestyle="none", zorder=9)
        handles.append(Line2D([], [], linestyle="none", marker="*", color="white",
                              markeredgecolor="k", markersize=10, label="truth"))
    pts = _station_points(stations, crs)
    for sid, x, y in pts:
        ax.plot([x], [y], marker="^", markersize=9, color=STATION_COLOR, markeredgecolor="k",
                markeredgewidth=0.8, linestyle="none", zorder=10)
        ax.annotate(sid, (x, y), xytext=(6, 6), textcoords="offset points", fontsize=8,
                    zorder=11, bbox=dict(facecolor="white", alpha=0.7, edgecolor="none", pad=1))
    if pts:
        handles.append(Line2D([], [], linestyle="none", marker="^", color=STATION_COLOR,
                              markeredgecolor="k", label="station"))

    if extent is not None:
        ex0, ey0, ex1, ey1 = (float(v) for v in extent)
        if not (ex1 > ex0 and ey1 > ey0):
            raise ParameterError(f"extent must be (xmin, ymin, xmax, ymax), got {extent!r}")
        ax.set_xlim(ex0, ex1)
        ax.set_ylim(ey0, ey1)
    else:
        ax.set_xlim(xmin, xmax)
        ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.ticklabel_format(useOffset=False, style="plain")
    ax.tick_params(labelsize=7)
    crs_name = f" ({crs.to_string()})" if crs is not None else ""
    ax.set_xlabel(f"x [m]{crs_name}", fontsize=8)
    ax.set_ylabel("y [m]", fontsize=8)
    x0, x1 = ax.get_xlim()
    _scale_bar(ax, x1 - x0)
    _north_arrow(ax)
    if title:
        ax.set_title(title, fontsize=10)
    if legend and handles:
        ax.legend(handles=handles, loc="lower right", fontsize=7, framealpha=0.8)
    return fig
