"""Helpers of the viz tests."""

import numpy as np

from gisvis.skymask import SkyMask


def make_mask(el_deg, *, observer=(1000.0, 2000.0, 50.0), dist_m=20.0, station_id="S1",
              crs="EPSG:5186"):
    """A mask with obstruction points at ``dist_m`` and heights matching ``el_deg``."""
    el = np.asarray(el_deg, dtype=float)
    n = el.size
    az = np.arange(n) * 360.0 / n
    x0, y0, z0 = observer
    a = np.radians(az)
    x = x0 + dist_m * np.sin(a)
    y = y0 + dist_m * np.cos(a)
    z = z0 + dist_m * np.tan(np.radians(el))
    return SkyMask(az, el, np.full(n, dist_m), x, y, z, np.zeros(n, bool), observer, crs=crs,
                   params={"step_deg": 360.0 / n, "max_distance_m": 100.0},
                   station_id=station_id)
