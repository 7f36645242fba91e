"""Signal propagation on a DSM: line of sight, wall reflections, C/N0 and noise models.

* **Line of sight** (:func:`trace_paths`): exact cell traversal from the
  observer towards each satellite (see :mod:`gisvis.simulate._kernels`);
  blocked if any crossed cell top is above the ray; beyond the DSM = open.
  The observer's own cell is skipped (the phone stands on it).
* **Walls** (:func:`wall_facets`): every shared edge of two 4-neighbour cells
  whose tops differ by more than ``min_step_m`` (2 m) is a vertical facet
  from the lower to the higher top, facing the lower cell.
* **Reflections**: image method over the facets within ``max_dist_m``
  (80 m) of the receiver; for a satellite at elevation ``el`` and a wall of
  normal azimuth ``az_n`` at distance ``d`` the extra path is
  ``2 d cos(el) cos(az - az_n)``.  The shortest valid path is kept.
* **C/N0** (:func:`cn0_los_dbhz`): ``base + slope * sin(el)`` dB-Hz for a
  direct signal; a reflected one loses a per-pass attenuation.
* **Noise** (:func:`ar1`): first-order Gauss-Markov sequences along time.
* **Pseudorange sigma** (:func:`pr_sigma_m`): ``k * 10**(-cn0 / 20)``.
"""

from __future__ import annotations

import math

import numpy as np

from gisvis.errors import ParameterError
from gisvis.grid import Grid
from gisvis.simulate import _kernels as K

__all__ = [
    "wall_facets",
    "facets_near",
    "wall_distance_m",
    "direction_vectors",
    "trace_paths",
    "cn0_los_dbhz",
    "pr_sigma_m",
    "ar1",
]


def wall_facets(dsm: np.ndarray, grid: Grid, *, min_step_m: float = 2.0) -> np.ndarray:
    """Vertical wall facets of a DSM (cell edges with a height jump).

    Parameters
    ----------
    dsm : ndarray, shape (M, N)
        Heights, NaN = nodata (edges next to nodata are not walls).
    grid : Grid
    min_step_m : float, default 2.0

    Returns
    -------
    ndarray, shape (F, 7)
        Columns of :mod:`gisvis.simulate._kernels` (``axis, c, a0, a1, sign,
        z_low, z_high``) in map coordinates.
    """
    if not min_step_m > 0:
        raise ParameterError(f"min_step_m must be > 0, got {min_step_m}")
    z = np.asarray(dsm, dtype=np.float64)
    res, x0, yt = grid.res, grid.x0, grid.y_top
    out = []
    with np.errstate(invalid="ignore"):
        # East-west neighbours: wall on the vertical line x = x0 + (c + 1) res.
        d = z[:, 1:] - z[:, :-1]
        r, c = np.nonzero(np.abs(d) > min_step_m)
        if len(r):
            lo = np.minimum(z[r, c], z[r, c + 1])
            hi = np.maximum(z[r, c], z[r, c + 1])
            sign = np.where(d[r, c] < 0, 1.0, -1.0)  # right cell lower -> faces +x
            out.append(np.column_stack([np.zeros(len(r)), x0 + (c + 1) * res, yt - (r + 1) * res,
                                        yt - r * res, sign, lo, hi]))
        # North-south neighbours: wall on the horizontal line y = y_top - (r + 1) res.
        d = z[1:, :] - z[:-1, :]  # south minus north
        r, c = np.nonzero(np.abs(d) > min_step_m)
        if len(r):
            lo = np.minimum(z[r, c], z[r + 1, c])
            hi = np.maximum(z[r, c], z[r + 1, c])
            sign = np.where(d[r, c] < 0, -1.0, 1.0)  # south cell lower -> faces -y (south)
            out.append(np.column_stack([np.ones(len(r)), yt - (r + 1) * res, x0 + c * res,
                                        x0 + (c + 1) * res, sign, lo, hi]))
    if not out:
        return np.zeros((0, K.N_FACET))
    return np.ascontiguousarray(np.vstack(out))


def _facet_xy(facets):
    """Facet end points (x_a, y_a, x_b, y_b)."""
    ax = facets[:, K.F_AXIS] < 0.5
    xa = np.where(ax, facets[:, K.F_C], facets[:, K.F_A0])
    xb = np.where(ax, facets[:, K.F_C], facets[:, K.F_A1])
    ya = np.where(ax, facets[:, K.F_A0], facets[:, K.F_C])
    yb = np.where(ax, facets[:, K.F_A1], facets[:, K.F_C])
    return xa, ya, xb, yb


def wall_distance_m(facets: np.ndarray, x, y) -> np.ndarray:
    """Horizontal distance from points to the nearest facet (inf without facets)."""
    x = np.atleast_1d(np.asarray(x, float))
    y = np.atleast_1d(np.asarray(y, float))
    if len(facets) == 0:
        return np.full(x.shape, np.inf)
    xa, ya, xb, yb = _facet_xy(facets)
    out = np.empty(x.shape)
    for i in range(len(x)):
        # Axis-aligned segments: clamp the point onto each one.
        cx = np.clip(x[i], np.minimum(xa, xb), np.maximum(xa, xb))
        cy = np.clip(y[i], np.minimum(ya, yb), np.maximum(ya, yb))
        out[i] = np.sqrt(((cx - x[i]) ** 2 + (cy - y[i]) ** 2).min())
    return out


def facets_near(facets: np.ndarray, x, y, radius_m: float) -> np.ndarray:
    """Facets within ``radius_m`` of any of the points ``(x, y)``."""
    if len(facets) == 0:
        return facets
    x = np.atleast_1d(np.asarray(x, float))
    y = np.atleast_1d(np.asarray(y, float))
    xa, ya, xb, yb = _facet_xy(facets)
    keep = np.zeros(len(facets), bool)
    # A track repeats points: test each distinct metre-rounded point once (radius + 1 m).
    pts = np.unique(np.round(np.column_stack([x, y])), axis=0)
    radius_m = radius_m + 1.0
    for xi, yi in pts:
        cx = np.clip(xi, np.minimum(xa, xb), np.maximum(xa, xb))
        cy = np.clip(yi, np.minimum(ya, yb), np.maximum(ya, yb))
        keep |= (cx - xi) ** 2 + (cy - yi) ** 2 <= radius_m**2
    return np.ascontiguousarray(facets[keep])


def direction_vectors(el_deg, az_grid_deg):
    """Unit vectors (east = +x, north = +y, up) from elevation and grid azimuth."""
    el = np.radians(np.asarray(el_deg, float))
    az = np.radians(np.asarray(az_grid_deg, float))
    return np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)


def trace_paths(dsm: np.ndarray, grid: Grid, x, y, z, el_deg, az_grid_deg, *, facets=None,
                reflections: bool = True, max_dist_m: float = 80.0) -> dict:
    """Direct visibility and single wall reflections of satellites seen from points.

    Parameters
    ----------
    dsm : ndarray, shape (M, N)
    grid : Grid
    x, y, z : array_like, shape (n,)
        Observer (antenna) positions, DSM CRS and height.
    el_deg, az_grid_deg : array_like, shape (n,)
        Satellite elevation and azimuth from grid north.
    facets : ndarray, shape (F, 7), optional
        From :func:`wall_facets`; computed when None.
    reflections : bool, default True
        Search reflections for the rows that are not in line of sight.
    max_dist_m : float, default 80
        Largest receiver-to-wall distance of a reflection.

    Returns
    -------
    dict of ndarray
        ``los`` (bool), ``extra_m`` (reflected extra path, NaN: none),
        ``refl_x``, ``refl_y``, ``refl_z`` (reflection point), ``facet``
        (int, -1: none).  Reflections are searched for every row (a LOS row
        with a reflection has multipath).
    """
    dsm = np.ascontiguousarray(dsm, dtype=np.float64)
    x, y, z, el, azg = (np.ascontiguousarray(np.broadcast_to(np.asarray(v, float), np.shape(el_deg)))
                        for v in (x, y, z, el_deg, az_grid_deg))
    ux, uy, uz = (np.ascontiguousarray(v) for v in direction_vectors(el, azg))
    zmax = float(np.nanmax(dsm)) if np.isfinite(dsm).any() else -math.inf
    los = K.los_batch(dsm, grid.x0, grid.y_top, grid.res, x, y, z, ux, uy, uz, zmax)
    n = len(x)
    out = {"los": los, "extra_m": np.full(n, np.nan), "refl_x": np.full(n, np.nan),
           "refl_y": np.full(n, np.nan), "refl_z": np.full(n, np.nan), "facet": np.full(n, -1)}
    if reflections and n:
        if facets is None:
            facets = facets_near(wall_facets(dsm, grid), x, y, max_dist_m)
        if len(facets):
            ex, refl, fi = K.reflect_batch(dsm, grid.x0, grid.y_top, grid.res,
                                           np.ascontiguousarray(facets, dtype=np.float64),
                                           x, y, z, ux, uy, uz, float(max_dist_m), zmax)
            out.update(extra_m=ex, refl_x=refl[:, 0], refl_y=refl[:, 1], refl_z=refl[:, 2], facet=fi)
    return out


def cn0_los_dbhz(el_deg, *, base_dbhz: float = 28.0, slope_dbhz: float = 20.0) -> np.ndarray:
    """Mean C/N0 of a direct signal: ``base + slope * sin(el)``."""
    return base_dbhz + slope_dbhz * np.sin(np.radians(np.clip(np.asarray(el_deg, float), 0.0, 90.0)))


def pr_sigma_m(cn0_dbhz, *, sigma_at_30_m: float = 3.0) -> np.ndarray:
    """Code noise sigma ``k * 10**(-cn0/20)`` with ``k`` such that 30 dB-Hz gives ``sigma_at_30_m``."""
    return sigma_at_30_m * 10.0 ** ((30.0 - np.asarray(cn0_dbhz, float)) / 20.0)


def ar1(rng: np.random.Generator, n_steps: int, shape, *, sigma: float, tau_s: float, dt_s: float):
    """First-order Gauss-Markov sequences: shape ``(n_steps, *shape)``, stationary ``sigma``.

    ``x[k+1] = phi x[k] + sqrt(1 - phi**2) sigma w``, ``phi = exp(-dt / tau)``;
    ``tau_s <= 0`` gives white noise.
    """
    shape = tuple(np.atleast_1d(shape).tolist()) if not isinstance(shape, tuple) else shape
    w = rng.standard_normal((n_steps, *shape))
    if sigma == 0:
        return np.zeros_like(w)
    if tau_s <= 0:
        return sigma * w
    phi = math.exp(-dt_s / tau_s)
    q = math.sqrt(1.0 - phi * phi)
    out = np.empty_like(w)
    out[0] = w[0]
    for k in range(1, n_steps):
        out[k] = phi * out[k - 1] + q * w[k]
    return sigma * out
