"""gisvis: smartphone GNSS satellite visibility from 3D surface models.

The pipeline follows the paper's stages: a point cloud becomes a TIN and a 0.5 m
DSM (:mod:`gisvis.dem`), the DSM gives per-station horizons and sky masks
(:mod:`gisvis.horizon`).  Heavy submodules are imported lazily, so
``import gisvis`` stays cheap and has no side effects.
"""

from importlib import import_module as _import_module

__version__ = "0.1.0"

_SUBPACKAGES = ("errors", "grid", "provenance", "io", "pointcloud", "skymask", "sample", "dem",
                "horizon", "gnss", "method", "shadow", "simulate", "pipelines", "batch", "viz",
                "report")
__all__ = ["__version__", *_SUBPACKAGES]


def __getattr__(name):
    if name in _SUBPACKAGES:
        return _import_module(f"gisvis.{name}")
    raise AttributeError(f"module 'gisvis' has no attribute {name!r}")
