"""Single-session jobs, file in -> files out (layer 8).

* :mod:`.position` -- ``run_position``: a phone log -> WLS-all against the method's
  selection, accuracy, map layers (``gisvis position``).
* :mod:`.position_layers` -- the map layers and files of a positioning session.
* :mod:`.shadow` -- ``shadow_match_log``: a phone log + navigation + DSM -> grid shadow
  matching (``gisvis shadow-match``).

A DSM build (:func:`gisvis.dem.build_dem`) and a single sky mask
(:func:`gisvis.horizon.compute_horizon` + :meth:`gisvis.skymask.SkyMask.write`) need no
pipeline of their own: the engine's function already takes the file in, and its tiled DSM
build streams points from the file tile by tile.
"""

from gisvis._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "run_position": "position", "run_position_table": "position", "PositionResult": "position",
    "write_position_outputs": "position_layers", "position_layers": "position_layers",
    "shadow_match_log": "shadow",
}, submodules=("position", "position_layers", "shadow"))
