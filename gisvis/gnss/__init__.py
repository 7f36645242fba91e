"""GNSS engine (layer 4): file readers, satellite states, geometry, WLS.

It knows nothing of the paper's method (that is :mod:`gisvis.method`).  Submodules load on
first use, so ``import gisvis.gnss`` stays cheap:

* :mod:`gisvis.gnss.readers` -- GnssLogger logs, RINEX obs / nav, SP3 / CLK.
* :mod:`gisvis.gnss.signals` -- constellation and signal naming (``G10``, ``R7``, ``J193``).
* :mod:`gisvis.gnss.constants`, :mod:`gisvis.gnss.timesys` -- constants, time scales.
* :mod:`gisvis.gnss.orbits` -- broadcast ephemeris selection and satellite states.
* :mod:`gisvis.gnss.precise` -- satellite states from SP3 orbits and RINEX clocks.
* :mod:`gisvis.gnss.geometry` -- transmit time, Sagnac, iono / tropo, el / az.
* :mod:`gisvis.gnss.filters` -- the measurement filters' parameters and defaults, and the
  drop report (rows and epochs each filter removed, per constellation).
* :mod:`gisvis.gnss.observables` -- ``compute_observables``: log + orbits -> the
  measurement table with satellite states, el / az and corrections.
* :mod:`gisvis.gnss.gsdc` -- ``gsdc_observables``: a GSDC ``device_gnss.csv`` with Google's
  satellite states as observables (no navigation file).
* :mod:`gisvis.gnss.wls` -- weighted least squares position, clocks and velocity.
* :mod:`gisvis.gnss.accuracy` -- errors and statistics against a truth point.
"""

from gisvis._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    # the readers through gisvis.gnss.readers' own lazy names (it says which file has each)
    "read_android": "readers", "AndroidLog": "readers", "read_rinex_obs": "readers",
    "read_nav": "readers", "read_sp3": "readers", "read_clk": "readers",
    "sp3_states": "precise", "clk_interp": "precise",
    "add_sv_states": "geometry", "add_el_az": "geometry",
    "compute_observables": "observables", "write_observables": "observables",
    "read_observables": "observables", "Observables": "observables",
    "solve_wls": "wls", "solve_velocity": "wls", "session_mean": "wls",
    "normalize_sv": "signals",
    "read_gsdc": "readers", "gsdc_observables": "gsdc",
}, submodules=("readers", "filters", "gsdc", "signals", "orbits", "geometry", "timesys", "observables",
               "constants", "wls", "accuracy", "precise"))
