"""Plain-numpy brute-force horizons: the independent truth for the kernels.

Slow on purpose and written differently from :mod:`._kernels`:

* ray mode: the closed box of every cell is intersected with the ray by the
  slab method (cells touching the ray at a corner or along an edge count);
* sector mode: every cell square is intersected with the sector's wedge by
  shapely, and the nearest/farthest point of the intersection is measured.

Geometry and conventions are those documented in :mod:`gisvis.horizon.sweep`.
"""

from __future__ import annotations

import math

import numpy as np

CORNER_EPS = 1e-8
MIN_DIST_M = 1e-9


def _best_distance(h, z0, d_in, d_out, a):
    """Vectorised: distance of the best point of each cell top, and tan(el)."""
    h = np.asarray(h, float)
    d_in = np.asarray(d_in, float)
    d_out = np.asarray(d_out, float)
    dh = h - z0
    d = np.where(dh >= 0, d_in, d_out)
    if a > 0:
        with np.errstate(invalid="ignore"):
            ds = np.sqrt(np.where(dh < 0, -dh / a, 0.0))
        d = np.where((dh < 0) & (ds < d_out), np.maximum(ds, d_in), d)
    d = np.maximum(d, MIN_DIST_M)
    return d, (dh - a * d * d) / d


def ray_horizon(dsm, grid, x, y, z0, az_deg, max_distance_m, *, curvature=False,
                refraction_coeff=0.13):
    """Brute-force ray-mode horizon of one ray.

    The closed box of *every* cell is intersected with the ray by the slab
    method; cells touched only at ``t = 0`` contain the observer and are
    skipped.  A cell counts if the ray touches it before ``max_distance_m``
    (half-open: touched only within 1e-8 cells of it does not count); the
    DSM's edge is no limit for its own cells, so the side cell of a corner
    through which the ray leaves the DSM counts at that corner.

    Parameters
    ----------
    dsm : ndarray, shape (M, N)
        Heights, NaN = nodata.
    grid : gisvis.grid.Grid
    x, y, z0 : float
        Observer (map units, absolute height).
    az_deg : float
        Grid azimuth of the ray, degrees clockwise from grid north.
    max_distance_m : float

    Returns
    -------
    dict
        ``el_deg`` (-90 if no cell), ``dist_m``, ``z_m``, ``edge``.
    """
    nrow, ncol = dsm.shape
    res = grid.res
    a = (1 - refraction_coeff) / (2 * 6371000.0) if curvature else 0.0
    u0 = (x - grid.x0) / res
    v0 = (grid.y_top - y) / res
    th = math.radians(az_deg)
    de, dn = math.sin(th), math.cos(th)
    de = 0.0 if abs(de) < 1e-15 else de
    dn = 0.0 if abs(dn) < 1e-15 else dn
    du, dv = de, -dn
    t_max = max_distance_m / res

    def slab(p0, dp, lo, hi):
        if dp == 0:
            inside = (lo <= p0) & (p0 <= hi)
            return np.where(inside, -np.inf, np.inf), np.where(inside, np.inf, -np.inf)
        ta, tb = (lo - p0) / dp, (hi - p0) / dp
        return np.minimum(ta, tb), np.maximum(ta, tb)

    # The DSM as a whole: where the ray leaves it.
    _, lx = slab(u0, du, 0.0, ncol)
    _, ly = slab(v0, dv, 0.0, nrow)
    t_leave = float(min(lx, ly))
    edge = t_leave < t_max
    t_end = min(t_max, t_leave)
    rows, cols = np.mgrid[0:nrow, 0:ncol]
    rows, cols = rows.ravel(), cols.ravel()
    ax, bx = slab(u0, du, cols.astype(float), cols + 1.0)
    ay, by = slab(v0, dv, rows.astype(float), rows + 1.0)
    t_in = np.maximum(np.maximum(ax, ay), 0.0)
    t_out = np.minimum(np.minimum(bx, by), t_end)
    # Closed cells: a cell touched only at a corner counts, also where the
    # ray leaves the DSM through that corner (t_in == t_leave).  The range
    # is half-open: touched only within CORNER_EPS of t_max is out.
    hit = (t_in <= t_out + CORNER_EPS) & (t_in < t_max - CORNER_EPS) & (t_in > CORNER_EPS)
    if not hit.any():
        return dict(el_deg=-90.0, dist_m=np.nan, z_m=np.nan, edge=edge)
    order = np.argsort(t_in[hit], kind="stable")
    idx = np.flatnonzero(hit)[order]
    h = dsm[rows[idx], cols[idx]]
    nan = np.isnan(h)
    edge = edge or bool(nan.any())
    if nan.all():
        return dict(el_deg=-90.0, dist_m=np.nan, z_m=np.nan, edge=edge)
    ti, to = t_in[idx][~nan], np.maximum(t_out[idx][~nan], t_in[idx][~nan])
    d, tan = _best_distance(h[~nan], z0, ti * res, to * res, a)
    k = int(np.argmax(tan))
    return dict(el_deg=math.degrees(math.atan(tan[k])), dist_m=float(d[k]),
                z_m=float(h[~nan][k]), edge=edge)


def ray_mask(dsm, grid, x, y, z0, az_deg, max_distance_m, **kw):
    """:func:`ray_horizon` over many azimuths; returns dict of arrays."""
    out = [ray_horizon(dsm, grid, x, y, z0, a, max_distance_m, **kw) for a in np.ravel(az_deg)]
    return {k: np.array([o[k] for o in out]) for k in out[0]}


def sector_horizon(dsm, grid, x, y, z0, az_deg, step_deg, max_distance_m, *, curvature=False,
                   refraction_coeff=0.13):
    """Brute-force sector-mode horizon over ``[az - step/2, az + step/2]`` (shapely).

    Every cell square (except the observer's) is intersected with the wedge;
    its best point is the intersection's nearest point to the observer (cell
    top above the eye) or its farthest point within range (below the eye).

    Returns
    -------
    dict
        ``el_deg`` (-90 if no cell) and ``dist_m``.
    """
    import shapely

    nrow, ncol = dsm.shape
    res = grid.res
    rad = float(max_distance_m)
    a = (1 - refraction_coeff) / (2 * 6371000.0) if curvature else 0.0
    u0 = (x - grid.x0) / res
    v0 = (grid.y_top - y) / res
    a1 = math.radians(az_deg - step_deg / 2)
    a2 = math.radians(az_deg + step_deg / 2)
    far = 2.0 * rad / math.cos(math.radians(step_deg / 2))
    n_arc = max(2, int(math.ceil(step_deg)) + 1)
    arc = np.linspace(a1, a2, n_arc)
    wedge = shapely.Polygon([(0.0, 0.0)] + [(far * math.sin(t), far * math.cos(t)) for t in arc])
    rows, cols = np.mgrid[0:nrow, 0:ncol]
    rows, cols = rows.ravel(), cols.ravel()
    boxes = shapely.box((cols - u0) * res, (v0 - rows - 1) * res,
                        (cols + 1 - u0) * res, (v0 - rows) * res)
    origin = shapely.Point(0.0, 0.0)
    keep = shapely.distance(origin, boxes) > CORNER_EPS * res  # not containing the observer
    boxes, rows, cols = boxes[keep], rows[keep], cols[keep]
    inter = shapely.intersection(boxes, wedge)
    ok = ~shapely.is_empty(inter)
    dmin = np.full(len(boxes), np.inf)
    dmin[ok] = shapely.distance(origin, inter[ok])
    ok &= dmin < rad
    if not ok.any():
        return dict(el_deg=-90.0, dist_m=np.nan)
    idx = np.flatnonzero(ok)
    coords, owner = shapely.get_coordinates(inter[idx], return_index=True)
    vd = np.hypot(coords[:, 0], coords[:, 1])
    dmax = np.zeros(len(idx))
    np.maximum.at(dmax, owner, vd)
    h = dsm[rows[idx], cols[idx]]
    good = ~np.isnan(h)
    if not good.any():
        return dict(el_deg=-90.0, dist_m=np.nan)
    d, tan = _best_distance(h[good], z0, dmin[idx][good], np.minimum(dmax[good], rad), a)
    k = int(np.argmax(tan))
    return dict(el_deg=math.degrees(math.atan(tan[k])), dist_m=float(d[k]))
