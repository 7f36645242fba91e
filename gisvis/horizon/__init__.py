"""Horizon engine (layer 4): exact per-station sky masks from a DSM (paper section 2.4).

* :mod:`gisvis.horizon.sweep` -- one station (:func:`compute_horizon`), many stations in
  process (:func:`compute_horizons`, :func:`horizon_arrays`), :class:`HorizonEngine` (a
  DSM prepared once for many calls); ray and sector modes, edge policies, true north.
* :mod:`gisvis.horizon.candidates` -- the horizons of every node of a candidate grid
  around a position (:func:`horizon_grid`, :func:`candidate_horizons`), shared by the
  shadow matcher and the uncertainty-aware masks.

Results are :class:`gisvis.skymask.SkyMask` objects; many-station jobs with executors and
checkpoints are :func:`gisvis.batch.horizon_batch`.  Names load on first use, so
``import gisvis.horizon`` compiles no kernel.
"""

from gisvis._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "HorizonGrid": "candidates", "horizon_grid": "candidates",
    "candidate_horizons": "candidates", "horizon_azimuth": "candidates",
    "HorizonEngine": "sweep", "azimuths": "sweep", "compute_horizon": "sweep",
    "compute_horizons": "sweep", "horizon_arrays": "sweep", "load_dsm": "sweep",
    "observer_z": "sweep",
    "EDGE_POLICIES": "sweep", "MODES": "sweep", "NORTHS": "sweep",
}, submodules=("sweep", "candidates"))
