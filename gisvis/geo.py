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
