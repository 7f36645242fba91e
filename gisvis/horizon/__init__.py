"""Horizon engine: exact per-station sky masks from a DSM (paper section 2.4).

Public functions live in :mod:`.sweep` (single stations and batches) and
:mod:`.candidates` (dense candidate grids around a position).
"""

from gisvis.horizon.candidates import HorizonGrid, candidate_horizons, horizon_azimuth, horizon_grid
from gisvis.horizon.sweep import (
    EDGE_POLICIES,
    HorizonEngine,
    MODES,
    NORTHS,
    azimuths,
    compute_horizon,
    compute_horizons,
    horizon_arrays,
    load_dsm,
    meridian_convergence,
    observer_z,
)

__all__ = [
    "EDGE_POLICIES",
    "MODES",
    "NORTHS",
    "HorizonEngine",
    "HorizonGrid",
    "candidate_horizons",
    "horizon_azimuth",
    "azimuths",
    "compute_horizon",
    "compute_horizons",
    "horizon_arrays",
    "horizon_grid",
    "load_dsm",
    "meridian_convergence",
    "observer_z",
]
