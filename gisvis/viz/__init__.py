"""Figures, 3D scenes and QGIS styles for reviewing gisvis results.

Submodules (matplotlib / pyvista are imported only when a function runs):

* :mod:`gisvis.viz.skyplot` -- :func:`skyplot` (paper Fig. 6 style sky plot)
* :mod:`gisvis.viz.mapfig` -- :func:`map_figure` (hillshade map with results)
* :mod:`gisvis.viz.signals` -- :func:`signal_figures` (paper Figs. 7-10)
* :mod:`gisvis.viz.scene3d` -- :func:`scene3d` (pyvista scene, .vtm, screenshot)
* :mod:`gisvis.viz.styles` -- QGIS ``.qml`` files and GeoPackage ``layer_styles``

Figures use matplotlib's object-oriented API only (no pyplot state, no rcParams).
"""

from __future__ import annotations

from importlib import import_module

__all__ = ["skyplot", "final_classes", "map_figure", "hillshade", "signal_figures",
           "scene3d", "rendering_available", "save_figure", "style_gpkg", "write_raster_qml",
           "write_vector_qml", "style_outputs"]

_WHERE = {
    "skyplot": "skyplot", "final_classes": "skyplot",
    "map_figure": "mapfig", "hillshade": "mapfig",
    "signal_figures": "signals",
    "scene3d": "scene3d", "rendering_available": "scene3d",
    "save_figure": "_figure",
    "style_gpkg": "styles", "write_raster_qml": "styles", "write_vector_qml": "styles",
    "style_outputs": "styles",
}


def __getattr__(name):  # lazy: importing gisvis.viz loads neither matplotlib nor pyvista
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module 'gisvis.viz' has no attribute {name!r}")
    return getattr(import_module(f"{__name__}.{mod}"), name)


def __dir__():
    return sorted(list(globals()) + __all__)
