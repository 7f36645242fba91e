"""Coordinate primitives (layer 1, core): ECEF, geodetic, map CRS, north references.

Every conversion between the Earth-centred frame (WGS 84 ECEF, EPSG:4978), geodetic
coordinates (WGS 84 latitude, longitude and ellipsoidal height, EPSG:4979) and a map CRS,
and every turn between true and grid azimuths, is written here once; the engines, the
method, the simulator and the map layers call these functions.

* **Frames.**  Through pyproj (:func:`transform_xy` between any two CRSs).  The
  transformers are made once per thread and CRS pair (pyproj objects are not shared
  between threads) and reused.
* **Meridian convergence** ``gamma`` at a map point is pyproj's
  ``Proj(crs).get_factors(lon, lat).meridian_convergence`` (degrees), with ``lon, lat``
  in the CRS's own geodetic datum.  The grid azimuth of true north is ``-gamma``, so a
  true azimuth ``T`` is the grid azimuth ``T - gamma`` (:func:`true_to_grid_az`) and a
  grid azimuth ``G`` the true azimuth ``G + gamma`` (:func:`grid_to_true_az`).  In RD
  New at Delft ``gamma`` is about -0.8 deg; it changes by ~1e-3 deg per 100 m east-west
  (measured: -0.8045 and -0.8034 deg 100 m apart).

Numba kernels that need the geodetic latitude inside a compiled loop
(``gisvis.gnss._wls_kernels``) keep their own inlined Bowring formula; it agrees with
:func:`ecef_to_geodetic` to 1e-13 deg near the Earth (``tests/core/test_geo.py``).
"""

from __future__ import annotations

import threading

import numpy as np
from pyproj import CRS

from gisvis.errors import CRSError

__all__ = [
    "WGS84_A_M",
    "WGS84_E2",
    "ecef_to_geodetic",
    "geodetic_to_ecef",
    "ecef_to_crs",
    "crs_to_ecef",
    "transform_xy",
    "meridian_convergence",
    "true_to_grid_az",
    "grid_to_true_az",
    "area_of_use_bounds",
    "check_in_area_of_use",
]

#: WGS 84 semi-major axis (m) and first eccentricity squared (the compiled WLS kernel's
#: inline latitude uses them; pyproj carries its own).
WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3

_ECEF = "EPSG:4978"
_GEODETIC_3D = "EPSG:4979"
_LONLAT = "EPSG:4326"
_CACHE_SIZE = 64

_local = threading.local()


def _cache() -> dict:
    c = getattr(_local, "cache", None)
    if c is None:
        c = _local.cache = {}
    return c


def _cached(parts, make):
    """``make()`` once per thread and ``parts`` (strings, or CRS objects taken by
    identity: hashing a pyproj CRS writes its WKT, slower than the transform itself).
    The entry keeps the objects alive, so while it is cached no other object can have
    their ids: an equal key is the same objects."""
    c = _cache()
    key = tuple([p if isinstance(p, str) else id(p) for p in parts])
    hit = c.get(key)
    if hit is not None:
        return hit[1]
    if len(c) >= _CACHE_SIZE:
        c.pop(next(iter(c)))
    obj = make()
    c[key] = (parts, obj)
    return obj


def _transformer(src, dst):
    """An ``always_xy`` pyproj Transformer from ``src`` to ``dst`` (cached)."""
    from pyproj import Transformer

    return _cached(("tr", src, dst), lambda: Transformer.from_crs(src, dst, always_xy=True))


def _parse(crs):
    """:func:`gisvis.grid.to_crs`; a string's CRS is made once (then cached by identity)."""
    from gisvis.grid import to_crs

    if isinstance(crs, CRS):
        return crs
    if isinstance(crs, str):
        return _cached(("crs", crs), lambda: to_crs(crs))
    return to_crs(crs)


def ecef_to_geodetic(x_m, y_m, z_m):
    """WGS 84 ECEF -> geodetic latitude, longitude and ellipsoidal height.

    Parameters
    ----------
    x_m, y_m, z_m : float or array_like
        ECEF coordinates (EPSG:4978), metres; equal shapes.

    Returns
    -------
    lat_deg, lon_deg, h_m : float or ndarray
        WGS 84 (EPSG:4979); NaN where an input is NaN.
    """
    lon, lat, h = _transformer(_ECEF, _GEODETIC_3D).transform(
        np.asarray(x_m, float), np.asarray(y_m, float), np.asarray(z_m, float))
    return lat, lon, h


def geodetic_to_ecef(lat_deg, lon_deg, h_m):
    """WGS 84 geodetic latitude, longitude and ellipsoidal height -> ECEF.

    Parameters
    ----------
    lat_deg, lon_deg : float or array_like
        Degrees (EPSG:4979).
    h_m : float or array_like
        Ellipsoidal height, metres.

    Returns
    -------
    x_m, y_m, z_m : float or ndarray
        ECEF (EPSG:4978), metres.
    """
    return _transformer(_GEODETIC_3D, _ECEF).transform(
        np.asarray(lon_deg, float), np.asarray(lat_deg, float), np.asarray(h_m, float))


def ecef_to_crs(x_m, y_m, z_m, crs):
    """ECEF -> map coordinates of ``crs`` plus ellipsoidal height.

    Parameters
    ----------
    x_m, y_m, z_m : float or array_like
        ECEF, metres.
    crs : anything :func:`gisvis.grid.to_crs` accepts

    Returns
    -------
    x, y : float or ndarray
        Map coordinates (axis order x/y, i.e. easting/northing or lon/lat).
    h_m : float or ndarray
        WGS 84 ellipsoidal height, metres.
    """
    lat, lon, h = ecef_to_geodetic(x_m, y_m, z_m)
    x, y = _transformer(_LONLAT, _parse(crs)).transform(lon, lat)
    return x, y, h


def crs_to_ecef(x, y, h_m, crs):
    """Map coordinates of ``crs`` and an ellipsoidal height -> ECEF.

    Parameters
    ----------
    x, y : float or array_like
        Map coordinates in ``crs`` (x/y axis order).
    h_m : float or array_like
        WGS 84 ellipsoidal height, metres.
    crs : anything :func:`gisvis.grid.to_crs` accepts

    Returns
    -------
    x_m, y_m, z_m : float or ndarray
        ECEF, metres.
    """
    lon, lat = _transformer(_parse(crs), _LONLAT).transform(np.asarray(x, float),
                                                          np.asarray(y, float))
    return geodetic_to_ecef(lat, lon, h_m)


def transform_xy(x, y, src_crs, dst_crs):
    """Map coordinates from one CRS to another (always x/y order: easting/northing, lon/lat).

    Parameters
    ----------
    x, y : float or array_like
        Coordinates in ``src_crs``.
    src_crs, dst_crs : anything :func:`gisvis.grid.to_crs` accepts
        E.g. ``"EPSG:4326"`` (then ``x, y`` are lon, lat) or a projected CRS.

    Returns
    -------
    x, y : float or ndarray
        In ``dst_crs``; pyproj's transform, with the transformer made once per thread and
        CRS pair (building one costs ~5 ms).
    """
    return _transformer(_parse(src_crs), _parse(dst_crs)).transform(x, y)


def area_of_use_bounds(crs, margin: float = 0.5, min_margin_deg: float = 1.0):
    """The CRS's area of use as WGS 84 ``(west, south, east, north)`` degrees, widened.

    Parameters
    ----------
    crs : anything :func:`gisvis.grid.to_crs` accepts
    margin : float, default 0.5
        Share of the area's width and height added on each side (a map CRS is
        usable somewhat beyond its nominal area) ...
    min_margin_deg : float, default 1
        ... and at least this many degrees.  A geographic CRS keeps the exact
        limits of latitude (±90) and longitude (-180..360).

    Returns
    -------
    (west, south, east, north) or None
        None when the CRS declares no area of use, or one across the antimeridian.
    """
    c = _parse(crs)
    if c.is_geographic:
        return (-180.0, -90.0, 360.0, 90.0)
    aou = c.area_of_use
    if aou is None or aou.west > aou.east:
        return None
    dx = max(min_margin_deg, (aou.east - aou.west) * margin)
    dy = max(min_margin_deg, (aou.north - aou.south) * margin)
    return (aou.west - dx, max(-90.0, aou.south - dy), aou.east + dx, min(90.0, aou.north + dy))


def _axis_names(c):
    return ("lon", "lat") if c.is_geographic else ("easting", "northing")


def check_in_area_of_use(x, y, crs, *, what: str = "point", margin: float = 0.5):
    """Fail when a point given in ``crs`` lies outside that CRS's area of use.

    Catches coordinates given in the wrong order (``LAT,LON`` for a geographic CRS,
    northing/easting) or in the wrong CRS before any work is done on them.  A
    projected point is taken to WGS 84 and compared with the area of use there
    (:func:`area_of_use_bounds`, widened by ``margin``).

    Parameters
    ----------
    x, y : float
        The point, in the CRS's x/y order (always_xy: lon, lat for a geographic CRS;
        easting, northing for a projected one).
    crs : anything :func:`gisvis.grid.to_crs` accepts
    what : str, default "point"
        Names the point in the message (``"truth (--truth)"``).
    margin : float, default 0.5
        See :func:`area_of_use_bounds`.

    Returns
    -------
    (float, float)
        ``(x, y)`` as floats.

    Raises
    ------
    CoverageError
        A non-finite coordinate, or the point outside the area of use; the message
        names the axis order the CRS expects and says whether the swapped point
        ``(y, x)`` would be inside.
    """
    from gisvis.errors import CoverageError

    c = _parse(crs)
    try:
        xf, yf = float(x), float(y)
    except (TypeError, ValueError):
        raise CoverageError(f"{what}: coordinates must be numbers, got {x!r}, {y!r}") from None
    ax, ay = _axis_names(c)
    if not (np.isfinite(xf) and np.isfinite(yf)):
        raise CoverageError(f"{what} ({xf}, {yf}) is not a finite point")
    b = area_of_use_bounds(c, margin)
    if b is None:
        return xf, yf
    to_ll = None if c.is_geographic else _transformer(c, _parse(_LONLAT))

    def inside(u, v):
        if to_ll is not None:
            try:
                u, v = to_ll.transform(u, v, errcheck=True)
            except Exception:  # pyproj ProjError: the point is outside the projection's domain
                return False
        return bool(np.isfinite(u) and np.isfinite(v) and b[0] <= u <= b[2] and b[1] <= v <= b[3])

    if inside(xf, yf):
        return xf, yf
    name = c.to_string() if c.to_epsg() is None else f"EPSG:{c.to_epsg()}"
    swapped = inside(yf, xf)
    area = f"lon {b[0]:g}..{b[2]:g}, lat {b[1]:g}..{b[3]:g}" + ("" if c.is_geographic else " (widened)")
    raise CoverageError(
        f"{what} X,Y = {xf:g},{yf:g} lies outside the area of use of {name} ({c.name}: {area}); "
        f"this CRS expects X,Y = {ax},{ay}"
        + (f"; swapped, {yf:g},{xf:g} is inside: were the coordinates given as {ay},{ax}?"
           if swapped else f" (swapped, {yf:g},{xf:g} is outside too: is it the right CRS?)"))


def meridian_convergence(crs, x, y) -> np.ndarray:
    """Meridian convergence (degrees) at map points of a projected CRS.

    Parameters
    ----------
    crs : anything :func:`gisvis.grid.to_crs` accepts
        A projected CRS.
    x, y : float or array_like
        Map coordinates in ``crs``.

    Returns
    -------
    ndarray of float, shape (n,)
        ``gamma``: pyproj's ``get_factors(...).meridian_convergence`` at each point.  The
        grid azimuth of true north is ``-gamma``.

    Raises
    ------
    CRSError
        ``crs`` is missing, unparsable or geographic.
    """
    crs = _parse(crs)
    tr, proj = _cached(("conv", crs), lambda: _convergence_objects(crs))
    lon, lat = tr.transform(np.atleast_1d(np.asarray(x, float)),
                            np.atleast_1d(np.asarray(y, float)))
    return np.atleast_1d(np.asarray(proj.get_factors(lon, lat).meridian_convergence, float))


def _convergence_objects(crs):
    """``(Transformer to the CRS's own geodetic CRS, Proj)`` of a projected CRS."""
    import pyproj

    if crs.is_geographic:  # checked once per CRS, not per call
        raise CRSError("horizons need a projected CRS (metres), got a geographic one")
    return (pyproj.Transformer.from_crs(crs, crs.geodetic_crs, always_xy=True),
            pyproj.Proj(crs))


def true_to_grid_az(az_deg, crs, x, y) -> np.ndarray:
    """True azimuths -> grid azimuths at map point ``(x, y)``: ``az - gamma``.

    Parameters
    ----------
    az_deg : float or array_like
        Azimuths clockwise from true north, degrees.
    crs : projected CRS
    x, y : float
        The point where the convergence ``gamma`` is taken (one point: it changes
        by ~1e-3 deg per 100 m east-west).

    Returns
    -------
    ndarray of float
        Same shape as ``az_deg``; not wrapped into [0, 360).
    """
    return np.asarray(az_deg, np.float64) - float(meridian_convergence(crs, [x], [y])[0])


def grid_to_true_az(az_deg, crs, x, y) -> np.ndarray:
    """Grid azimuths -> true azimuths at map point ``(x, y)``: ``az + gamma``.

    The inverse of :func:`true_to_grid_az`; parameters as there.
    """
    return np.asarray(az_deg, np.float64) + float(meridian_convergence(crs, [x], [y])[0])
