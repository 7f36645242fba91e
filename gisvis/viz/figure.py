"""Figure plumbing of the review layer (10): OO matplotlib, atomic saving, class colours.

Every figure of :mod:`gisvis.viz` and :mod:`gisvis.report` starts from :func:`new_figure`
and is written by :func:`save_figure` (PNG + SVG, atomically, never over an existing file
without ``overwrite=True``) or embedded with :func:`figure_png_bytes`.  The satellite class
colours are the same in the sky plots, the maps, the report and the QGIS styles.

Only the object-oriented API is used (``matplotlib.figure.Figure`` with an Agg
canvas), so nothing here touches pyplot's global state or ``rcParams``.
"""

from __future__ import annotations

from pathlib import Path

from gisvis.errors import ParameterError
from gisvis.io.styles import CLASS_COLORS, SOLUTIONS, SV_CLASSES  # one palette with QGIS
from gisvis.provenance import atomic_output, check_output

__all__ = ["SV_CLASSES", "CLASS_COLORS", "SOLUTION_COLORS", "solution_color", "new_figure",
           "figure_rgba", "save_figure", "figure_png_bytes"]

#: Solution name -> colour for fixes and error vectors (the QGIS styles' colours).
SOLUTION_COLORS = {"wls_all": SOLUTIONS["wls_all"][1], "selected": SOLUTIONS["selected"][1],
                   "sm": SOLUTIONS["selected"][1], "shadow": SOLUTIONS["shadow"][1],
                   "truth": "#000000"}
_EXTRA = ("#009E73", "#E69F00", "#56B4E9", "#F0E442")


def solution_color(name: str, i: int = 0) -> str:
    """Colour of a solution: fixed for the known names, cycling otherwise.

    Parameters
    ----------
    name : str
        Solution name (``"wls_all"``, ``"selected"``, ``"truth"``, ...).
    i : int
        Index of an unknown name among the unknown ones: picks the colour of the cycle.

    Returns
    -------
    str
        A ``#RRGGBB`` colour.
    """
    return SOLUTION_COLORS.get(str(name), _EXTRA[i % len(_EXTRA)])


def new_figure(figsize=(6.0, 6.0), dpi: float = 100.0, polar: bool = False):
    """A fresh ``Figure`` with an Agg canvas and one axes (polar if asked).

    Parameters
    ----------
    figsize : tuple of float
        ``(width, height)`` in inches.
    dpi : float
        Resolution of the canvas.
    polar : bool
        A polar axes (sky plots) instead of a Cartesian one.

    Returns
    -------
    fig : matplotlib.figure.Figure
    ax : matplotlib.axes.Axes
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111, projection="polar" if polar else None)
    return fig, ax


def figure_rgba(fig):
    """Render a figure and return its pixels.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        A figure; one without an Agg canvas gets one.

    Returns
    -------
    ndarray, shape (H, W, 4), uint8
        The RGBA pixels (a copy).
    """
    import numpy as np

    if fig.canvas is None or not hasattr(fig.canvas, "buffer_rgba"):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        FigureCanvasAgg(fig)
    fig.canvas.draw()
    return np.array(fig.canvas.buffer_rgba(), copy=True)


def save_figure(fig, path_stem, *, overwrite: bool = False, dpi: float = 150.0,
                formats=("png", "svg")) -> list:
    """Write a figure as PNG and SVG, each atomically.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path_stem : path-like
        Output path without extension (an extension given is replaced).
    overwrite : bool
        Replace existing files (checked for all formats before writing any).
    dpi : float
        Resolution of the PNG.
    formats : sequence of str
        Extensions to write.

    Returns
    -------
    list of pathlib.Path
        The written files, in ``formats`` order.
    """
    stem = Path(path_stem)
    if stem.suffix.lower() in (".png", ".svg", ".pdf"):
        stem = stem.with_suffix("")
    if not formats:
        raise ParameterError("save_figure needs at least one format")
    paths = [stem.with_name(f"{stem.name}.{ext}") for ext in formats]
    for p in paths:
        check_output(p, overwrite)
    out = []
    for p, ext in zip(paths, formats):
        with atomic_output(p, overwrite) as tmp:
            fig.savefig(tmp, format=ext, dpi=dpi, bbox_inches="tight",
                        metadata={"Software": "gisvis"} if ext == "png" else None)
        out.append(p)
    return out


def figure_png_bytes(fig, dpi: float = 110.0) -> bytes:
    """The figure as PNG bytes (for embedding in the HTML report).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    dpi : float
        Resolution of the PNG.

    Returns
    -------
    bytes
        The PNG file's content.
    """
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()
