"""Single-session jobs, file in -> files out (layer 8).

* :mod:`.position` -- ``run_position``: a phone log -> WLS-all against the method's
  selection, accuracy, map layers (``gisvis position``).
* :mod:`.position_layers` -- the map layers and files of a positioning session.
"""

from gisvis._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "run_position": "position", "run_position_table": "position", "PositionResult": "position",
    "write_position_outputs": "position_layers", "position_layers": "position_layers",
}, submodules=("position", "position_layers"))
