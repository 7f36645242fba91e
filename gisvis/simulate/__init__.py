"""Simulation (layer 7): a physically grounded urban GNSS simulator (``gisvis simulate``).

A smartphone-like receiver at a truth point (or along a track) on a DSM sees a
synthetic (or real) five-constellation sky: direct signals are tested by exact
ray casting through the DSM cells, blocked signals arrive by specular
reflection off DSM walls (image method) or are lost, and a phone profile adds
C/N0, noise, clock bias/drift and inter-system biases.  The result is written
as an Android GnssLogger v3 log that :func:`gisvis.gnss.readers.android.read_android`
reads back, with the ephemeris (RINEX 3), the truth and per-signal labels.

It uses the engines only (its own DSM ray-casting kernel, the observer height of
:mod:`gisvis.horizon`, orbits and geometry of :mod:`gisvis.gnss`), never the method it is
used to test.  Submodules load on first use:

* :mod:`gisvis.simulate.constellation` -- ``synthetic_nav``, ``write_rinex3_nav``.
* :mod:`gisvis.simulate.propagation` -- LOS / reflection tracing and C/N0, noise models.
* :mod:`gisvis.simulate.phone` -- ``PhoneProfile``, ``get_phone``, ``PHONES``.
* :mod:`gisvis.simulate.logger` -- ``format_gnss_log``, ``read_log``.
* :mod:`gisvis.simulate.fix` -- ``phone_fixes``, ``filter_positions``: the phone's own
  ``Fix`` (filtered all-satellite WLS of the logged measurements).
* :mod:`gisvis.simulate.scenario` -- ``simulate_session``, ``write_session``,
  ``Session``, ``SCENARIOS``, ``scenario_session``.
"""

from gisvis._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "synthetic_nav": "constellation", "write_rinex3_nav": "constellation",
    "PhoneProfile": "phone", "get_phone": "phone", "PHONES": "phone",
    "read_log": "logger", "phone_fixes": "fix", "filter_positions": "fix",
    "simulate_session": "scenario", "write_session": "scenario", "Session": "scenario",
    "SCENARIOS": "scenario", "scenario_session": "scenario", "read_session": "scenario",
}, submodules=("constellation", "propagation", "phone", "logger", "scenario", "fix"))
