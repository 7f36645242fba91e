"""GNSS stage of gisvis: measurements, satellite states, geometry.

Submodules load on first use, so ``import gisvis.gnss`` stays cheap:

* :mod:`gisvis.gnss.android` -- ``read_android``: Android GnssLogger raw logs
  (``Raw``/``Fix``/``Status`` records) -> per-signal pseudorange table.
* :mod:`gisvis.gnss.rinex_obs` -- ``read_rinex_obs``: RINEX 3 observation files
  -> the same table schema.
* :mod:`gisvis.gnss.signals` -- constellation / signal naming tables and
  ``normalize_sv``: the one satellite-naming convention ("G10", "R7", "J193").
* :mod:`gisvis.gnss.constants` -- c, Earth rotation rates, GM (one definition each).
* :mod:`gisvis.gnss.observables` -- ``compute_observables``: log + nav/SP3 ->
  table with satellite states, clock, iono/tropo, el/az (``write_observables``).
* :mod:`gisvis.gnss.predict` -- ``predict_visibility``: el/az vs a sky mask.
"""

from importlib import import_module as _import_module

_LAZY_FUNCS = {
    "read_android": "gisvis.gnss.android",
    "AndroidLog": "gisvis.gnss.android",
    "read_rinex_obs": "gisvis.gnss.rinex_obs",
    "read_nav": "gisvis.gnss.nav",
    "add_sv_states": "gisvis.gnss.geometry",
    "add_el_az": "gisvis.gnss.geometry",
    "compute_observables": "gisvis.gnss.observables",
    "write_observables": "gisvis.gnss.observables",
    "read_observables": "gisvis.gnss.observables",
    "Observables": "gisvis.gnss.observables",
    "predict_visibility": "gisvis.gnss.predict",
    "normalize_sv": "gisvis.gnss.signals",
}
_SUBMODULES = {
    "android", "rinex_obs", "signals", "nav", "sp3", "orbits", "geometry", "timesys",
    "observables", "predict", "constants",
}


def __getattr__(name):
    if name in _LAZY_FUNCS:
        return getattr(_import_module(_LAZY_FUNCS[name]), name)
    if name in _SUBMODULES:
        return _import_module(f"gisvis.gnss.{name}")
    raise AttributeError(f"module 'gisvis.gnss' has no attribute {name!r}")
