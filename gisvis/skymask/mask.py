"""Sky masks: the horizon of one station over 360 azimuths, and its exports.

A :class:`SkyMask` holds, for each sampled azimuth, the elevation of the horizon
seen by one observer and the map position of the point that makes it (the
*obstruction point*).  Everything it exports is georeferenced in the DSM's CRS
(GeoJSON: WGS84 lon/lat, as RFC 7946 requires), carries the parameters it was
computed with, and is written atomically: an output is never overwritten
without ``overwrite=True`` and never left half-written.

Conventions
-----------
* Azimuth ``az_deg``: degrees clockwise from north, ``[0, 360)``.  North is grid
  north or true north as recorded in ``params["north"]`` (default grid).
* Elevation ``el_deg``: degrees above the horizontal; NaN where unknown.
* Interpolation between azimuth samples (:meth:`SkyMask.elevation_at`,
  :meth:`SkyMask.is_visible`) wraps around 360 deg.  ``"linear"`` interpolates
  the elevation linearly in azimuth, ``"nearest"`` takes the nearest sample (a
  tie takes the higher of the two), ``"max"`` takes the higher of the two
  bracketing samples (conservative: a satellite is never called visible where
  either neighbouring sample hides it).  A query exactly on a sample returns that
  sample in every mode.  Sector-mode masks (``mode="sector"``) already hold the
  maximum over each sector, so ``"nearest"`` on them is conservative by
  construction.  Where a needed sample is NaN the mask elevation is NaN.

Derived geometry
----------------
* :meth:`SkyMask.skyline` -- closed LineString Z through the obstruction points.
* :meth:`SkyMask.footprint` -- ground polygon through the obstruction points'
  (x, y): the visible range around the station.
* :meth:`SkyMask.barrier_mesh` -- triangle fan from the observer to the
  obstruction points (as ArcGIS "Skyline Barrier").
* :meth:`SkyMask.glyph` -- the sky plot of the mask drawn on the map around the
  station: a polar plot with the zenith at the station and the horizon
  (el = 0) on a circle of radius ``scale_m`` (default 10 m).  Each azimuth sample
  becomes the vertex ``x = x0 + r sin(az)``, ``y = y0 + r cos(az)`` with
  ``r = scale_m (90 - el) / 90`` (el clipped to [0, 90]), so the polygon is the
  region of *visible sky*.  For true-north masks the azimuths are rotated by the
  meridian convergence at the station so the glyph points to true north on the
  map.  NaN samples are left out (neighbouring known samples are joined).
* :meth:`SkyMask.sky_view_factor` -- visible share of the upper hemisphere's
  solid angle: the solid angle above elevation ``e`` over an azimuth width
  ``dphi`` is ``dphi (1 - sin e)`` and the hemisphere is ``2 pi``, so
  ``SVF = sum_k w_k (1 - sin(max(e_k, 0)))`` with ``w_k`` each sample's share of
  the full circle (``1/n`` for uniform steps).  Elevations below 0 count as 0
  (upper hemisphere only); NaN samples are left out and the weights renormalised.
  ``weighting="cosine"`` gives instead the radiative (flat-surface) sky view
  factor ``sum_k w_k cos^2 e_k``.

Files
-----
The vector files are written by :mod:`gisvis.io.vector` (atomic, provenance, QGIS styles), the
CSV by :mod:`gisvis.io.table`.

* ``.csv`` -- one row per azimuth (columns of :meth:`SkyMask.to_frame`) plus a
  JSON sidecar ``<stem>.skymask.json`` with observer, CRS (WKT), params, station id
  and provenance; :func:`gisvis.skymask.read_skymask` restores an equal object.  The sidecar has
  its own suffix so it never meets ``gisvis position``'s ``<stem>.json`` summary;
  sidecars named ``<stem>.json`` (gisvis before 0.2) are still read.
* ``.gpkg`` -- layers ``skymask_footprint`` and ``skymask_glyph`` (polygons),
  ``skyline`` (LineString Z), ``barrier_points`` (Point Z per azimuth), ``station``
  (Point Z), native CRS, keyed by ``station_id``; provenance in the GeoPackage
  metadata tables (``gpkg_metadata`` / ``gpkg_metadata_reference``), QGIS default
  styles in ``layer_styles``.  Many stations may share one file
  (:func:`write_skymasks_gpkg`, ``append=True``).
* ``.geojson`` -- one FeatureCollection in WGS84 lon/lat with three features,
  ``layer`` = ``skymask_footprint``, ``skymask_glyph`` and ``station``, the
  collection named after the file and carrying the provenance.  Export only.
* ``.ply`` / ``.vtk`` / ``.vtp`` -- the barrier mesh (CRS WKT in VTK field data).
"""

from __future__ import annotations

import json
import math
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gisvis._validate import one_of, positive, existing_file
from gisvis.errors import (CRSError, DegenerateGeometryError, EmptyInputError, InputFormatError,
                           OutputExistsError, ParameterError)
from gisvis.grid import to_crs
from gisvis.provenance import atomic_output, check_output, provenance

__all__ = ["SkyMask", "read_full_skymask", "read_full_skymasks", "write_skymasks_gpkg",
           "write_skymasks_gpkg_streamed", "write_skymask_layers", "skymasks_to_geodataframes",
           "read_gpkg_provenance", "sidecar_path", "LAYERS", "GEOJSON_LAYERS", "PARAM_COLUMNS", "DEFAULT_GLYPH_SCALE_M",
           "SIDECAR_SUFFIX", "checked_read"]

DEFAULT_GLYPH_SCALE_M = 10.0

#: GeoPackage layer names (a ``layer_prefix`` is prepended when given).
LAYERS = ("skymask_footprint", "skymask_glyph", "skyline", "barrier_points", "station")

#: params key -> attribute column on the polygon and station layers.
PARAM_COLUMNS = {
    "step_deg": "step_deg",
    "max_distance_m": "max_dist_m",
    "mode": "mode",
    "edge_policy": "edge_pol",
    "north": "north",
    "observer_height_m": "obs_h_m",
    "curvature": "curvature",
    "refraction_coeff": "refr_coef",
}

_FRAME_COLUMNS = ("az_deg", "el_deg", "dist_m", "x_m", "y_m", "z_m", "edge")
_FLOAT_PARAMS = ("step_deg", "max_distance_m", "observer_height_m", "refraction_coeff")
_FORMAT = "gisvis-skymask"


def _csv_text(mask) -> str:
    """``mask.to_frame().to_csv(index=False, lineterminator="\\n")``, without pandas."""
    def num(v):
        return "" if v != v else repr(v)  # shortest round-trip text, as pandas writes float64

    cols = [np.asarray(getattr(mask, k), float).tolist() for k in _FRAME_COLUMNS[:-1]]
    edge = np.asarray(mask.edge, bool).tolist()
    rows = (",".join(map(num, vals)) + ("," + str(e)) for *vals, e in zip(*cols, edge))
    return ",".join(_FRAME_COLUMNS) + "\n" + "".join(r + "\n" for r in rows)


#: Suffix of a CSV sky mask's JSON sidecar (``mask.csv`` -> ``mask.skymask.json``).
SIDECAR_SUFFIX = ".skymask.json"

#: The layers of a sky mask's GeoJSON.
GEOJSON_LAYERS = ("skymask_footprint", "skymask_glyph", "station")
_INTERP = ("linear", "nearest", "max")


def _jsonable(obj):
    """JSON-normalise params so they survive a file round trip unchanged."""
    def default(o):
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        return str(o)
    return json.loads(json.dumps(obj, default=default))


def _crs_wkt(crs) -> str:
    return crs.to_wkt("WKT2_2019")


@dataclass(eq=False)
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

    Notes
    -----
    Arrays are copied and validated on construction: equal lengths, azimuths
    finite, strictly increasing in ``[0, 360)``; otherwise :class:`ParameterError`.
    ``params`` is JSON-normalised (tuples become lists, numpy scalars Python
    numbers).  Two masks are equal when all arrays (NaN equal to NaN), the
    observer, CRS, params and station id are equal.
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

    # -- construction -----------------------------------------------------------------
    def __post_init__(self):
        arrays = {}
        for name in _FRAME_COLUMNS:
            a = np.array(getattr(self, name), dtype=bool if name == "edge" else np.float64)
            if a.ndim != 1:
                raise ParameterError(f"SkyMask.{name} must be 1-D, got shape {a.shape}")
            arrays[name] = a
        n = {k: len(v) for k, v in arrays.items()}
        if len(set(n.values())) != 1:
            raise ParameterError(f"SkyMask arrays differ in length: {n}")
        if n["az_deg"] == 0:
            raise ParameterError("SkyMask needs at least one azimuth")
        az = arrays["az_deg"]
        if not np.all(np.isfinite(az)) or az[0] < 0 or az[-1] >= 360 or np.any(np.diff(az) <= 0):
            raise ParameterError(
                "SkyMask.az_deg must be finite and strictly increasing in [0, 360)")
        for k, v in arrays.items():
            object.__setattr__(self, k, v)
        try:
            obs = tuple(float(v) for v in self.observer)
        except (TypeError, ValueError):
            raise ParameterError(
                f"SkyMask.observer must be (x, y, z), got {self.observer!r}") from None
        if len(obs) != 3 or not all(math.isfinite(v) for v in obs):
            raise ParameterError(
                f"SkyMask.observer must be 3 finite numbers, got {self.observer!r}")
        self.observer = obs
        self.crs = None if self.crs is None else to_crs(self.crs)
        if not isinstance(self.params, dict):
            raise ParameterError("SkyMask.params must be a dict")
        self.params = _jsonable(self.params)
        self.station_id = "" if self.station_id is None else str(self.station_id)

    @classmethod
    def _trusted(cls, az_deg, el_deg, dist_m, x_m, y_m, z_m, edge, observer, crs, params,
                 station_id):
        """A mask from arrays the horizon engine has just made, without
        ``__post_init__``'s copies and checks (they cost as much as a station's rays).

        The caller guarantees what ``__post_init__`` would establish: 1-D
        float64 arrays (``edge`` bool) of one length owned by this mask, valid
        azimuths, ``observer`` a tuple of 3 finite floats, ``crs`` None or a
        pyproj CRS, ``params`` a dict of plain JSON values, ``station_id`` str.
        """
        self = cls.__new__(cls)
        self.az_deg, self.el_deg, self.dist_m = az_deg, el_deg, dist_m
        self.x_m, self.y_m, self.z_m, self.edge = x_m, y_m, z_m, edge
        self.observer, self.crs, self.params, self.station_id = observer, crs, params, station_id
        return self

    def __eq__(self, other):
        if not isinstance(other, SkyMask):
            return NotImplemented
        for name in _FRAME_COLUMNS:
            if not np.array_equal(getattr(self, name), getattr(other, name),
                                  equal_nan=name != "edge"):
                return False
        if (self.crs is None) != (other.crs is None):
            return False
        if self.crs is not None and not self.crs == other.crs:
            return False
        return (self.observer == other.observer and self.params == other.params
                and self.station_id == other.station_id)

    @property
    def n(self) -> int:
        """Number of azimuth samples."""
        return len(self.az_deg)

    def _require_crs(self, what: str):
        if self.crs is None:
            raise CRSError(f"cannot write {what}: the SkyMask has no CRS "
                           f"(set SkyMask.crs, e.g. 'EPSG:28992')")

    # -- tables ----------------------------------------------------------------------
    def to_frame(self):
        """The mask as a table, one row per azimuth.

        Returns
        -------
        pandas.DataFrame
            Columns ``az_deg, el_deg, dist_m, x_m, y_m, z_m, edge``.
        """
        import pandas as pd
        return pd.DataFrame({k: getattr(self, k) for k in _FRAME_COLUMNS})

    def _meta(self) -> dict:
        return {
            "format": _FORMAT,
            "version": 1,
            "station_id": self.station_id,
            "observer": list(self.observer),
            "crs_wkt": None if self.crs is None else _crs_wkt(self.crs),
            "params": self.params,
            "provenance": self.provenance(),
        }

    def provenance(self, inputs=()) -> dict:
        """Provenance record (gisvis version, params, station, inputs)."""
        return provenance({**self.params, "station_id": self.station_id,
                           "observer": list(self.observer)}, inputs)

    # -- visibility --------------------------------------------------------------------
    def elevation_at(self, az_deg, *, interp: str = "linear") -> np.ndarray:
        """Mask elevation at arbitrary azimuths, interpolated with wrap-around.

        Parameters
        ----------
        az_deg : array_like
            Azimuths in degrees (any real value; taken modulo 360).
        interp : {"linear", "nearest", "max"}
            See the module docstring.

        Returns
        -------
        ndarray, same shape as ``az_deg``
            Mask elevation in degrees; NaN where a needed sample is NaN.
        """
        one_of("interp", interp, _INTERP)
        a = np.mod(np.asarray(az_deg, dtype=np.float64), 360.0)
        a = np.where(a >= 360.0, a - 360.0, a)  # mod of tiny negatives rounds to 360
        az_ext = np.concatenate([[self.az_deg[-1] - 360.0], self.az_deg, [self.az_deg[0] + 360.0]])
        el_ext = np.concatenate([[self.el_deg[-1]], self.el_deg, [self.el_deg[0]]])
        lo = np.clip(np.searchsorted(az_ext, a, side="right") - 1, 0, len(az_ext) - 2)
        hi = lo + 1
        t = (a - az_ext[lo]) / (az_ext[hi] - az_ext[lo])
        e_lo, e_hi = el_ext[lo], el_ext[hi]
        with np.errstate(invalid="ignore"):
            if interp == "linear":
                out = e_lo + t * (e_hi - e_lo)
            elif interp == "nearest":
                out = np.where(t < 0.5, e_lo, np.where(t > 0.5, e_hi, np.maximum(e_lo, e_hi)))
            else:
                out = np.maximum(e_lo, e_hi)
        out = np.where(t == 0.0, e_lo, out)
        return out if out.ndim else out[()]

    def is_visible(self, az_deg, el_deg, *, interp: str = "linear"):
        """Whether satellites at (az, el) are above the mask.

        Parameters
        ----------
        az_deg, el_deg : array_like
            Satellite azimuths and elevations in degrees; any broadcastable shapes.
        interp : {"linear", "nearest", "max"}
            Interpolation of the mask between azimuth samples (module docstring);
            ``"max"`` is the conservative choice.

        Returns
        -------
        visible : ndarray of bool
            ``margin_deg > 0``; False where the margin is NaN (unknown mask or
            NaN satellite elevation).
        margin_deg : ndarray of float
            ``el_deg - mask elevation at az_deg``; NaN where unknown.
        """
        az, el = np.broadcast_arrays(np.asarray(az_deg, dtype=np.float64),
                                     np.asarray(el_deg, dtype=np.float64))
        margin = el - self.elevation_at(az, interp=interp)
        with np.errstate(invalid="ignore"):
            visible = margin > 0
        return visible, margin

    def sky_view_factor(self, *, weighting: str = "solid_angle") -> float:
        """Visible fraction of the sky hemisphere above the mask.

        Parameters
        ----------
        weighting : {"solid_angle", "cosine"}
            ``"solid_angle"``: share of the upper hemisphere's solid angle,
            ``sum_k w_k (1 - sin(max(e_k, 0)))``.  ``"cosine"``: cosine-weighted
            (flat horizontal surface) factor ``sum_k w_k cos^2(max(e_k, 0))``.

        Returns
        -------
        float
            In [0, 1]; NaN if every sample is NaN.  ``w_k`` is each sample's share
            of the circle (half the azimuth gap to each neighbour), ``1/n`` for
            uniform sampling; NaN samples are left out.
        """
        one_of("weighting", weighting, ("solid_angle", "cosine"))
        az = self.az_deg
        if self.n == 1:
            w = np.ones(1)
        else:
            nxt = np.roll(az, -1)
            nxt[-1] += 360.0
            prv = np.roll(az, 1)
            prv[0] -= 360.0
            w = (nxt - prv) / 2.0
        ok = np.isfinite(self.el_deg)
        if not ok.any():
            return float("nan")
        e = np.radians(np.clip(self.el_deg[ok], 0.0, 90.0))
        f = 1.0 - np.sin(e) if weighting == "solid_angle" else np.cos(e) ** 2
        return float(np.sum(w[ok] * f) / np.sum(w[ok]))

    # -- geometry ----------------------------------------------------------------------
    def _finite_points(self):
        ok = np.isfinite(self.x_m) & np.isfinite(self.y_m) & np.isfinite(self.z_m)
        return ok

    def skyline(self):
        """Closed LineString Z through the obstruction points in azimuth order.

        Returns
        -------
        shapely.LineString
            ``(x_m, y_m, z_m)`` of the samples with finite coordinates; the first
            point is repeated at the end.

        Raises
        ------
        DegenerateGeometryError
            Fewer than 3 finite obstruction points.
        """
        from shapely import LineString
        ok = self._finite_points()
        if ok.sum() < 3:
            raise DegenerateGeometryError(
                f"station {self.station_id!r}: fewer than 3 known obstruction points")
        pts = np.column_stack([self.x_m[ok], self.y_m[ok], self.z_m[ok]])
        return LineString(np.vstack([pts, pts[:1]]))

    def footprint(self):
        """Visible-range ground polygon through the obstruction points' (x, y).

        Returns
        -------
        shapely.Polygon
            Exterior ring counter-clockwise (vertices in *decreasing* azimuth).
            Obstruction points that are not star-shaped around the observer
            (possible in sector mode) give a self-intersecting ring, which is
            repaired with ``shapely.make_valid`` (then possibly a MultiPolygon).

        Raises
        ------
        DegenerateGeometryError
            Fewer than 3 finite points or zero area.
        """
        import shapely
        from shapely import Polygon, make_valid
        from shapely.geometry.polygon import orient
        ok = np.isfinite(self.x_m) & np.isfinite(self.y_m)
        if ok.sum() < 3:
            raise DegenerateGeometryError(
                f"station {self.station_id!r}: fewer than 3 known obstruction points")
        poly = Polygon(np.column_stack([self.x_m[ok], self.y_m[ok]]))
        if not poly.is_valid:  # not star-shaped around the observer: repair, keep areas
            parts = [g for g in shapely.get_parts(make_valid(poly))
                     if g.geom_type in ("Polygon", "MultiPolygon")]
            poly = shapely.unary_union(parts) if parts else Polygon()
        if poly.area <= 0:
            raise DegenerateGeometryError(f"station {self.station_id!r}: footprint has zero area")
        return orient(poly, 1.0) if poly.geom_type == "Polygon" else poly

    def _grid_bearing_offset_deg(self) -> float:
        """Grid bearing of true north at the observer (0 for grid-north masks)."""
        if self.params.get("north", "grid") != "true":
            return 0.0
        self._require_crs("a true-north glyph")
        if self.crs.is_geographic:
            return 0.0
        from gisvis.geo import meridian_convergence

        x0, y0 = self.observer[:2]
        return -float(meridian_convergence(self.crs, [x0], [y0])[0])

    def glyph(self, scale_m: float = DEFAULT_GLYPH_SCALE_M):
        """Sky-plot glyph of the mask as a map polygon around the station.

        Parameters
        ----------
        scale_m : float
            Radius of the horizon circle (el = 0) on the map, metres (> 0).

        Returns
        -------
        shapely.Polygon
            The visible sky region: vertices ``x0 + r sin(az)``,
            ``y0 + r cos(az)``, ``r = scale_m (90 - el) / 90`` (el clipped to
            [0, 90]); exterior ring counter-clockwise.

        Raises
        ------
        DegenerateGeometryError
            Fewer than 3 known samples, or zero area (sky fully hidden).
        """
        from shapely import Polygon
        from shapely.geometry.polygon import orient
        positive("scale_m", scale_m)
        ok = np.isfinite(self.el_deg)
        if ok.sum() < 3:
            raise DegenerateGeometryError(
                f"station {self.station_id!r}: fewer than 3 known samples")
        r = scale_m * (90.0 - np.clip(self.el_deg[ok], 0.0, 90.0)) / 90.0
        a = np.radians(self.az_deg[ok] + self._grid_bearing_offset_deg())
        x0, y0 = self.observer[:2]
        poly = Polygon(np.column_stack([x0 + r * np.sin(a), y0 + r * np.cos(a)]))
        if not poly.is_valid or poly.area <= 0:
            raise DegenerateGeometryError(f"station {self.station_id!r}: the sky is fully hidden")
        return orient(poly, 1.0)

    def barrier_mesh(self):
        """Triangle fan from the observer to the obstruction points.

        Returns
        -------
        pyvista.PolyData
            Point 0 is the observer, points 1..m the finite obstruction points in
            azimuth order; one triangle per pair of azimuth-adjacent known samples
            (wrapping from the last to the first).  Point data ``az_deg``,
            ``el_deg``, ``dist_m``, ``edge`` (NaN/False for the observer); field
            data ``crs_wkt`` and ``station_id``.
        """
        import pyvista as pv
        ok = self._finite_points()
        if ok.sum() < 2:
            raise DegenerateGeometryError(
                f"station {self.station_id!r}: fewer than 2 known obstruction points")
        idx = np.flatnonzero(ok)
        pts = np.vstack([np.asarray(self.observer)[None, :],
                         np.column_stack([self.x_m[idx], self.y_m[idx], self.z_m[idx]])])
        vid = np.full(self.n, -1)
        vid[idx] = np.arange(1, len(idx) + 1)
        j = np.roll(np.arange(self.n), -1)
        pair = (vid >= 1) & (vid[j] >= 1)
        if self.n == 2:
            pair[-1] = False  # two samples make one triangle, not two
        tri = np.column_stack([np.full(pair.sum(), 3), np.zeros(pair.sum(), int),
                               vid[pair], vid[j][pair]])
        mesh = pv.PolyData(pts, faces=tri.ravel())
        for name in ("az_deg", "el_deg", "dist_m"):
            mesh.point_data[name] = np.concatenate([[np.nan], getattr(self, name)[idx]])
        mesh.point_data["edge"] = np.concatenate([[0], self.edge[idx].astype(np.uint8)])
        # VTK string arrays are ASCII-only; EPSG WKT carries e.g. "126°E" in its area text.
        wkt = _crs_wkt(self.crs) if self.crs is not None else ""
        mesh.field_data["crs_wkt"] = [wkt.encode("ascii", "backslashreplace").decode("ascii")]
        mesh.field_data["station_id"] = [self.station_id]
        return mesh

    # -- writers -----------------------------------------------------------------------
    def write_csv(self, path, overwrite: bool = False) -> Path:
        """Write the table as CSV plus a JSON sidecar ``<stem>.skymask.json``.

        Floats are written with round-trip precision, so :func:`gisvis.skymask.read_skymask`
        restores an equal object.  The text is the bytes pandas' ``to_csv`` writes for
        :meth:`to_frame` (``repr`` of each float, NaN empty, ``True``/``False``), formatted
        here so that writing one mask does not import pandas (~0.3 s of a command).
        """
        from gisvis.io.table import write_text

        self._require_crs("CSV")
        path = Path(path)
        side = sidecar_path(path)
        if side == path:
            raise ParameterError(f"{path}: a CSV sky mask needs a .csv name")
        check_output(path, overwrite)
        check_output(side, overwrite)
        with atomic_output(side, overwrite) as tmp:
            tmp.write_text(json.dumps(self._meta(), indent=1, sort_keys=True))
        write_text(path, _csv_text(self), overwrite=overwrite)
        return path

    def to_geodataframes(self, *, scale_m: float = DEFAULT_GLYPH_SCALE_M) -> dict:
        """The GeoPackage layers of this mask (see :func:`skymasks_to_geodataframes`)."""
        return skymasks_to_geodataframes([self], scale_m=scale_m)

    def write_gpkg(self, path, *, layer_prefix: str = "", overwrite: bool = False,
                   append: bool = False, scale_m: float = DEFAULT_GLYPH_SCALE_M,
                   inputs=()) -> Path:
        """Write the layers into a GeoPackage (see :func:`write_skymasks_gpkg`)."""
        return write_skymasks_gpkg([self], path, layer_prefix=layer_prefix, overwrite=overwrite,
                                   append=append, scale_m=scale_m, inputs=inputs)

    def write_geojson(self, path, *, overwrite: bool = False,
                      scale_m: float = DEFAULT_GLYPH_SCALE_M) -> Path:
        """Write footprint, glyph and station as one RFC 7946 FeatureCollection.

        :func:`gisvis.io.vector.write_geojson`: WGS84 lon/lat (pyproj, always x/y
        order), polygon exterior rings counter-clockwise.  Each feature has a
        ``layer`` property and the station attributes of the GeoPackage layers
        (without ``crs_wkt``); the collection carries the provenance.
        """
        self._require_crs("GeoJSON")
        from gisvis.io.vector import write_geojson

        layers = skymasks_to_geodataframes([self], scale_m=scale_m,
                                           layers=GEOJSON_LAYERS)
        return write_geojson(path, layers, overwrite=overwrite,
                             provenance_record=self.provenance(), drop_columns=("crs_wkt",))

    def write_mesh(self, path, *, overwrite: bool = False) -> Path:
        """Write :meth:`barrier_mesh` as ``.ply``, ``.vtk`` or ``.vtp``."""
        self._require_crs("a mesh")
        ext = Path(path).suffix.lower()
        if ext not in (".ply", ".vtk", ".vtp"):
            raise ParameterError(f"mesh format must be .ply, .vtk or .vtp, got {ext!r}")
        mesh = self.barrier_mesh()
        with atomic_output(path, overwrite) as tmp:
            mesh.save(str(tmp), binary=True)
        return Path(path)

    def write(self, path, *, overwrite: bool = False, **kwargs) -> Path:
        """Write by extension: ``.csv``, ``.gpkg``, ``.geojson``, ``.ply/.vtk/.vtp``."""
        ext = Path(path).suffix.lower()
        if ext == ".csv":
            return self.write_csv(path, overwrite=overwrite)
        if ext == ".gpkg":
            return self.write_gpkg(path, overwrite=overwrite, **kwargs)
        if ext == ".geojson":
            return self.write_geojson(path, overwrite=overwrite, **kwargs)
        if ext in (".ply", ".vtk", ".vtp"):
            return self.write_mesh(path, overwrite=overwrite)
        raise ParameterError(f"{path}: unknown sky mask format {ext!r} "
                             "(use .csv, .gpkg, .geojson, .ply, .vtk or .vtp)")


# -- many masks -> GeoPackage layers ----------------------------------------------------------
def _station_attrs(m: SkyMask, scale_m: float) -> dict:
    rec = {"station_id": m.station_id, "obs_x_m": m.observer[0], "obs_y_m": m.observer[1],
           "obs_z_m": m.observer[2]}
    for key, col in PARAM_COLUMNS.items():
        v = m.params.get(key)
        if key in _FLOAT_PARAMS:  # typed columns so appended stations share one schema
            rec[col] = float(v) if isinstance(v, (int, float)) else float("nan")
        elif key == "curvature":
            rec[col] = bool(v) if v is not None else None
        else:
            rec[col] = None if v is None else str(v)
    rec["svf"] = m.sky_view_factor()
    rec["glyph_scale_m"] = float(scale_m)
    rec["params_json"] = json.dumps(m.params, sort_keys=True)
    return rec


def _common_crs(masks):
    """``(list(masks), crs)``; every mask must carry the same CRS."""
    masks = list(masks)
    if not masks:
        raise ParameterError("no sky masks given")
    crs = masks[0].crs
    if crs is None:
        raise CRSError("cannot build layers: the SkyMask has no CRS")
    for m in masks[1:]:
        if m.crs is None or not m.crs == crs:
            raise CRSError(f"station {m.station_id!r} has a different CRS than "
                           f"{masks[0].station_id!r}; reproject first")
    return masks, crs


def _mask_shapes(masks, scale_m):
    """Footprint, glyph and skyline of each mask (None where one cannot be built)."""
    def geom_or_none(fn):
        try:
            return fn()
        except DegenerateGeometryError:
            return None

    return ([geom_or_none(m.footprint) for m in masks],
            [geom_or_none(lambda m=m: m.glyph(scale_m)) for m in masks],
            [geom_or_none(m.skyline) for m in masks])


def skymasks_to_geodataframes(masks, *, scale_m: float = DEFAULT_GLYPH_SCALE_M,
                              layers=LAYERS) -> dict:
    """GeoPackage layers for several masks (all in the CRS of the first).

    Parameters
    ----------
    masks : sequence of SkyMask
        Masks sharing one CRS.
    scale_m : float
        Glyph scale (see :meth:`SkyMask.glyph`).
    layers : sequence of str
        The layers to build (a subset of :data:`LAYERS`; default all).

    Returns
    -------
    dict of str -> geopandas.GeoDataFrame
        ``skymask_footprint``, ``skymask_glyph`` (one polygon per station;
        attributes ``station_id, obs_x_m, obs_y_m, obs_z_m``, the parameter
        columns of :data:`PARAM_COLUMNS`, ``svf``, ``glyph_scale_m``,
        ``params_json``), ``skyline`` (LineString Z, ``station_id``),
        ``barrier_points`` (Point Z per azimuth: ``station_id, az_deg, el_deg,
        dist_m, x_m, y_m, z_m, edge``) and ``station`` (Point Z with the station
        attributes and ``crs_wkt``).  A geometry that cannot be built (too few
        known points, hidden sky) is null.
    """
    import geopandas as gpd
    import pandas as pd
    from shapely import Point

    bad = [n for n in layers if n not in LAYERS]
    if bad:
        raise ParameterError(f"unknown layer(s) {bad}; choose from {list(LAYERS)}")
    masks, crs = _common_crs(masks)
    out = {}
    if {"skymask_footprint", "skymask_glyph", "skyline", "station"} & set(layers):
        attrs = [_station_attrs(m, scale_m) for m in masks]
    if {"skymask_footprint", "skymask_glyph", "skyline"} & set(layers):
        footprints, glyphs, skylines = _mask_shapes(masks, scale_m)
        out["skymask_footprint"] = gpd.GeoDataFrame(attrs, geometry=footprints, crs=crs)
        out["skymask_glyph"] = gpd.GeoDataFrame(attrs, geometry=glyphs, crs=crs)
        out["skyline"] = gpd.GeoDataFrame(
            {"station_id": [m.station_id for m in masks]}, geometry=skylines, crs=crs)
    if "barrier_points" in layers:
        cols, geoms = _barrier_columns(masks)
        out["barrier_points"] = gpd.GeoDataFrame(pd.DataFrame(cols), geometry=geoms, crs=crs)
    if "station" in layers:
        st = [dict(a, crs_wkt=_crs_wkt(crs)) for a in attrs]
        out["station"] = gpd.GeoDataFrame(st, geometry=[Point(*m.observer) for m in masks],
                                          crs=crs)
    return {n: out[n] for n in layers}


def _barrier_columns(masks):
    """``(columns, points)`` of the barrier-point layer of ``masks``.

    One set of concatenated columns (a frame per station costs more than the
    station's rays): ``station_id`` and :data:`_FRAME_COLUMNS`, and a Point Z
    per azimuth (None where the point is unknown).
    """
    import shapely

    ids = np.empty(len(masks), dtype=object)
    ids[:] = [m.station_id for m in masks]
    cols = {"station_id": np.repeat(ids, [m.n for m in masks])}
    for k in _FRAME_COLUMNS:
        cols[k] = np.concatenate([getattr(m, k) for m in masks])
    xyz = np.column_stack([cols["x_m"], cols["y_m"], cols["z_m"]]).astype(np.float64)
    geoms = shapely.points(xyz)  # vectorised
    geoms[~np.isfinite(xyz).all(axis=1)] = None
    return cols, geoms


def _barrier_batches(mask_lists):
    """``(schema, batches)``: the barrier-point layer of every mask in ``mask_lists``
    (an iterable of mask lists) as Arrow record batches with WKB geometry, for
    :meth:`gisvis.io.vector.GpkgWriter.write_arrow`.  Same columns, types and
    geometry as :func:`skymasks_to_geodataframes`."""
    import pyarrow as pa
    import shapely

    fields = [pa.field("station_id", pa.string())]
    fields += [pa.field(k, pa.bool_() if k == "edge" else pa.float64()) for k in _FRAME_COLUMNS]
    schema = pa.schema(fields + [pa.field("geom", pa.binary())])

    def batches():
        for masks in mask_lists:
            if not masks:
                continue
            cols, geoms = _barrier_columns(masks)
            cols["geom"] = shapely.to_wkb(geoms)  # None stays null
            yield pa.record_batch([pa.array(cols[f.name], f.type) for f in schema],
                                  schema=schema)

    return pa.RecordBatchReader.from_batches(schema, batches())


def read_gpkg_provenance(path, table: str | None = None) -> list:
    """gisvis provenance records stored in a GeoPackage (optionally for one table);
    :func:`gisvis.io.vector.read_gpkg_provenance`."""
    from gisvis.io.vector import read_gpkg_provenance as read

    return read(path, table)


def _gpkg_station_ids(path: Path, layer: str) -> set:
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        return {r[0] for r in con.execute(f'SELECT station_id FROM "{layer}"')}
    except sqlite3.DatabaseError:
        return set()
    finally:
        con.close()


def write_skymasks_gpkg(masks, path, *, layer_prefix: str = "", overwrite: bool = False,
                        append: bool = False, scale_m: float = DEFAULT_GLYPH_SCALE_M,
                        inputs=(), provenance_record: dict | None = None) -> Path:
    """Write the layers of several masks into one GeoPackage, atomically.

    Parameters
    ----------
    masks : sequence of SkyMask
        Masks sharing one CRS (the layers' native CRS).
    path : path-like
        ``.gpkg`` output.
    layer_prefix : str
        Prepended to every layer name of :data:`LAYERS`.
    overwrite : bool
        Replace an existing file.
    append : bool
        Add the stations to an existing file (its layers gain rows); a station
        id already present raises :class:`OutputExistsError`.
    scale_m : float
        Glyph scale.
    inputs : iterable of path-like
        Input files recorded (name + SHA-256) in the provenance.
    provenance_record : dict, optional
        Use this record instead of building one from the first mask.

    Returns
    -------
    pathlib.Path
    """
    from gisvis.io.vector import write_gpkg

    masks = list(masks)
    path = Path(path)
    layers = skymasks_to_geodataframes(masks, scale_m=scale_m)
    if append and path.exists():
        have = _gpkg_station_ids(path, layer_prefix + "station")
        dup = sorted(have & {m.station_id for m in masks})
        if dup:
            raise OutputExistsError(f"{path}: station(s) {', '.join(dup)} already present")
    record = provenance_record or masks[0].provenance(inputs)
    return write_gpkg(path, {layer_prefix + n: g for n, g in layers.items()},
                      overwrite=overwrite, append=append, provenance_record=record)


def write_skymasks_gpkg_streamed(mask_lists, path, *, crs, provenance_record: dict,
                                 overwrite: bool = False,
                                 scale_m: float = DEFAULT_GLYPH_SCALE_M,
                                 flush_stations: int = 2_000) -> Path:
    """Write the layers of :data:`LAYERS` for masks that arrive in lists, in bounded memory.

    The same layers as :func:`write_skymasks_gpkg`, for batches too large to
    hold at once (:func:`gisvis.batch.horizons.horizon_batch`): the
    one-row-per-station layers are appended every ``flush_stations``
    stations (each write call has a fixed cost, so few large ones), then the
    barrier points are streamed into one layer in a single GDAL session (its
    spatial index is built once at the end).  Atomic: the file appears
    complete or not at all.

    Parameters
    ----------
    mask_lists : callable
        ``mask_lists()`` returns a fresh iterable of lists of SkyMask (all in
        ``crs``); it is called twice, once per pass.  An exception it raises
        aborts the write.
    path : path-like
        ``.gpkg`` output.
    crs : pyproj.CRS or str
        CRS of the masks (the layers' native CRS).
    provenance_record : dict
        Stored in ``gpkg_metadata`` for every layer.
    overwrite : bool
        Replace an existing file.
    scale_m : float
        Glyph scale.
    flush_stations : int
        Stations buffered before an append of their station-level layers.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    EmptyInputError
        ``mask_lists()`` holds no mask.
    OutputExistsError
        ``path`` exists and ``overwrite`` is False.
    """
    from gisvis.io.vector import gpkg_writer

    path = Path(path)
    with gpkg_writer(path, overwrite=overwrite, provenance_record=provenance_record) as w:
        write_skymask_layers(w, mask_lists, LAYERS, crs=crs, scale_m=scale_m,
                             flush_stations=flush_stations)
    return path


def write_skymask_layers(writer, mask_lists, layers, *, crs,
                         scale_m: float = DEFAULT_GLYPH_SCALE_M,
                         flush_stations: int = 2_000) -> None:
    """Add the named layers of :data:`LAYERS` for masks arriving in lists to an open GeoPackage.

    The engine of :func:`write_skymasks_gpkg_streamed`, for writers that add
    other layers to the same file (the batch's compact layer): the
    one-row-per-station layers are appended every ``flush_stations``
    stations, then ``barrier_points`` is streamed in one GDAL session.

    Parameters
    ----------
    writer : gisvis.io.vector.GpkgWriter
        From :func:`gisvis.io.vector.gpkg_writer`.
    mask_lists : callable
        ``mask_lists()`` returns a fresh iterable of lists of SkyMask (all in
        ``crs``); called once per pass (twice with ``barrier_points``).
    layers : sequence of str
        A subset of :data:`LAYERS`, written in this order (``barrier_points`` last).
    crs : pyproj.CRS or str
    scale_m : float
        Glyph scale.
    flush_stations : int
        Stations buffered before an append of their station-level layers.

    Raises
    ------
    EmptyInputError
        ``mask_lists()`` holds no mask.
    ParameterError
        A layer not in :data:`LAYERS`.
    """
    from gisvis.errors import EmptyInputError

    bad = [n for n in layers if n not in LAYERS]
    if bad:
        raise ParameterError(f"unknown layer(s) {bad}; choose from {list(LAYERS)}")
    small = [n for n in LAYERS if n in layers and n != "barrier_points"]  # one row per station
    n_masks = 0
    if small:
        buf = []

        def flush():
            if buf:
                for name, gdf in skymasks_to_geodataframes(buf, scale_m=scale_m,
                                                           layers=small).items():
                    writer.write(name, gdf)
                buf.clear()
        for masks in mask_lists():
            buf.extend(masks)
            n_masks += len(masks)
            if len(buf) >= flush_stations:
                flush()
        flush()
    else:
        n_masks = sum(len(ms) for ms in mask_lists())
    if not n_masks:
        raise EmptyInputError("no sky masks to write")
    if "barrier_points" in layers:
        # The big layer in a second pass, streamed in one GDAL session.
        writer.write_arrow("barrier_points", _barrier_batches(mask_lists()),
                           geometry_type="Point Z", crs=crs)


# -- readers ---------------------------------------------------------------------------------
def sidecar_path(path) -> Path:
    """The JSON sidecar of a CSV sky mask: ``<stem>.skymask.json`` beside it."""
    path = Path(path)
    return path.with_name(path.stem + SIDECAR_SUFFIX)


def checked_read(path, build) -> "SkyMask":
    """``build()`` -> a mask read from ``path``, its values checked; every failure an
    InputFormatError naming the file.

    A file's values must be what a horizon can hold: elevations NaN or within
    [-90, 90] deg, distances NaN or finite and >= 0, obstruction coordinates NaN or
    finite (a corrupt file gives inf, 1e300 or a negative distance, which no later
    step can detect).

    Parameters
    ----------
    path : path-like
        The file, for the message.
    build : callable
        Makes the :class:`SkyMask` from the file's columns.

    Returns
    -------
    SkyMask

    Raises
    ------
    InputFormatError
        Bad values, or ``build`` failed (bad azimuths, JSON, columns...).
    """
    try:
        m = build()
    except (InputFormatError, CRSError):
        raise
    except Exception as exc:
        raise InputFormatError(f"{path}: not a readable sky mask ({exc})") from None
    sid = f" station {m.station_id!r}:" if m.station_id else ""
    checks = (("el_deg", lambda v: np.abs(v) <= 90.0, "within [-90, 90] deg"),
              ("dist_m", lambda v: np.isfinite(v) & (v >= 0.0), "finite and >= 0 m"),
              ("x_m", np.isfinite, "finite"), ("y_m", np.isfinite, "finite"),
              ("z_m", np.isfinite, "finite"))
    for name, ok, what in checks:
        v = getattr(m, name)
        with np.errstate(invalid="ignore"):
            bad = ~np.isnan(v) & ~ok(v)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise InputFormatError(f"{path}:{sid} {name} = {v[k]!r} at az {m.az_deg[k]:g} deg is not "
                                   f"{what} ({int(bad.sum())} such values; corrupt sky mask)")
    return m


def _read_csv(path: Path) -> list:
    import pandas as pd
    side = sidecar_path(path)
    if not side.exists() and path.with_suffix(".json").exists():
        side = path.with_suffix(".json")  # written by gisvis before 0.2
    if not side.exists():
        raise InputFormatError(f"{path}: sidecar {side.name} with observer/CRS/params is missing")
    try:
        meta = json.loads(side.read_text())
        if meta.get("format") != _FORMAT:
            raise ValueError("not a gisvis sky mask sidecar")
        # pandas >= 3 parses round-trip exactly by default and deprecates the option
        kw = {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}
        df = pd.read_csv(path, **kw)
        missing = [c for c in _FRAME_COLUMNS if c not in df.columns]
        if missing:
            raise ValueError(f"missing columns {missing}")
        edge = df["edge"]
        if edge.dtype != bool:
            edge = edge.astype(str).str.lower().map({"true": True, "false": False, "1": True,
                                                      "0": False})
            if edge.isna().any():
                raise ValueError("bad values in column 'edge'")
        m = checked_read(path, lambda: SkyMask(
            *(df[c].to_numpy(np.float64) for c in _FRAME_COLUMNS[:-1]),
            edge=edge.to_numpy(bool), observer=tuple(meta["observer"]),
            crs=meta.get("crs_wkt"), params=meta.get("params", {}),
            station_id=meta.get("station_id", "")))
    except (InputFormatError, ParameterError, CRSError):
        raise
    except Exception as exc:
        raise InputFormatError(f"{path}: not a readable sky mask CSV ({exc})") from None
    return [m]


def _read_gpkg(path: Path, layer_prefix: str, station_id) -> list:
    import pyogrio
    try:
        st = pyogrio.read_dataframe(path, layer=layer_prefix + "station")
        pts = pyogrio.read_dataframe(path, layer=layer_prefix + "barrier_points",
                                     read_geometry=False)
    except Exception as exc:
        raise InputFormatError(f"{path}: not a gisvis sky mask GeoPackage ({exc})") from None
    if st.empty:
        raise EmptyInputError(f"{path}: holds no sky mask (empty {layer_prefix}station layer)")
    if station_id is not None:
        st = st[st["station_id"] == str(station_id)]
        if st.empty:
            raise ParameterError(f"{path}: no station {station_id!r}")
    out = []
    groups = {k: g for k, g in pts.groupby("station_id", sort=False)}
    for _, row in st.iterrows():
        sid = row["station_id"]
        g = groups.get(sid)
        if g is None:
            raise InputFormatError(f"{path}: station {sid!r} has no barrier points")
        g = g.sort_values("az_deg")
        crs = row.get("crs_wkt") or st.crs
        out.append(checked_read(path, lambda g=g, row=row, crs=crs, sid=sid: SkyMask(
            *(g[c].to_numpy(np.float64) for c in _FRAME_COLUMNS[:-1]),
            edge=g["edge"].to_numpy(bool),
            observer=(row["obs_x_m"], row["obs_y_m"], row["obs_z_m"]),
            crs=crs, params=json.loads(row["params_json"]), station_id=sid)))
    return out


def read_full_skymasks(path, *, layer_prefix: str = "") -> list:
    """Read every sky mask stored in a ``.csv`` (+ sidecar) or full ``.gpkg`` file.

    The CSV/GeoPackage back end of :func:`gisvis.skymask.read_skymasks`, which reads
    every format (compact batch outputs and GeoParquet too) and is the one to call.

    Raises
    ------
    InputFormatError
        Missing, corrupt or foreign file (GeoJSON cannot be read back: it holds
        no per-azimuth data).
    """
    path = existing_file(path)
    ext = path.suffix.lower()
    if ext == ".csv":
        return _read_csv(path)
    if ext == ".gpkg":
        return _read_gpkg(path, layer_prefix, None)
    raise InputFormatError(f"{path}: cannot read a sky mask from {ext!r} (use .csv or .gpkg)")


def read_full_skymask(path, station_id=None, *, layer_prefix: str = "") -> SkyMask:
    """Read one sky mask written by :meth:`SkyMask.write` (``.csv`` or ``.gpkg``).

    Parameters
    ----------
    path : path-like
    station_id : str, optional
        Which station of a multi-station GeoPackage; required when it holds
        more than one.

    Returns
    -------
    SkyMask
        Equal to the mask that was written.
    """
    path = Path(path)
    if path.suffix.lower() == ".gpkg" and path.is_file():
        masks = _read_gpkg(path, layer_prefix, station_id)
    else:
        masks = read_full_skymasks(path, layer_prefix=layer_prefix)
        if station_id is not None:
            masks = [m for m in masks if m.station_id == str(station_id)]
    if not masks:
        raise InputFormatError(f"{path}: holds no sky mask"
                               + (f" for station {station_id!r}" if station_id else ""))
    if len(masks) > 1:
        ids = ", ".join(m.station_id for m in masks[:10])
        raise ParameterError(f"{path} holds {len(masks)} stations ({ids}...); pass station_id")
    return masks[0]
