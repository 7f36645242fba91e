"""Horizon (skyline) of an observer on a DSM: exact ray and sector sweeps.

This is the numeric core of the sky-mask method (paper section 2.4, the
ArcGIS *Skyline* / *Skyline Barrier* tools).

Geometry
--------
* **Surface.**  The DSM is a field of flat-topped square cells with vertical
  walls: cell ``(row, col)`` is a box of height ``dsm[row, col]``.  All
  distances are in metres (the DSM's map units), so results do not depend on
  the cell size beyond the DSM's own discretisation.
* **Observer.**  At map ``(x, y)`` in the DSM's CRS.  Its height is
  ``z = surface(x, y) + observer_height_m`` where ``surface`` interpolates
  bilinearly between cell centres (nearest value at the outer half cell;
  if a neighbour is nodata, the value of the containing cell is used).  The
  default ``observer_height_m = 1.5`` is a phone held in the hand.  An
  absolute ``z`` overrides this.  Standing on a roof is allowed and heights
  may be negative.
* **Azimuths.**  Degrees clockwise from grid north, ``k * step_deg`` for
  ``k = 0 .. 360/step_deg - 1`` (``step_deg`` must divide 360).  With
  ``north="true"`` the output azimuths are true-north multiples of the step:
  the rays are cast at grid azimuths ``k * step_deg - gamma`` where
  ``gamma`` is the meridian convergence at the observer
  (:func:`gisvis.geo.meridian_convergence`; the grid azimuth of true north
  is ``-gamma``, which the tests verify by projecting a point slightly north).
* **Ray mode** (default).  The horizon at azimuth ``az`` is the maximum
  elevation angle to any point of any cell top that the horizontal ray
  crosses within ``max_distance_m``.  Over a crossed cell the best point is
  the entry point (nearest) if the top is at or above the eye, else the exit
  point (farthest).  Cells are visited exactly, one by one (Amanatides-Woo),
  not by fixed-step sampling; a ray through a cell corner also touches the
  two side cells at the corner point, and a ray exactly along a grid line
  sees the cells on both sides (closed cells).  The DSM edge is no range
  limit for its own cells: where a ray leaves the DSM through a corner, the
  in-grid side cell at that corner counts.  The range is half-open: a cell
  touched only at exactly ``max_distance_m`` does not.  **The cells containing the
  observer are skipped** (one cell; two or four when the observer stands
  exactly on a cell edge or corner): the phone stands on them.  The
  brute-force reference (:mod:`gisvis.horizon._reference`) follows the same
  rules.
* **Sector mode** (``mode="sector"``).  The horizon at ``az`` is the maximum
  of the ray-mode horizon over all azimuths of ``[az - step/2, az + step/2]``:
  every cell inside the radius counts, so nothing thin between two rays is
  missed.  Each cell square is clipped by the sector's wedge and its nearest
  (above the eye) or farthest (below) point in the wedge is used.
  ``step_deg <= 90`` is required.
* **Barrier points.**  For each azimuth: ``el_deg``, the horizontal distance
  ``dist_m`` and the map ``x_m, y_m`` of the point that sets the horizon,
  and ``z_m`` = the top height of its cell (without the curvature drop).
  In ray mode the point lies on the ray; in sector mode it is the cell's
  nearest point in the wedge (for cells below the eye, a point at the used
  distance towards the wedge's farthest vertex).
* **Nothing seen.**  If no cell at all is crossed (e.g. a range shorter than
  the own cell), ``el_deg = -90`` and the barrier fields are NaN.  Otherwise
  ``el_deg`` is the maximum found, which is negative on a roof above
  everything around.
* **Edges.**  ``edge`` is set where the ray (sector) leaves the DSM before
  ``max_distance_m`` or meets nodata.  Nodata cells are treated as
  transparent (the ray continues beyond them).  ``edge_policy`` says what
  ``el_deg`` means there: ``"ignore"`` (default: the maximum over the cells
  seen, a lower bound; nothing is hidden since ``edge`` is always set),
  ``"zero"`` (at least 0 degrees: flat open terrain assumed beyond) or
  ``"unknown"`` (NaN).
* **Curvature.**  Off by default.  ``curvature=True`` lowers a target at
  distance ``d`` by ``d**2 / (2 R) * (1 - k)`` with ``R = 6371000 m`` and
  ``k = refraction_coeff`` (default 0.13).
* **Speed.**  Only the window within range of the stations is used
  (cropped by whole cells, so the arithmetic is unchanged).  Rays stop as
  soon as no farther cell can rise above the current maximum (exact): the
  bound is the maximum height of the cell's 32 x 32 block plus, for the
  blocks still ahead on the ray, each block's maximum height seen from its
  own nearest distance (the window's maximum height with
  ``SUFFIX_SHIFT = 0``).  On the campus sample rays stop after 154 instead
  of 228 cell widths on average; their maxima lie at 145.  If the DSM holds
  nodata, the rest of such a ray is still checked for nodata so ``edge``
  stays exact: against the list of nodata cells in range when there are at
  most 256 of them, else by scanning on.  Sector mode first evaluates the cells where each
  sector's boundary rays peak, then walks a max-height pyramid (blocks of
  2, 4, 8, ... cells) nearest first and only opens a block whose maximum
  height, at its nearest distance, could beat the maximum of a sector it
  overlaps (or whose nodata could still set a sector's ``edge``); cells that
  pass are clipped as above.  Exact ties go to the cell the plain ring walk
  would keep.  The plain kernels stay available (``_fast=False``) and the
  tests check that both agree.
* **Units.**  ``_m`` parameters and outputs are metres whatever the CRS.
  On a DSM whose CRS is in feet (international or US survey), heights are
  brought to the horizontal unit (the CRS's vertical unit when it names one,
  else the horizontal one, with a warning), the kernels run in CRS units
  (``max_distance_m`` and heights divided by metres-per-unit, curvature
  scaled), and ``dist_m``, ``z_m`` and the observer height come back in
  metres; ``x_m``/``y_m`` stay coordinates of the DSM's CRS.  A geographic
  CRS is refused (:func:`gisvis.grid.crs_units`).
* **Reuse.**  :class:`HorizonEngine` prepares a DSM once (read, +-inf
  replaced, block maxima, nodata list) for many calls; every
  public function accepts it in place of ``dsm`` and returns the same
  numbers as the one-shot call (the kernels' arithmetic does not depend on
  the window offset, and the early-exit bounds are exact).
"""

from __future__ import annotations

import dataclasses
import math
import numbers

import numpy as np
from pyproj import CRS

from gisvis._validate import finite, one_of, positive_int
from gisvis.errors import CoverageError, CRSError, GisvisWarning, NodataError, ParameterError
from gisvis.geo import meridian_convergence
from gisvis.grid import crs_units, to_crs
from gisvis.horizon import _kernels as K
from gisvis.io.raster import read_dsm

__all__ = [
    "HorizonEngine",
    "load_dsm",
    "observer_z",
    "azimuths",
    "compute_horizon",
    "compute_horizons",
    "horizon_arrays",
    "EARTH_RADIUS_M",
    "MODES",
    "EDGE_POLICIES",
    "NORTHS",
]

EARTH_RADIUS_M = 6371000.0
MODES = ("ray", "sector")
EDGE_POLICIES = ("ignore", "zero", "unknown")
NORTHS = ("grid", "true")


# --------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------

def _check_options(step_deg, max_distance_m, mode, edge_policy, north, refraction_coeff,
                   observer_height_m):
    step = finite("step_deg", step_deg, positive=True)
    n = 360.0 / step
    if step > 360 or abs(n - round(n)) > 1e-9:
        raise ParameterError(f"step_deg must divide 360, got {step_deg!r}")
    rad = finite("max_distance_m", max_distance_m, positive=True)
    one_of("mode", mode, MODES)
    if mode == "sector" and step > 90:
        raise ParameterError(f"sector mode needs step_deg <= 90, got {step_deg!r}")
    one_of("edge_policy", edge_policy, EDGE_POLICIES)
    one_of("north", north, NORTHS)
    k = finite("refraction_coeff", refraction_coeff)
    if not 0 <= k < 1:
        raise ParameterError(f"refraction_coeff must be in [0, 1), got {refraction_coeff!r}")
    finite("observer_height_m", observer_height_m)
    return step, int(round(n)), rad


def _tan_to_deg(t):
    """``degrees(atan(t))``, in place on the C-contiguous float64 array ``t``.

    ``-inf`` gives -90 (nothing seen).  Every path (station, batch, grid)
    converts through this one kernel, so they agree bit for bit.
    """
    if not t.flags.c_contiguous:
        raise ValueError("_tan_to_deg needs a C-contiguous array")
    K.tan_to_deg(t.reshape(-1))  # a view: converts t
    return t


def azimuths(step_deg: float = 1.0) -> np.ndarray:
    """Output azimuths ``0, step, ..., 360 - step`` (degrees).

    Raises
    ------
    ParameterError
        If ``step_deg`` does not divide 360.
    """
    step, n, _ = _check_options(step_deg, 1.0, "ray", "ignore", "grid", 0.13, 0.0)
    return np.arange(n) * step


def _directions(az_rad):
    """Unit east/north components; values below 1e-15 snap to 0 (so 360 == 0)."""
    de = np.sin(az_rad)
    dn = np.cos(az_rad)
    de[np.abs(de) < 1e-15] = 0.0
    dn[np.abs(dn) < 1e-15] = 0.0
    return np.ascontiguousarray(de), np.ascontiguousarray(dn)


# --------------------------------------------------------------------------
# DSM and observers
# --------------------------------------------------------------------------

def load_dsm(dsm, *, x=None, y=None, max_distance_m=None):
    """Get a DSM as ``(float64 array with NaN = nodata, Grid)``.

    :func:`gisvis.io.raster.read_dsm` (the one DSM loader), which also takes a
    :class:`HorizonEngine`.

    Parameters
    ----------
    dsm : path-like, (ndarray, Grid) or HorizonEngine
        A raster file, or an array of shape ``(grid.height, grid.width)`` and
        its :class:`~gisvis.grid.Grid`.  A :class:`HorizonEngine` gives its
        whole DSM (the engine's own array: do not modify it).
    x, y : float or array-like, optional
        Station coordinates.  With a path and ``max_distance_m``, only the
        window within ``max_distance_m`` + 1 cell of the stations is read.
    max_distance_m : float, optional

    Returns
    -------
    array : ndarray, shape (M, N), float64
    grid : Grid

    Raises
    ------
    InputFormatError
        Unreadable raster.
    ParameterError
        Array and grid shapes disagree, or bad ``max_distance_m``.
    CRSError
        A DSM whose CRS is not in metres: the pipelines that load a DSM this
        way (positioning, shadow matching) use its heights with ECEF
        coordinates, so they take metric DSMs only (the horizon functions
        convert feet themselves).
    """
    arr, grid = _load_dsm(dsm, x, y, max_distance_m, True)
    u = crs_units(grid.crs)
    if not u.metric:
        raise CRSError(f"the DSM's CRS ({grid.crs.name}) is in {u.horizontal}, not metres; "
                       "positioning and shadow matching need a metric DSM: reproject it "
                       "(e.g. gdalwarp -t_srs EPSG:<UTM zone> in.tif out.tif)")
    return arr, grid


def _load_dsm(dsm, x, y, max_distance_m, check_inf):
    """:func:`load_dsm`; ``check_inf=False`` leaves +-inf in an array input
    (the caller handles them in the window it uses)."""
    if isinstance(dsm, HorizonEngine):
        return dsm._arr, dsm.grid  # shared with the engine: callers only read it
    if max_distance_m is not None:
        finite("max_distance_m", max_distance_m, positive=True)
    return read_dsm(dsm, x=x, y=y, margin_m=max_distance_m, finite=check_inf)


def _dsm_units(grid):
    """Metres per unit of a DSM's CRS, or None when it is metric (nothing to convert)."""
    u = crs_units(grid.crs)
    if u.metric:
        return None
    if not u.vertical_given:
        import warnings
        warnings.warn(f"the DSM's CRS ({grid.crs.name}) is in {u.horizontal} and names no "
                      f"height unit: its heights are taken in {u.horizontal} too; parameters "
                      "and outputs stay in metres (give the raster a compound CRS, e.g. "
                      "EPSG:2992+6360, to say otherwise)", GisvisWarning, stacklevel=3)
    return u


def _heights_in_horizontal_units(arr, u):
    """DSM heights in the horizontal unit, so that elevation angles come out right."""
    if u.vertical_m == u.horizontal_m:
        return arr
    return np.ascontiguousarray(arr * (u.vertical_m / u.horizontal_m))


def _in_units(f, rad, observer_height_m, zs, heights):
    """Metre parameters in DSM units (metres per unit ``f``)."""
    return (rad / f, observer_height_m / f,
            None if zs is None else np.asarray(zs, float) / f,
            None if heights is None else np.asarray(heights, float) / f)


def _out_in_metres(out, f, unit_name, max_distance_m, observer_height_m):
    """``_solve``'s result (DSM units) with its lengths and heights in metres.

    The parameters given in metres are recorded as given (not round-tripped).
    """
    out["dist_m"] = out["dist_m"] * f
    out["z_m"] = out["z_m"] * f
    out["observer"] = out["observer"].copy()
    out["observer"][:, 2] *= f
    h = out["heights_m"] * f  # the default height as given, not round-tripped
    out["heights_m"] = np.where(np.isclose(h, observer_height_m, rtol=1e-12, atol=0.0),
                                float(observer_height_m), h)
    p = out["params"]
    p.update(observer_height_m=float(observer_height_m), max_distance_m=float(max_distance_m),
             res_m=float(p["res_m"]) * f, crs_unit=unit_name)
    return out


def observer_z(dsm, grid, x, y):
    """Surface height under map points: bilinear between cell centres.

    Nearest value in the outer half cell; where a bilinear neighbour is
    nodata, the containing cell's value.  NaN where the point is outside the
    grid or its containing cell is nodata.

    Parameters
    ----------
    dsm : ndarray, shape (M, N)
    grid : Grid
    x, y : array-like

    Returns
    -------
    ndarray of float
    """
    x = np.atleast_1d(np.asarray(x, float))
    y = np.atleast_1d(np.asarray(y, float))
    nrow, ncol = dsm.shape
    v, u = grid.rowcol(x, y)
    inside = grid.contains(x, y) & np.isfinite(u) & np.isfinite(v)
    u = np.where(inside, u, 0.5)
    v = np.where(inside, v, 0.5)
    cc = np.clip(np.floor(u).astype(np.int64), 0, ncol - 1)
    rc = np.clip(np.floor(v).astype(np.int64), 0, nrow - 1)
    own = dsm[rc, cc]
    fu = np.clip(u - 0.5, 0, ncol - 1)
    fv = np.clip(v - 0.5, 0, nrow - 1)
    c0 = np.minimum(np.floor(fu).astype(np.int64), max(ncol - 2, 0))
    r0 = np.minimum(np.floor(fv).astype(np.int64), max(nrow - 2, 0))
    c1 = np.minimum(c0 + 1, ncol - 1)
    r1 = np.minimum(r0 + 1, nrow - 1)
    wu = fu - c0
    wv = fv - r0
    z = ((1 - wv) * ((1 - wu) * dsm[r0, c0] + wu * dsm[r0, c1])
         + wv * ((1 - wu) * dsm[r1, c0] + wu * dsm[r1, c1]))
    z = np.where(np.isnan(z), own, z)
    return np.where(inside, z, np.nan)


# Ray-mode early exits use the maximum height of the 2**SUFFIX_SHIFT square
# blocks still ahead on each ray instead of the window's maximum (exact;
# tested).  0 turns this off (the benchmark compares both).
SUFFIX_SHIFT = 5


def _pyramid_levels(shape):
    """Pyramid depth leaving at most 8 x 8 top blocks."""
    n = 1
    while max(shape) > (8 << n):
        n += 1
    return n


def _window(arr, us, vs, valid, t_max):
    """Crop ``arr`` to the cells within ``t_max`` (+2) cells of the valid stations.

    Returns ``(window, row_offset, col_offset)``; the window is C-contiguous.
    """
    if not valid.any():
        return arr, 0, 0
    pad = t_max + 2.0
    nrow, ncol = arr.shape
    r0 = max(int(math.floor(vs[valid].min() - pad)), 0)
    r1 = min(int(math.ceil(vs[valid].max() + pad)), nrow)
    c0 = max(int(math.floor(us[valid].min() - pad)), 0)
    c1 = min(int(math.ceil(us[valid].max() + pad)), ncol)
    if (r0, c0, r1, c1) == (0, 0, nrow, ncol) or r1 <= r0 or c1 <= c0:
        return arr, 0, 0  # whole DSM, or every station far outside it
    return np.ascontiguousarray(arr[r0:r1, c0:c1]), r0, c0


def _outside(i, x, y, grid) -> str:
    """The message of an observer outside the DSM: plain numbers, and a hint if x/y look swapped."""
    x, y = float(x), float(y)
    hint = ""
    if math.isfinite(x) and math.isfinite(y) and bool(grid.contains(y, x)):
        hint = f"; x and y swapped? ({y:.3f}, {x:.3f}) lies inside"
    bounds = ", ".join(f"{float(b):.3f}" for b in grid.bounds)
    return f"observer {i} at ({x:.3f}, {y:.3f}) lies outside the DSM (bounds {bounds}){hint}"


def _stations(grid, dsm, xs, ys, zs, heights, observer_height_m, errors):
    xs = np.atleast_1d(np.asarray(xs, float)).ravel()
    ys = np.atleast_1d(np.asarray(ys, float)).ravel()
    if xs.shape != ys.shape:
        raise ParameterError(f"xs and ys differ in length ({xs.size} vs {ys.size})")
    n = xs.size
    if heights is None:
        hts = np.full(n, float(observer_height_m))
    else:
        hts = np.broadcast_to(np.asarray(heights, float), (n,)).astype(float)
        if not np.isfinite(hts).all():
            raise ParameterError("heights must be finite")
    surf = observer_z(dsm, grid, xs, ys)
    z = surf + hts
    given = np.zeros(n, bool)
    if zs is not None:
        zz = np.broadcast_to(np.asarray(zs, float), (n,))
        given = np.isfinite(zz)
        z = np.where(given, zz, z)
    inside = grid.contains(xs, ys) & np.isfinite(xs) & np.isfinite(ys)
    nodata = inside & np.isnan(surf)
    if errors == "raise":
        if not inside.all():
            i = int(np.flatnonzero(~inside)[0])
            raise CoverageError(_outside(i, xs[i], ys[i], grid))
        if nodata.any():
            i = int(np.flatnonzero(nodata)[0])
            raise NodataError(f"observer {i} at ({float(xs[i]):.3f}, {float(ys[i]):.3f}) stands "
                              "on DSM nodata")
    valid = inside & ~nodata
    z = np.where(valid, z, np.nan)
    return xs, ys, z, hts, given, valid


# --------------------------------------------------------------------------
# kernel inputs
# --------------------------------------------------------------------------

@dataclasses.dataclass
class _RayData:
    """What the ray kernels need besides the DSM and the stations."""

    sbm: np.ndarray
    sshift: int
    hmax: float
    has_nan: bool
    nan_r: np.ndarray
    nan_c: np.ndarray


_NO_CELLS = np.zeros(0, np.int64)


def _ray_data(arr, sshift):
    """Block maxima, maximum height and nodata cells of a DSM (window).

    The nodata list is always made: the kernels read an empty list with
    ``has_nan`` as "no nodata in range", so capping it would lose ``edge``
    flags (it did above 200,000 nodata cells).  Each station keeps only the
    cells in its range and scans on where more than 256 are.
    """
    return _ray_data_inf(arr, sshift)[0]


def _ray_data_inf(arr, sshift):
    """:func:`_ray_data` of ``arr`` with its +-inf cells taken as NaN (nodata).

    Returns ``(rays, n_inf)``; where ``n_inf > 0`` the caller must replace
    the +-inf cells of ``arr`` by NaN before tracing (``rays`` already
    describes that array).  With ``sshift > 0`` one pass gives the block
    maxima and per-block nodata counts, and the nodata list reads only the
    blocks that hold nodata.
    """
    n_inf = 0
    if sshift > 0:
        sbm, bcnt = K.block_prep(arr, sshift)
        hmax = float(sbm.max())
        has_nan = bool(bcnt.any())
        nan_r = nan_c = _NO_CELLS
        if has_nan:
            nan_r, nan_c, n_inf = K.block_nodata_cells(arr, sshift, bcnt)
        if hmax == -math.inf:
            hmax = 0.0  # all nodata
    else:
        if K.any_inf(arr):
            n_inf = 1
            arr = np.where(np.isfinite(arr), arr, np.nan)
        sbm = np.zeros((1, 1))
        flat = arr.ravel()
        hmax = float(np.fmax.reduce(flat))  # ignores NaN
        n_nan = int(np.count_nonzero(np.isnan(flat))) if math.isnan(float(flat.sum())) else 0
        has_nan = n_nan > 0
        if math.isnan(hmax):
            hmax = 0.0
        nan_r = nan_c = _NO_CELLS
        if has_nan:
            nan_r, nan_c = K.nan_cells(arr, n_nan)
    return _RayData(sbm, sshift, hmax, has_nan, nan_r, nan_c), n_inf


def _max_height(arr):
    """Maximum height, nodata ignored (0 if all nodata)."""
    hmax = float(np.fmax.reduce(arr.ravel()))
    return 0.0 if math.isnan(hmax) else hmax


def _band(us, vs, t_max, shape):
    """(r0, r1, c0, c1): the cells within ``t_max`` (+2) cells of the points,
    clipped to ``shape`` (the crop of :func:`_window`)."""
    pad = t_max + 2.0
    r0 = max(int(math.floor(min(vs) - pad)), 0)
    r1 = min(int(math.ceil(max(vs) + pad)), shape[0])
    c0 = max(int(math.floor(min(us) - pad)), 0)
    c1 = min(int(math.ceil(max(us) + pad)), shape[1])
    return r0, r1, c0, c1


def _observer_z_one(dsm, grid, bounds, x, y):
    """:func:`observer_z` of one point (floats; the same arithmetic)."""
    left, bottom, right, top = bounds
    if not (left <= x <= right and bottom <= y <= top):
        return math.nan
    nrow, ncol = dsm.shape
    u = (x - grid.x0) / grid.res
    v = (grid.y_top - y) / grid.res
    cc = min(max(math.floor(u), 0), ncol - 1)
    rc = min(max(math.floor(v), 0), nrow - 1)
    own = float(dsm[rc, cc])
    fu = min(max(u - 0.5, 0.0), float(ncol - 1))
    fv = min(max(v - 0.5, 0.0), float(nrow - 1))
    c0 = min(math.floor(fu), max(ncol - 2, 0))
    r0 = min(math.floor(fv), max(nrow - 2, 0))
    c1 = min(c0 + 1, ncol - 1)
    r1 = min(r0 + 1, nrow - 1)
    wu = fu - c0
    wv = fv - r0
    z = ((1 - wv) * ((1 - wu) * float(dsm[r0, c0]) + wu * float(dsm[r0, c1]))
         + wv * ((1 - wu) * float(dsm[r1, c0]) + wu * float(dsm[r1, c1])))
    return own if z != z else z


def _ray_one(arr_full, win, grid, bounds, r_off, c_off, rays, nan_near, convergence, grid_dirs,
             x, y, z, height, step, n_az, rad, edge_policy, north, curvature, refraction_coeff,
             station_id):
    """One station in ray mode on scalars: :func:`horizon_arrays` of one
    station and :func:`_masks_from_arrays` without their array bookkeeping
    (same arithmetic, same numbers).

    ``win`` is ``arr_full`` cropped at ``(r_off, c_off)``; ``nan_near(u, v,
    t_max)`` gives ``(has_nan, nan_r, nan_c)`` in window cells;
    ``convergence(xs, ys)`` and ``grid_dirs(n_az, step)`` as
    :func:`gisvis.geo.meridian_convergence` and :func:`_directions` of the grid azimuths.
    """
    from gisvis.skymask import SkyMask

    surf = _observer_z_one(arr_full, grid, bounds, x, y)
    if math.isnan(surf):
        if not (bounds[0] <= x <= bounds[2] and bounds[1] <= y <= bounds[3]):
            raise CoverageError(_outside(0, x, y, grid))
        raise NodataError(f"observer 0 at ({float(x):.3f}, {float(y):.3f}) stands on DSM nodata")
    z0 = surf + height
    given = False
    if z is not None:
        zf = float(z)
        if math.isfinite(zf):
            z0, given = zf, True
    res = float(grid.res)
    u = (x - grid.x0) / res - c_off
    v = (grid.y_top - y) / res - r_off
    t_max = rad / res
    if north == "true":
        if grid.crs is None:
            raise CRSError("north='true' needs a DSM with a CRS")
        conv = float(convergence([x], [y])[0])
        az = np.arange(n_az) * step
        de, dn = _directions(np.radians(az[None, :] - np.array([conv])[:, None]))
    else:
        conv = 0.0
        de, dn = grid_dirs(n_az, step)
    has_nan, nan_r, nan_c = nan_near(u, v, t_max)
    a = (1.0 - refraction_coeff) / (2.0 * EARTH_RADIUS_M) if curvature else 0.0
    o_tan = np.full((1, n_az), -np.inf)
    o_d = np.full((1, n_az), np.nan)
    o_e = np.full((1, n_az), np.nan)
    o_n = np.full((1, n_az), np.nan)
    o_h = np.full((1, n_az), np.nan)
    o_edge = np.zeros((1, n_az), bool)
    K.batch_rays_serial(win, np.array([u]), np.array([v]), np.array([z0]), res, de, dn,
                        np.zeros(1, np.int64), t_max, rays.hmax, a, has_nan, nan_r, nan_c,
                        rays.sbm, rays.sshift, True, o_tan, o_d, o_e,
                        o_n, o_h, o_edge)
    edge = o_edge[0]
    el = _tan_to_deg(o_tan[0])
    if edge_policy == "zero":
        el = np.where(edge, np.maximum(el, 0.0), el)
    elif edge_policy == "unknown":
        el = np.where(edge, np.nan, el)
    params = dict(observer_height_m=height, step_deg=step, max_distance_m=rad, mode="ray",
                  edge_policy=edge_policy, north=north, curvature=bool(curvature),
                  refraction_coeff=refraction_coeff, res_m=res, x=x, y=y, z=float(z0),
                  z_given=given, convergence_deg=conv)
    return SkyMask._trusted(np.arange(n_az) * step, el, o_d[0], x + o_e[0], y + o_n[0],
                            o_h[0], edge, (x, y, float(z0)), grid.crs, params,
                            str(station_id))


def _grid_directions(n_az, step):
    return _directions(np.radians(np.arange(n_az) * step)[None, :])


# --------------------------------------------------------------------------
# a DSM prepared once
# --------------------------------------------------------------------------

class HorizonEngine:
    """A DSM prepared once for many horizon computations.

    Opening the DSM, replacing +-inf by nodata, its 32 x 32 block maxima
    (the rays' exact early exit), its maximum height and the list of its nodata
    cells are made here once, instead of on every call (the pyproj objects for
    ``north="true"`` are cached per thread by :mod:`gisvis.geo`).  Pass the engine wherever a ``dsm`` is
    expected (:func:`compute_horizon`, :func:`compute_horizons`,
    :func:`horizon_arrays`, :func:`gisvis.batch.horizons.horizon_batch`), or
    call :meth:`horizon`.  Results are identical to the one-shot calls.

    Parameters
    ----------
    dsm : path-like or (ndarray, Grid)
        See :func:`load_dsm`.  A file is read whole; the engine keeps its
        own float64 copy of an array, so later changes to the caller's array
        do not reach it.

    Attributes
    ----------
    grid : Grid
    dsm : ndarray, shape (M, N), float64
        Read-only view of the engine's DSM (NaN = nodata).

    Raises
    ------
    InputFormatError
        Unreadable raster.
    ParameterError
        Array and grid shapes disagree.

    Notes
    -----
    The engine holds about 1.03 times the DSM's float64 size, plus 16 bytes
    per nodata cell.  The computations only read it, so threads may share it.

    Examples
    --------
    >>> import numpy as np
    >>> from gisvis.grid import Grid
    >>> dsm = np.zeros((100, 100)); dsm[:, 60] = 10.0        # a wall 10 m east
    >>> engine = HorizonEngine((dsm, Grid(0.0, 100.0, 1.0, 100, 100, "EPSG:28992")))
    >>> round(float(engine.horizon(50.5, 50.5, z=0.0).el_deg[90]), 3)
    46.469
    """

    def __init__(self, dsm):
        if isinstance(dsm, HorizonEngine):
            raise ParameterError("dsm is already a HorizonEngine")
        arr, grid = _load_dsm(dsm, None, None, None, True)
        self._units = _dsm_units(grid)
        if self._units is not None:
            arr = _heights_in_horizontal_units(arr, self._units)
        if isinstance(dsm, tuple) and np.shares_memory(arr, np.asarray(dsm[0])):
            arr = arr.copy()
        self._arr = arr
        self.grid = grid
        self._res = float(grid.res)
        self._bounds = tuple(float(b) for b in grid.bounds)
        self._rays = _ray_data(arr, SUFFIX_SHIFT)
        # nodata cells are listed row by row: the first one of each row
        self._nan_row0 = np.searchsorted(self._rays.nan_r, np.arange(arr.shape[0] + 1))
        self._dirs = {}

    @property
    def dsm(self) -> np.ndarray:
        v = self._arr.view()
        v.flags.writeable = False
        return v

    def __repr__(self):
        g = self.grid
        return (f"HorizonEngine({g.height} x {g.width} cells of {g.res} m, "
                f"{self._rays.nan_r.size} nodata)")

    # -- cached pieces -----------------------------------------------------------------
    def _grid_dirs(self, n_az, step):
        key = (n_az, step)
        d = self._dirs.get(key)
        if d is None:
            d = self._dirs[key] = _grid_directions(n_az, step)
        return d

    def _convergence(self, xs, ys):
        """:func:`gisvis.geo.meridian_convergence` in the DSM's CRS."""
        return meridian_convergence(self.grid.crs, xs, ys)

    def _nan_near(self, us, vs, t_max):
        """Nodata cells within reach of the points (a superset of what the
        kernels keep, :func:`gisvis.horizon._kernels.near_nan_cells`)."""
        if not isinstance(us, np.ndarray):
            us, vs = (us,), (vs,)
        rays = self._rays
        if not rays.has_nan:
            return False, _NO_CELLS, _NO_CELLS
        r0, r1, c0, c1 = _band(us, vs, t_max, self._arr.shape)
        if r1 <= r0 or c1 <= c0:
            return False, _NO_CELLS, _NO_CELLS
        i0, i1 = int(self._nan_row0[r0]), int(self._nan_row0[r1])
        rr, cc = rays.nan_r[i0:i1], rays.nan_c[i0:i1]
        keep = (cc >= c0) & (cc < c1)
        if not keep.any():
            return False, _NO_CELLS, _NO_CELLS
        return True, np.ascontiguousarray(rr[keep]), np.ascontiguousarray(cc[keep])

    # -- computations ------------------------------------------------------------------
    def horizon(self, x: float, y: float, *, z: float | None = None,
                observer_height_m: float = 1.5, step_deg: float = 1.0,
                max_distance_m: float = 300.0, mode: str = "ray", edge_policy: str = "ignore",
                north: str = "grid", curvature: bool = False, refraction_coeff: float = 0.13,
                station_id: str = ""):
        """Sky mask of one observer: :func:`compute_horizon` on this DSM.

        Parameters and errors as in :func:`compute_horizon`.

        Returns
        -------
        gisvis.skymask.SkyMask
        """
        step, n_az, rad = _check_options(step_deg, max_distance_m, mode, edge_policy, north,
                                         refraction_coeff, observer_height_m)
        scalar = (isinstance(x, numbers.Real) and isinstance(y, numbers.Real)
                  and (z is None or isinstance(z, numbers.Real)))
        if mode != "ray" or not scalar or self._units is not None:
            out = self._arrays([x], [y], None if z is None else [z], None, observer_height_m,
                               step, n_az, rad, mode, edge_policy, north, curvature,
                               refraction_coeff, "raise", False, 4096)
            return _masks_from_arrays(out, [station_id])[0]
        return _ray_one(self._arr, self._arr, self.grid, self._bounds, 0, 0, self._rays,
                        self._nan_near, self._convergence, self._grid_dirs, float(x), float(y),
                        z, float(observer_height_m), step, n_az, rad, edge_policy, north,
                        curvature, float(refraction_coeff), station_id)

    def _arrays(self, xs, ys, zs, heights, observer_height_m, step, n_az, rad, mode,
                edge_policy, north, curvature, refraction_coeff, errors, progress, chunk_size):
        """:func:`horizon_arrays` on this DSM (options already checked)."""
        arr, grid = self._arr, self.grid
        f, given_m = 1.0, (rad, observer_height_m)
        if self._units is not None:  # the kernels work in the CRS's unit
            f = self._units.horizontal_m
            rad, observer_height_m, zs, heights = _in_units(f, rad, observer_height_m, zs,
                                                            heights)
        xs, ys, z, hts, given, valid = _stations(grid, arr, xs, ys, zs, heights,
                                                 observer_height_m, errors)
        res = float(grid.res)
        us = np.where(valid, (xs - grid.x0) / res, 0.0)
        vs = np.where(valid, (grid.y_top - ys) / res, 0.0)
        if mode == "ray":
            win, r_off, c_off, pyr = arr, 0, 0, None
            rays = self._rays
            if valid.any():
                has_nan, nan_r, nan_c = self._nan_near(us[valid], vs[valid], rad / res)
            else:
                has_nan, nan_r, nan_c = False, _NO_CELLS, _NO_CELLS
            rays = dataclasses.replace(rays, has_nan=has_nan, nan_r=nan_r, nan_c=nan_c)
        else:
            # Sector mode crops the window as the one-shot call does.
            vv, uu = grid.rowcol(xs, ys)
            win, r_off, c_off = _window(arr, uu, vv, np.isfinite(uu) & np.isfinite(vv),
                                        rad / res)
            pyr = K.build_pyramid(win, _pyramid_levels(win.shape))
            rays = _RayData(None, 0, _max_height(win), False, _NO_CELLS, _NO_CELLS)
        conv = np.zeros(xs.size)
        if north == "true":
            if grid.crs is None:
                raise CRSError("north='true' needs a DSM with a CRS")
            if valid.any():
                conv[valid] = self._convergence(xs[valid], ys[valid])
        out = _solve(win, grid, xs, ys, z, hts, given, valid, conv,
                     np.where(valid, us - c_off, 0.0), np.where(valid, vs - r_off, 0.0),
                     rays, pyr, True, step, n_az, rad, mode, edge_policy, north, curvature,
                     refraction_coeff, observer_height_m, progress, chunk_size, unit_m=f)
        return out if f == 1.0 else _out_in_metres(out, f, self._units.horizontal, *given_m)


# --------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------

def horizon_arrays(dsm, xs, ys, *, zs=None, heights=None, observer_height_m: float = 1.5,
                   step_deg: float = 1.0, max_distance_m: float = 300.0, mode: str = "ray",
                   edge_policy: str = "ignore", north: str = "grid", curvature: bool = False,
                   refraction_coeff: float = 0.13, errors: str = "raise",
                   progress: bool = False, chunk_size: int = 4096, _fast: bool = True) -> dict:
    """Horizons of many stations as arrays (one parallel kernel call per chunk).

    Parameters
    ----------
    dsm : path-like, (ndarray, Grid) or HorizonEngine
        See :func:`load_dsm`; a path is read once, windowed to the stations.
        A :class:`HorizonEngine` reuses its prepared DSM (same results).
    xs, ys : array-like, shape (n,)
        Station map coordinates in the DSM's CRS.
    zs : array-like, shape (n,), optional
        Absolute observer heights; NaN entries fall back to the DSM.
    heights : array-like, shape (n,), optional
        Per-station observer heights above the surface (default
        ``observer_height_m`` for all).
    observer_height_m : float
        Height of the eye above the surface (1.5 m: a hand-held phone).
    step_deg : float
        Azimuth step; must divide 360.
    max_distance_m : float
        Range of the rays (> 0).
    mode : {"ray", "sector"}
    edge_policy : {"ignore", "zero", "unknown"}
    north : {"grid", "true"}
    curvature : bool
    refraction_coeff : float
    errors : {"raise", "mask"}
        ``"raise"``: an observer outside the DSM raises CoverageError, one on
        nodata NodataError.  ``"mask"``: such stations get NaN rows and
        ``valid = False``.
    progress : bool
        Show a tqdm bar over chunks.
    chunk_size : int
        Stations per kernel call.
    _fast : bool
        Private: ``False`` runs the plain (unpruned) kernels, kept as the
        reference path for tests and benchmarks.  Same results.

    Returns
    -------
    dict
        ``az_deg`` (n_az,); ``el_deg, dist_m, x_m, y_m, z_m`` (n, n_az)
        float64; ``edge`` (n, n_az) bool; ``observer`` (n, 3); ``valid`` (n,);
        ``convergence_deg`` (n,) (0 for grid north); ``z_given`` (n,) bool;
        ``heights_m`` (n,); ``crs``; ``params`` (dict of the options).

    Raises
    ------
    ParameterError, CoverageError, NodataError, CRSError
    """
    step, n_az, rad = _check_options(step_deg, max_distance_m, mode, edge_policy, north,
                                     refraction_coeff, observer_height_m)
    one_of("errors", errors, ("raise", "mask"))
    positive_int("chunk_size", chunk_size)
    if isinstance(dsm, HorizonEngine):
        if _fast:
            return dsm._arrays(xs, ys, zs, heights, observer_height_m, step, n_az, rad, mode,
                               edge_policy, north, curvature, refraction_coeff, errors,
                               progress, chunk_size)
        dsm = (dsm._arr, dsm.grid)
    arr, grid = _load_dsm(dsm, xs, ys, rad, not _fast)
    units, f, given_m = _dsm_units(grid), 1.0, (rad, observer_height_m)
    if units is not None:  # the kernels work in the CRS's unit
        f = units.horizontal_m
        if not isinstance(dsm, tuple):  # the window was read for metres: read it in units
            arr, grid = _load_dsm(dsm, xs, ys, rad / f, not _fast)
        arr = _heights_in_horizontal_units(arr, units)
        rad, observer_height_m, zs, heights = _in_units(f, rad, observer_height_m, zs, heights)
    rays = pyr = None
    if _fast and mode == "ray":
        arr_full, arr, r_off, c_off, rays = _crop(arr, grid, xs, ys, rad, True)
    elif _fast:
        arr_full, arr, r_off, c_off = _crop(arr, grid, xs, ys, rad)
    else:
        arr_full, r_off, c_off = arr, 0, 0
    xs, ys, z, hts, given, valid = _stations(grid, arr_full, xs, ys, zs, heights,
                                             observer_height_m, errors)
    n = xs.size
    if north == "true":
        if grid.crs is None:
            raise CRSError("north='true' needs a DSM with a CRS")
        conv = np.zeros(n)
        if valid.any():
            conv[valid] = meridian_convergence(grid.crs, xs[valid], ys[valid])
    else:
        conv = np.zeros(n)
    res = float(grid.res)
    us = np.where(valid, (xs - grid.x0) / res, 0.0)
    vs = np.where(valid, (grid.y_top - ys) / res, 0.0)
    if _fast:
        # Only the window within range of the stations matters (``arr`` is
        # already cropped to it); shifting by whole cells keeps every ray's
        # arithmetic exact.
        us = np.where(valid, us - c_off, 0.0)
        vs = np.where(valid, vs - r_off, 0.0)
        if mode == "sector":
            pyr = K.build_pyramid(arr, _pyramid_levels(arr.shape))
            rays = _RayData(None, 0, _max_height(arr), False, _NO_CELLS, _NO_CELLS)
    else:
        hmax = float(arr.max())
        has_nan = math.isnan(hmax)
        nan_r = nan_c = _NO_CELLS
        if has_nan:
            nan_mask = np.isnan(arr)
            hmax = float(np.nanmax(arr)) if not nan_mask.all() else 0.0
            nan_r, nan_c = (np.ascontiguousarray(v, dtype=np.int64)
                            for v in np.nonzero(nan_mask))
        rays = _RayData(np.zeros((1, 1)), 0, hmax, has_nan, nan_r, nan_c)
    out = _solve(arr, grid, xs, ys, z, hts, given, valid, conv, us, vs, rays, pyr, _fast,
                 step, n_az, rad, mode, edge_policy, north, curvature, refraction_coeff,
                 observer_height_m, progress, chunk_size, unit_m=f)
    return out if f == 1.0 else _out_in_metres(out, f, units.horizontal, *given_m)


def _crop(arr, grid, xs, ys, rad, ray_data=False):
    """``(arr_full, window, r_off, c_off)``: the window within ``rad`` of the
    stations, +-inf replaced by NaN there (they only matter there).

    With ``ray_data`` also the window's :func:`_ray_data` (its first pass
    finds the +-inf cells, so there is no separate check).
    """
    arr_full = arr
    xa = np.atleast_1d(np.asarray(xs, float)).ravel()
    ya = np.atleast_1d(np.asarray(ys, float)).ravel()
    r_off = c_off = 0
    if xa.shape == ya.shape:  # else _stations raises
        vv, uu = grid.rowcol(xa, ya)
        ok = np.isfinite(uu) & np.isfinite(vv)
        arr, r_off, c_off = _window(arr, uu, vv, ok, rad / float(grid.res))
    rays = None
    if ray_data:
        rays, n_inf = _ray_data_inf(arr, SUFFIX_SHIFT)
        has_inf = n_inf > 0
    else:
        has_inf = K.any_inf(arr)
    if has_inf:
        arr = np.where(np.isfinite(arr), arr, np.nan)
        if r_off == 0 and c_off == 0 and arr.shape == arr_full.shape:
            arr_full = arr
        else:
            arr_full = arr_full.copy()
            arr_full[r_off:r_off + arr.shape[0], c_off:c_off + arr.shape[1]] = arr
    if ray_data:
        return arr_full, arr, r_off, c_off, rays
    return arr_full, arr, r_off, c_off


def _solve(arr, grid, xs, ys, z, hts, given, valid, conv, us, vs, rays, pyr, fast, step, n_az,
           rad, mode, edge_policy, north, curvature, refraction_coeff, observer_height_m,
           progress, chunk_size, unit_m=1.0):
    """Run the kernels over ``arr`` (window coordinates ``us, vs``) and pack the result.

    Lengths are in the DSM's unit (``unit_m`` metres each; the Earth radius too).
    """
    n = xs.size
    az = np.arange(n_az) * step
    a = (1.0 - refraction_coeff) / (2.0 * EARTH_RADIUS_M / unit_m) if curvature else 0.0
    res = float(grid.res)
    o_tan = np.full((n, n_az), -np.inf)
    o_d = np.full((n, n_az), np.nan)
    o_e = np.full((n, n_az), np.nan)
    o_n = np.full((n, n_az), np.nan)
    o_h = np.full((n, n_az), np.nan)
    o_edge = np.zeros((n, n_az), bool)
    if mode == "ray":
        if north == "true":
            de, dn = _directions(np.radians(az[None, :] - conv[:, None]))
            idx = np.arange(n, dtype=np.int64)
        else:
            de, dn = _directions(np.radians(az)[None, :])
            idx = np.zeros(n, np.int64)

    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=n, unit="station", desc="horizons")
    try:
        for s in range(0, n, chunk_size):
            e = min(s + chunk_size, n)
            sl = slice(s, e)
            zc = np.ascontiguousarray(z[sl])
            if mode == "ray":
                # A parallel launch costs more than a few stations' rays.
                kern = K.batch_rays if e - s >= 8 else K.batch_rays_serial
                kern(arr, us[sl].copy(), vs[sl].copy(), zc, res, de, dn,
                     np.ascontiguousarray(idx[sl]), rad / res, rays.hmax, a, rays.has_nan,
                     rays.nan_r, rays.nan_c, rays.sbm, rays.sshift,
                     bool(fast), o_tan[sl], o_d[sl], o_e[sl], o_n[sl], o_h[sl], o_edge[sl])
            elif fast:
                kern = K.batch_sectors_fast if e - s >= 8 else K.batch_sectors_fast_serial
                kern(arr, pyr[0], pyr[1], pyr[2], pyr[3], pyr[4], us[sl].copy(),
                     vs[sl].copy(), zc, res, np.radians(-conv[sl]), math.radians(step), n_az,
                     rad, rays.hmax, a, o_tan[sl], o_d[sl], o_e[sl], o_n[sl], o_h[sl],
                     o_edge[sl])
            else:
                K.batch_sectors(arr, us[sl].copy(), vs[sl].copy(), zc, res,
                                np.radians(-conv[sl]), math.radians(step), n_az, rad,
                                rays.hmax, a, rays.has_nan, o_tan[sl], o_d[sl], o_e[sl],
                                o_n[sl], o_h[sl], o_edge[sl])
            if bar is not None:
                bar.update(e - s)
    finally:
        if bar is not None:
            bar.close()

    el = _tan_to_deg(o_tan)  # o_tan is ours: converted in place
    if edge_policy == "zero":
        el = np.where(o_edge, np.maximum(el, 0.0), el)
    elif edge_policy == "unknown":
        el = np.where(o_edge, np.nan, el)
    el[~valid] = np.nan
    observer = np.column_stack([xs, ys, z])
    params = dict(observer_height_m=float(observer_height_m), step_deg=step,
                  max_distance_m=rad, mode=mode, edge_policy=edge_policy, north=north,
                  curvature=bool(curvature), refraction_coeff=float(refraction_coeff),
                  res_m=res)
    return dict(az_deg=az, el_deg=el, dist_m=o_d, x_m=xs[:, None] + o_e,
                y_m=ys[:, None] + o_n, z_m=o_h, edge=o_edge, observer=observer, valid=valid,
                convergence_deg=conv, z_given=given, heights_m=hts, crs=grid.crs,
                params=params)


def _masks_from_arrays(out, station_ids):
    from gisvis.skymask import SkyMask

    masks = []
    crs = out["crs"]
    if crs is not None and not isinstance(crs, CRS):
        crs = to_crs(crs)
    obs = out["observer"].tolist()
    z_given = out["z_given"].tolist()
    heights = out["heights_m"].tolist()
    conv = out["convergence_deg"].tolist()
    for i in range(out["el_deg"].shape[0]):
        x, y, z = (float(v) for v in obs[i])
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            # (only with errors="mask"): let SkyMask's checks speak
            p = dict(out["params"], x=x, y=y, z=z, z_given=bool(z_given[i]),
                     observer_height_m=float(heights[i]), convergence_deg=float(conv[i]))
            masks.append(SkyMask(out["az_deg"], out["el_deg"][i], out["dist_m"][i],
                                 out["x_m"][i], out["y_m"][i], out["z_m"][i], out["edge"][i],
                                 (x, y, z), crs, p, str(station_ids[i])))
            continue
        p = dict(out["params"])
        p.update(x=x, y=y, z=z, z_given=bool(z_given[i]), observer_height_m=float(heights[i]),
                 convergence_deg=float(conv[i]))
        # The engine's arrays are valid by construction: skip SkyMask's checks.
        masks.append(SkyMask._trusted(out["az_deg"].copy(), out["el_deg"][i].copy(),
                                      out["dist_m"][i].copy(), out["x_m"][i].copy(),
                                      out["y_m"][i].copy(), out["z_m"][i].copy(),
                                      out["edge"][i].copy(), (x, y, z), crs, p,
                                      str(station_ids[i])))
    return masks


def compute_horizons(dsm, xs, ys, *, zs=None, heights=None, station_ids=None,
                     observer_height_m: float = 1.5, step_deg: float = 1.0,
                     max_distance_m: float = 300.0, mode: str = "ray",
                     edge_policy: str = "ignore", north: str = "grid",
                     curvature: bool = False, refraction_coeff: float = 0.13,
                     progress: bool = False) -> list:
    """Sky masks of many stations (see :func:`horizon_arrays` for the options).

    Parameters
    ----------
    dsm : path-like, (ndarray, Grid) or HorizonEngine
    station_ids : sequence of str, optional
        One id per station (default ``"0", "1", ...``).

    Returns
    -------
    list of gisvis.skymask.SkyMask
    """
    out = horizon_arrays(dsm, xs, ys, zs=zs, heights=heights,
                         observer_height_m=observer_height_m, step_deg=step_deg,
                         max_distance_m=max_distance_m, mode=mode, edge_policy=edge_policy,
                         north=north, curvature=curvature, refraction_coeff=refraction_coeff,
                         errors="raise", progress=progress)
    n = out["el_deg"].shape[0]
    if station_ids is None:
        station_ids = [str(i) for i in range(n)]
    elif len(station_ids) != n:
        raise ParameterError(f"{len(station_ids)} station_ids for {n} stations")
    return _masks_from_arrays(out, station_ids)


def compute_horizon(dsm, x: float, y: float, *, z: float | None = None,
                    observer_height_m: float = 1.5, step_deg: float = 1.0,
                    max_distance_m: float = 300.0, mode: str = "ray",
                    edge_policy: str = "ignore", north: str = "grid", curvature: bool = False,
                    refraction_coeff: float = 0.13, station_id: str = ""):
    """Sky mask (horizon and barrier points) of one observer.

    Parameters
    ----------
    dsm : path-like, (ndarray, Grid) or HorizonEngine
        Surface model; see :func:`load_dsm`.  For many calls on one DSM,
        open it once as a :class:`HorizonEngine` (same results, without
        re-reading and re-preparing the DSM each time).
    x, y : float
        Observer map coordinates in the DSM's CRS.
    z : float, optional
        Absolute eye height; default DSM surface + ``observer_height_m``.
    observer_height_m : float
        Eye above the surface (1.5 m: a hand-held phone).
    step_deg : float
        Azimuth step, dividing 360 (default 1 -> 360 azimuths).
    max_distance_m : float
        Range (> 0, default 300 m).
    mode : {"ray", "sector"}
        Exact single rays, or the maximum over each azimuth's sector.
    edge_policy : {"ignore", "zero", "unknown"}
        Meaning of ``el_deg`` where ``edge`` is set (see module docstring).
    north : {"grid", "true"}
        Azimuth reference.
    curvature : bool
        Apply Earth curvature and refraction.
    refraction_coeff : float
        Refraction coefficient ``k`` in ``[0, 1)``.
    station_id : str

    Returns
    -------
    gisvis.skymask.SkyMask
        ``params`` holds every option plus the observer ``x, y, z``.

    Raises
    ------
    CoverageError
        The observer is outside the DSM.
    NodataError
        The DSM is nodata under the observer.
    ParameterError
        Bad step, distance, mode, policy or north.

    Examples
    --------
    >>> import numpy as np
    >>> from gisvis.grid import Grid
    >>> dsm = np.zeros((100, 100)); dsm[:, 60] = 10.0        # a wall 10 m east
    >>> g = Grid(0.0, 100.0, 1.0, 100, 100, "EPSG:28992")
    >>> m = compute_horizon((dsm, g), 50.5, 50.5, z=0.0)
    >>> round(float(m.el_deg[90]), 3)                          # atan(10 / 9.5)
    46.469
    """
    if isinstance(dsm, HorizonEngine):
        return dsm.horizon(x, y, z=z, observer_height_m=observer_height_m, step_deg=step_deg,
                           max_distance_m=max_distance_m, mode=mode, edge_policy=edge_policy,
                           north=north, curvature=curvature,
                           refraction_coeff=refraction_coeff, station_id=station_id)
    if (mode == "ray" and isinstance(x, numbers.Real) and isinstance(y, numbers.Real)
            and (z is None or isinstance(z, numbers.Real))):
        # horizon_arrays of one station, on scalars
        step, n_az, rad = _check_options(step_deg, max_distance_m, mode, edge_policy, north,
                                         refraction_coeff, observer_height_m)
        arr, grid = _load_dsm(dsm, [x], [y], rad, False)
        if not crs_units(grid.crs).metric:  # the array path converts the units
            return _masks_from_arrays(horizon_arrays(
                dsm, [x], [y], zs=None if z is None else [z],
                observer_height_m=observer_height_m, step_deg=step_deg,
                max_distance_m=max_distance_m, mode=mode, edge_policy=edge_policy, north=north,
                curvature=curvature, refraction_coeff=refraction_coeff, errors="raise"),
                [station_id])[0]
        arr_full, win, r_off, c_off, rays = _crop(arr, grid, [x], [y], rad, True)
        return _ray_one(arr_full, win, grid, tuple(float(b) for b in grid.bounds), r_off,
                        c_off, rays, lambda u, v, t: (rays.has_nan, rays.nan_r, rays.nan_c),
                        lambda xs, ys: meridian_convergence(grid.crs, xs, ys),
                        _grid_directions, float(x), float(y), z, float(observer_height_m),
                        step, n_az, rad, edge_policy, north, curvature, float(refraction_coeff),
                        station_id)
    out = horizon_arrays(dsm, [x], [y], zs=None if z is None else [z],
                         observer_height_m=observer_height_m, step_deg=step_deg,
                         max_distance_m=max_distance_m, mode=mode, edge_policy=edge_policy,
                         north=north, curvature=curvature, refraction_coeff=refraction_coeff,
                         errors="raise")
    return _masks_from_arrays(out, [station_id])[0]
