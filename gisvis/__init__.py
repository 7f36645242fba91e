"""gisvis: smartphone GNSS satellite visibility from 3D surface models.

A point cloud becomes a TIN and a 0.5 m DSM, the DSM gives every phone position a sky mask,
the paper's method classifies the satellites a phone tracks and compares a WLS fix with the
chosen ones against one with all of them.  The package is built in layers; each imports only
the layers below it (``lint-imports`` checks this in CI, contracts in ``pyproject.toml``):

==  ===============  ==================================================================
 #  layer            packages and modules
==  ===============  ==================================================================
 1  core             :mod:`~gisvis.errors`, :mod:`~gisvis.grid`, :mod:`~gisvis.geo`,
                     :mod:`~gisvis.provenance`, ``_validate``, ``_lazy``
 2  io               :mod:`gisvis.io`
 3  data models      :mod:`~gisvis.pointcloud`, :mod:`~gisvis.skymask`, :mod:`~gisvis.sample`
 4  engines          :mod:`~gisvis.dem`, :mod:`~gisvis.horizon`, :mod:`~gisvis.gnss`
 5  the method       :mod:`gisvis.method`
 6  alternatives     :mod:`gisvis.shadow`
 7  simulation       :mod:`gisvis.simulate`
 8  pipelines        :mod:`gisvis.pipelines`
 9  batch            :mod:`gisvis.batch`
10  review           :mod:`~gisvis.viz`, :mod:`~gisvis.report`
11  faces            ``gisvis.cli``, :mod:`~gisvis.demo`, :mod:`~gisvis.make_sample`
==  ===============  ==================================================================

``import gisvis`` imports nothing of these: each is loaded on first use
(``gisvis.horizon``), so the import stays cheap and has no side effects.
"""

from importlib import import_module as _import_module

__version__ = "0.1.0"

_SUBPACKAGES = ("errors", "grid", "geo", "provenance", "io", "pointcloud", "skymask", "sample",
                "dem", "horizon", "gnss", "method", "shadow", "simulate", "pipelines", "batch",
                "viz", "report", "demo", "make_sample")
__all__ = ["__version__", *_SUBPACKAGES]


def __getattr__(name):
    if name in _SUBPACKAGES:
        return _import_module(f"gisvis.{name}")
    raise AttributeError(f"module 'gisvis' has no attribute {name!r}")
