"""Review layer (10): figures, 3D scenes and QGIS styles of gisvis results.

It reads results and draws them; it computes nothing new.  Submodules (matplotlib and
pyvista are imported only when a function runs):

* :mod:`gisvis.viz.figure` -- :func:`new_figure`, :func:`save_figure` (PNG + SVG,
  atomic), :func:`figure_png_bytes`, the satellite class colours (``CLASS_COLORS``)
* :mod:`gisvis.viz.skyplot` -- :func:`skyplot` (paper Fig. 6 style sky plot)
* :mod:`gisvis.viz.mapfig` -- :func:`map_figure` (hillshade map with results)
* :mod:`gisvis.viz.signals` -- :func:`signal_figures` (paper Figs. 7-10)
* :mod:`gisvis.viz.scene3d` -- :func:`scene3d` (pyvista scene, .vtm, screenshot)
* :mod:`gisvis.viz.styles` -- QGIS ``.qml`` files and GeoPackage ``layer_styles``

Figures use matplotlib's object-oriented API only (no pyplot state, no rcParams).
"""

from gisvis._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "new_figure": "figure", "save_figure": "figure", "figure_png_bytes": "figure",
    "figure_rgba": "figure", "solution_color": "figure", "CLASS_COLORS": "figure",
    "SV_CLASSES": "figure", "SOLUTION_COLORS": "figure",
    "skyplot": "skyplot", "final_classes": "skyplot",
    "map_figure": "mapfig", "hillshade": "mapfig",
    "signal_figures": "signals",
    "scene3d": "scene3d", "rendering_available": "scene3d",
    "style_gpkg": "styles", "write_raster_qml": "styles", "write_vector_qml": "styles",
    "style_outputs": "styles",
}, submodules=("figure", "skyplot", "mapfig", "signals", "scene3d", "styles"))
