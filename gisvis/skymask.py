"""Sky masks: the horizon of one station over 360 azimuths, and its exports.

(Skeleton: fields are fixed; methods are filled in by the horizon stage.)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["SkyMask"]


@dataclass
class SkyMask:
    """The horizon of one observer.

    Attributes
    ----------
    az_deg : ndarray, shape (n,)
        Azimuths, degrees clockwise from north (grid or true, see ``params``),
        ``0, step, ..., 360 - step``.
    el_deg : ndarray, shape (n,)
        Horizon elevation, degrees above the horizontal (NaN where unknown).
    dist_m : ndarray, shape (n,)
        Horizontal distance from the observer to the obstruction point.
    x_m, y_m, z_m : ndarray, shape (n,)
        Map coordinates (DSM CRS) and height of the obstruction point.
    edge : ndarray of bool, shape (n,)
        The ray left the DSM or met nodata before ``max_distance_m``.
    observer : tuple of float
        Observer (x, y, z) in the DSM CRS.
    crs : pyproj.CRS
        CRS of all map coordinates.
    params : dict
        Parameters used (step_deg, max_distance_m, mode, ...).
    station_id : str
    """

    az_deg: np.ndarray
    el_deg: np.ndarray
    dist_m: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    z_m: np.ndarray
    edge: np.ndarray
    observer: tuple
    crs: object = None
    params: dict = field(default_factory=dict)
    station_id: str = ""
