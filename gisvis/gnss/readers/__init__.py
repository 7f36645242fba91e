"""GNSS file readers (layer 4): each format into a tidy table, nothing computed from it.

* :mod:`.android` -- Android GnssLogger raw logs (v1.4 to v3) -> per-signal pseudoranges.
* :mod:`.rinex_obs` -- RINEX 3 observation files -> the same table.
* :mod:`.nav` -- RINEX 2 / 3 broadcast navigation files.
* :mod:`.gsdc` -- Google Smartphone Decimeter Challenge ``device_gnss.csv`` / ``*_derived.csv``
  (with Google's satellite states).
* :mod:`.sp3` -- SP3 precise orbits and RINEX clock files (interpolating them into
  satellite states is :mod:`gisvis.gnss.precise`).
* :mod:`.text` -- plain or gzip text input, recognised by content, for all of them.
"""

from gisvis._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "read_android": "android", "AndroidLog": "android",
    "read_rinex_obs": "rinex_obs",
    "read_nav": "nav", "NavData": "nav",
    "read_sp3": "sp3", "read_clk": "sp3", "SP3Data": "sp3", "ClkData": "sp3",
    "read_gsdc": "gsdc", "GsdcLog": "gsdc",
}, submodules=("android", "rinex_obs", "nav", "sp3", "text", "gsdc"))
