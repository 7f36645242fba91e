"""Compact sky masks: one row per station, the form batch outputs take by default (layer 3).

A full sky mask written as GeoPackage layers costs about 84 KB a station (five
layers, 360 barrier points, the parameters on every row).  A *compact* mask
is one feature per station:

* the **footprint** polygon (:meth:`SkyMask.footprint`, the visible range
  around the station), simplified by Douglas-Peucker within
  ``footprint_tolerance_m`` (two DSM cells: the obstruction points are
  cell-quantised anyway, and collinear points along a wall go; within 1 m on
  a 0.5 m DSM, a line width at the scale of a 300 m footprint).  The ring of a
  ray-mode mask whose obstruction points are all known is star-shaped around
  the observer; eight anchor vertices 45 degrees apart are always kept, so the
  simplified ring stays star-shaped, hence valid, without a validity test.
  Other masks (sector mode, unknown points) take the exact
  :meth:`SkyMask.footprint` simplified with topology preserved (of a ring that
  falls apart into several pieces, the largest);
* the attributes ``station_id, obs_x_m, obs_y_m, obs_z_m, obs_h_m, z_given,
  conv_deg, svf, obstr_share``: the observer, its height above the DSM,
  whether z was given, the meridian convergence, the sky view factor
  (:meth:`SkyMask.sky_view_factor`) and the **obstruction share** (the share of
  the azimuth circle, weighted as the sky view factor, whose horizon rises
  above the eye, ``el_deg > 0``);
* the **profile**: in GeoPackage one BLOB ``profile`` in the *profile
  encoding* below; in GeoParquet the same values as list columns ``el_deg``
  (float32), ``dist_code`` (uint16) with ``dist_scale_m`` (float32) and
  ``edge`` (bool).

The run parameters, the azimuths and the CRS are stored once, in the file's
metadata (:func:`format_record`): the GeoPackage provenance record's
``skymask_format`` member (``gpkg_metadata``), the GeoParquet key-value
metadata key :data:`FORMAT_KEY`.

Profile encoding (version 1), little-endian, for ``n`` azimuths::

    offset  size  content
    0       4     magic b"GSM1"
    4       4     uint32 n
    8       4     float32 s, the distance step in metres
    12      4 n   float32 el_deg (NaN kept)
    12+4n   2 n   uint16 distance codes: dist_m = code * s, 65535 = NaN
    12+6n   ceil(n/8)  edge flags, numpy.packbits(..., bitorder="little")

``s`` is the station's largest known distance / 65534 (1 when none), so
distances keep ``s / 2`` (2.3 mm at 300 m).  :func:`decode_profile` returns
exactly the values encoded; 2,217 bytes for 360 azimuths.

A compact mask read back (:func:`mask_from_row`) is a :class:`SkyMask` with
the exact observer, CRS, station id and parameters, ``el_deg`` as float32,
``dist_m`` as encoded, ``edge`` exact, and the obstruction points derived
from them: ``x_m, y_m`` on the ray (grid azimuth ``az - conv_deg``) at
``dist_m`` (exact in ray mode up to the distance step; in sector mode the
point lies on the sector's centre ray), ``z_m = obs_z + dist tan(el)`` plus
the curvature drop when ``curvature``.  A file written with every layer also
holds the full masks; :func:`gisvis.skymask.read_skymasks` reads those.
"""

from __future__ import annotations

import json
import struct

import numpy as np

from gisvis.errors import InputFormatError

__all__ = ["COMPACT_LAYER", "FORMAT", "FORMAT_KEY", "FAILURES_KEY", "ATTR_COLUMNS",
           "encode_profiles", "decode_profile", "quantize_distances",
           "dequantize_distances", "footprint_tolerance_m", "sky_view_factors",
           "obstruction_shares", "svf_and_shares", "footprints", "footprint_wkb", "compact_columns", "format_record",
           "mask_from_row", "read_format_record", "profile_nbytes"]

#: Layer (GeoPackage) of the compact masks; the old files' footprint layer had the same name.
COMPACT_LAYER = "skymask_footprint"
FORMAT = "gisvis-skymask-compact"
FORMAT_VERSION = 1
#: GeoParquet key-value metadata key of :func:`format_record`.
FORMAT_KEY = "gisvis_skymask"
#: GeoParquet key-value metadata key of a batch's failures (JSON list of rows).
FAILURES_KEY = "gisvis_failures"
#: Attribute columns of a compact row, in order.
ATTR_COLUMNS = ("station_id", "obs_x_m", "obs_y_m", "obs_z_m", "obs_h_m", "z_given",
                "conv_deg", "svf", "obstr_share")

_MAGIC = b"GSM1"
_HEAD = struct.Struct("<4sIf")
_NAN_CODE = 65535
_N_ANCHOR = 8
_EARTH_RADIUS_M = 6371000.0


def profile_nbytes(n_az: int) -> int:
    """Bytes of one encoded profile of ``n_az`` azimuths."""
    return _HEAD.size + 6 * n_az + (n_az + 7) // 8


def quantize_distances(dist_m) -> tuple:
    """``(codes, scale_m)``: distances as uint16 codes (module docstring), per station.

    Parameters
    ----------
    dist_m : array_like, shape (n, n_az)

    Returns
    -------
    codes : ndarray of uint16, shape (n, n_az)
        ``dist_m = codes * scale_m``; 65535 where the distance is unknown.
    scale_m : ndarray of float32, shape (n,)
        The station's largest known distance / 65534 (1 when none).
    """
    d = np.asarray(dist_m, np.float64)
    fin = np.isfinite(d)
    top = np.max(np.where(fin, d, 0.0), axis=1, initial=0.0)
    scale = np.where(top > 0, top / 65534.0, 1.0).astype(np.float32)
    s64 = scale.astype(np.float64)[:, None]
    codes = np.where(fin, np.rint(np.where(fin, d, 0.0) / s64), _NAN_CODE)
    return np.clip(codes, 0, _NAN_CODE).astype("<u2"), scale


def dequantize_distances(codes, scale_m) -> np.ndarray:
    """Distances in metres of :func:`quantize_distances` codes (NaN for 65535)."""
    c = np.asarray(codes)
    s = np.asarray(scale_m, np.float32).astype(np.float64)
    return np.where(c == _NAN_CODE, np.nan, c.astype(np.float64) * (s[..., None] if s.ndim else s))


def encode_profiles(el_deg, dist_m, edge) -> np.ndarray:
    """Encode many profiles at once (module docstring).

    Parameters
    ----------
    el_deg, dist_m : array_like, shape (n, n_az)
    edge : array_like of bool, shape (n, n_az)

    Returns
    -------
    ndarray of uint8, shape (n, profile_nbytes(n_az))
        Row ``i`` is the profile of station ``i`` (``row.tobytes()``).
    """
    el = np.asarray(el_deg, np.float64)
    e = np.asarray(edge, bool)
    n, m = el.shape
    codes, scale = quantize_distances(dist_m)
    head = np.zeros((n, _HEAD.size), np.uint8)
    head[:, :4] = np.frombuffer(_MAGIC, np.uint8)
    head[:, 4:8] = np.full(n, m, "<u4").view(np.uint8).reshape(n, 4)
    head[:, 8:12] = scale.astype("<f4").view(np.uint8).reshape(n, 4)
    return np.concatenate([head, el.astype("<f4").view(np.uint8).reshape(n, 4 * m),
                           codes.view(np.uint8).reshape(n, 2 * m),
                           np.packbits(e, axis=1, bitorder="little")], axis=1)


def decode_profile(blob) -> tuple:
    """``(el_deg, dist_m, edge)`` of one encoded profile (float64, float64, bool).

    Raises
    ------
    InputFormatError
        Not a profile of this encoding (magic, length).
    """
    b = bytes(blob) if not isinstance(blob, bytes) else blob
    if len(b) < _HEAD.size or b[:4] != _MAGIC:
        raise InputFormatError("not a gisvis sky mask profile (bad magic)")
    _, m, scale = _HEAD.unpack_from(b)
    if len(b) != profile_nbytes(m):
        raise InputFormatError(f"sky mask profile of {m} azimuths has {len(b)} bytes, "
                               f"expected {profile_nbytes(m)}")
    o = _HEAD.size
    el = np.frombuffer(b, "<f4", m, o).astype(np.float64)
    dist = dequantize_distances(np.frombuffer(b, "<u2", m, o + 4 * m), np.float32(scale))
    edge = np.unpackbits(np.frombuffer(b, np.uint8, (m + 7) // 8, o + 6 * m),
                         bitorder="little")[:m].astype(bool)
    return el, dist, edge


def footprint_tolerance_m(res_m: float) -> float:
    """Douglas-Peucker tolerance of the compact footprints: two DSM cells."""
    return 2.0 * float(res_m)


def _az_weights(az_deg) -> np.ndarray:
    az = np.asarray(az_deg, np.float64)
    if az.size == 1:
        return np.ones(1)
    nxt = np.roll(az, -1)
    nxt[-1] += 360.0
    prv = np.roll(az, 1)
    prv[0] -= 360.0
    return (nxt - prv) / 2.0


def _svf_share(az_deg, el_deg):
    from gisvis.skymask._kernels import svf_and_share

    el = np.ascontiguousarray(el_deg, np.float64)
    if el.ndim != 2:
        raise ValueError("el_deg must be (n, n_az)")
    return svf_and_share(el, np.ascontiguousarray(_az_weights(az_deg), np.float64))


def sky_view_factors(az_deg, el_deg) -> np.ndarray:
    """:meth:`SkyMask.sky_view_factor` (solid angle) of many masks of shared azimuths."""
    return _svf_share(az_deg, el_deg)[0]


def obstruction_shares(az_deg, el_deg) -> np.ndarray:
    """Share of the azimuth circle (weighted as the sky view factor) with ``el_deg > 0``."""
    return _svf_share(az_deg, el_deg)[1]


def svf_and_shares(az_deg, el_deg) -> tuple:
    """``(sky_view_factors, obstruction_shares)`` in one pass."""
    return _svf_share(az_deg, el_deg)


def _exact_footprint(x, y, tol):
    """The exact footprint of one mask (SkyMask.footprint's rules), simplified; or None."""
    import shapely
    from shapely import Polygon
    from shapely.geometry.polygon import orient

    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return None
    poly = Polygon(np.column_stack([x[ok], y[ok]]))
    if not poly.is_valid:
        parts = [g for g in shapely.get_parts(shapely.make_valid(poly))
                 if g.geom_type in ("Polygon", "MultiPolygon")]
        poly = shapely.unary_union(parts) if parts else Polygon()
    if poly.geom_type == "MultiPolygon":
        poly = max(poly.geoms, key=lambda g: g.area)
    if poly.geom_type != "Polygon" or poly.area <= 0:
        return None
    poly = shapely.simplify(poly, tol, preserve_topology=True)
    if poly.geom_type != "Polygon" or poly.is_empty or poly.area <= 0:
        return None
    return orient(poly, 1.0)


_WKB_HEAD = struct.Struct("<BIII")  # little endian, Polygon, 1 ring, n points


def _star_wkb(xr, yr, keep):
    """WKB Polygons (one ring each, closed) of the kept vertices of each row, and bounds."""
    n = xr.shape[0]
    counts = keep.sum(axis=1)
    xs, ys = xr[keep], yr[keep]
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    npts = counts + 1
    coords = np.empty((int(npts.sum()), 2))
    dest = np.arange(xs.size) + np.repeat(np.arange(n), counts)  # room for each closing point
    coords[dest, 0] = xs
    coords[dest, 1] = ys
    close = starts + counts + np.arange(n)
    coords[close, 0] = xs[starts]
    coords[close, 1] = ys[starts]
    raw = coords.astype("<f8").tobytes()
    offs = np.concatenate([[0], np.cumsum(npts)]) * 16
    out = np.empty(n, dtype=object)
    out[:] = [_WKB_HEAD.pack(1, 3, 1, int(k)) + raw[offs[i]:offs[i + 1]]
              for i, k in enumerate(npts.tolist())]
    bounds = np.column_stack([np.minimum.reduceat(xs, starts), np.minimum.reduceat(ys, starts),
                              np.maximum.reduceat(xs, starts), np.maximum.reduceat(ys, starts)])
    return out, bounds


def footprint_wkb(observer, x_m, y_m, dist_m, *, mode: str, tol_m: float) -> tuple:
    """Compact footprints of many masks (module docstring) as WKB, with their bounds.

    Parameters
    ----------
    observer : array_like, shape (n, 3)
    x_m, y_m, dist_m : array_like, shape (n, n_az)
        Obstruction points in azimuth order.
    mode : {"ray", "sector"}
    tol_m : float
        Douglas-Peucker tolerance.

    Returns
    -------
    wkb : ndarray of object, shape (n,)
        Little-endian WKB of a Polygon each (counter-clockwise exterior), None
        where none can be built (fewer than 3 known points, zero area).
    bounds : ndarray, shape (n, 4)
        ``xmin, ymin, xmax, ymax`` (NaN where None).
    """
    import shapely

    from gisvis.skymask._kernels import simplify_rings

    x = np.asarray(x_m, np.float64)
    y = np.asarray(y_m, np.float64)
    d = np.asarray(dist_m, np.float64)
    n, m = x.shape
    wkb = np.empty(n, dtype=object)
    bounds = np.full((n, 4), np.nan)
    star = np.zeros(n, bool)
    if mode == "ray" and m >= 3 * _N_ANCHOR:
        star = np.isfinite(x).all(axis=1) & np.isfinite(y).all(axis=1) & (d > 0).all(axis=1)
    rows = np.flatnonzero(star)
    if rows.size:
        # decreasing azimuth: the ring runs counter-clockwise on the map
        xr = np.ascontiguousarray(x[rows, ::-1])
        yr = np.ascontiguousarray(y[rows, ::-1])
        keep = simplify_rings(xr, yr, np.arange(rows.size, dtype=np.int64), float(tol_m),
                              _N_ANCHOR)
        wkb[rows], bounds[rows] = _star_wkb(xr, yr, keep)
    for i in np.flatnonzero(~star):
        g = _exact_footprint(x[i], y[i], tol_m)
        if g is not None:
            wkb[i] = shapely.to_wkb(g, byte_order=1)
            bounds[i] = g.bounds
    return wkb, bounds


def footprints(observer, x_m, y_m, dist_m, *, mode: str, tol_m: float) -> np.ndarray:
    """:func:`footprint_wkb` as shapely Polygons (None where none)."""
    import shapely

    return shapely.from_wkb(footprint_wkb(observer, x_m, y_m, dist_m, mode=mode,
                                          tol_m=tol_m)[0])


def compact_columns(arrays: dict, station_ids, *, tol_m: float) -> dict:
    """The compact rows of a batch of masks, as columns.

    Parameters
    ----------
    arrays : dict
        :func:`gisvis.horizon.horizon_arrays` output (``az_deg``, ``el_deg``,
        ``dist_m``, ``x_m``, ``y_m``, ``edge``, ``observer``, ``heights_m``,
        ``z_given``, ``convergence_deg``, ``params``).
    station_ids : sequence of str
    tol_m : float
        Footprint tolerance (:func:`footprint_tolerance_m`).

    Returns
    -------
    dict
        :data:`ATTR_COLUMNS` (numpy arrays), ``footprint`` (WKB bytes, object
        array, None where none), ``profile`` ((n, L) uint8,
        :func:`encode_profiles`), ``el_deg``, ``dist_m`` (float32, (n, n_az))
        and ``edge`` ((n, n_az) bool) for the GeoParquet list columns.
    """
    obs = np.asarray(arrays["observer"], np.float64)
    ids = np.empty(len(station_ids), dtype=object)
    ids[:] = [str(s) for s in station_ids]
    wkb, _ = footprint_wkb(obs, arrays["x_m"], arrays["y_m"], arrays["dist_m"],
                           mode=arrays["params"]["mode"], tol_m=tol_m)
    svf, share = svf_and_shares(arrays["az_deg"], arrays["el_deg"])
    return {
        "station_id": ids,
        "obs_x_m": obs[:, 0].copy(), "obs_y_m": obs[:, 1].copy(), "obs_z_m": obs[:, 2].copy(),
        "obs_h_m": np.asarray(arrays["heights_m"], np.float64),
        "z_given": np.asarray(arrays["z_given"], bool),
        "conv_deg": np.asarray(arrays["convergence_deg"], np.float64),
        "svf": svf, "obstr_share": share, "footprint": wkb,
        "profile": encode_profiles(arrays["el_deg"], arrays["dist_m"], arrays["edge"]),
        "el_deg": np.asarray(arrays["el_deg"], np.float32),
        "dist_m": np.asarray(arrays["dist_m"], np.float32),
        "edge": np.asarray(arrays["edge"], bool),
    }


def format_record(params: dict, az_deg, crs, tol_m: float, *, layers) -> dict:
    """The once-per-file description of a compact output (module docstring).

    Parameters
    ----------
    params : dict
        The run parameters as :func:`gisvis.horizon.horizon_arrays` reports
        them (``step_deg, max_distance_m, mode, ..., res_m``).
    az_deg : array_like
        The azimuths of every profile.
    crs : pyproj.CRS
    tol_m : float
        Footprint tolerance.
    layers : sequence of str
        The layer names the file holds.
    """
    from gisvis.skymask.mask import _jsonable

    return {"format": FORMAT, "version": FORMAT_VERSION, "layer": COMPACT_LAYER,
            "params": _jsonable(params), "az_deg": [float(a) for a in np.asarray(az_deg)],
            "crs_wkt": crs.to_wkt("WKT2_2019"), "footprint_tolerance_m": float(tol_m),
            "profile_encoding": "GSM1: <4sIf header, n float32 el_deg, n uint16 dist codes "
                                "(x scale, 65535 NaN), packbits(edge, little)",
            "layers": list(layers)}


def mask_from_row(row: dict, record: dict, crs=None):
    """The :class:`SkyMask` of one compact row (module docstring).

    Parameters
    ----------
    row : dict
        :data:`ATTR_COLUMNS` values and either ``profile`` (bytes) or the
        GeoParquet columns ``el_deg``, ``dist_code``, ``dist_scale_m``, ``edge``.
    record : dict
        The file's :func:`format_record`.
    crs : pyproj.CRS, optional
        Parsed ``record["crs_wkt"]`` (pass it to parse the CRS once per file).

    Returns
    -------
    SkyMask
    """
    from gisvis.grid import to_crs
    from gisvis.skymask.mask import SkyMask

    if crs is None:
        crs = to_crs(record["crs_wkt"])
    if row.get("profile") is not None:
        el, dist, edge = decode_profile(row["profile"])
    else:
        el = np.asarray(row["el_deg"], np.float32).astype(np.float64)
        dist = dequantize_distances(np.asarray(row["dist_code"], np.uint16),
                                    np.float32(row["dist_scale_m"]))
        edge = np.asarray(row["edge"], bool)
    az = np.asarray(record["az_deg"], np.float64)
    if el.shape != az.shape:
        raise InputFormatError(f"station {row['station_id']!r}: {el.size} profile values for "
                               f"{az.size} azimuths")
    p = record["params"]
    ox, oy, oz = float(row["obs_x_m"]), float(row["obs_y_m"]), float(row["obs_z_m"])
    conv = float(row["conv_deg"])
    a = np.radians(az - conv)
    x = ox + dist * np.sin(a)
    y = oy + dist * np.cos(a)
    with np.errstate(invalid="ignore"):
        z = oz + dist * np.tan(np.radians(el))
    if p.get("curvature"):
        z = z + dist ** 2 * (1.0 - float(p.get("refraction_coeff", 0.0))) / (2 * _EARTH_RADIUS_M)
    params = dict(p)
    params.update(x=ox, y=oy, z=oz, z_given=bool(row["z_given"]),
                  observer_height_m=float(row["obs_h_m"]), convergence_deg=conv)
    return SkyMask(az, el, dist, x, y, z, edge, (ox, oy, oz), crs, params,
                   str(row["station_id"]))


def read_format_record(raw) -> dict:
    """Parse a stored :func:`format_record` (bytes, str or dict); InputFormatError if foreign."""
    rec = raw
    if isinstance(raw, (bytes, str)):
        try:
            rec = json.loads(raw)
        except ValueError:
            rec = None
    if not isinstance(rec, dict) or rec.get("format") != FORMAT:
        raise InputFormatError("not a gisvis compact sky mask file (no format record)")
    if int(rec.get("version", 0)) > FORMAT_VERSION:
        raise InputFormatError(f"compact sky mask format version {rec.get('version')} is newer "
                               f"than this gisvis reads ({FORMAT_VERSION}); upgrade gisvis")
    return rec

