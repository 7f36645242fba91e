"""GNSS stage of gisvis: measurements, satellite states, geometry.

Submodules load on first use, so ``import gisvis.gnss`` stays cheap:

* :mod:`gisvis.gnss.android` -- ``read_android``: Android GnssLogger raw logs
  (``Raw``/``Fix``/``Status`` records) -> per-signal pseudorange table.
* :mod:`gisvis.gnss.rinex_obs` -- ``read_rinex_obs``: RINEX 3 observation files
  -> the same table schema.
* :mod:`gisvis.gnss.signals` -- constellation / signal naming tables.
"""

from importlib import import_module as _import_module

_LAZY_FUNCS = {
    "read_android": "gisvis.gnss.android",
    "AndroidLog": "gisvis.gnss.android",
    "read_rinex_obs": "gisvis.gnss.rinex_obs",
}
_SUBMODULES = {
    "android", "rinex_obs", "signals", "nav", "sp3", "orbits", "geometry", "timesys",
}


def __getattr__(name):
    if name in _LAZY_FUNCS:
        return getattr(_import_module(_LAZY_FUNCS[name]), name)
    if name in _SUBMODULES:
        return _import_module(f"gisvis.gnss.{name}")
    raise AttributeError(f"module 'gisvis.gnss' has no attribute {name!r}")
