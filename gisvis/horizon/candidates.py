"""Horizons on a dense grid of candidate positions around a station.

Shadow matching scores candidate positions around the phone's own fix, so
thousands of nearby horizons are needed at once.  Nodes are placed on DSM
cell centres with a spacing that is a whole number of cells, so every node
sees the grid from the same sub-cell offset: for each azimuth the list of
cells a ray crosses (column/row offsets and entry/exit distances) is the
same for all nodes, and a node's horizon is a gather over that shared table.
Neighbouring nodes see nearly the same horizon, so each node's ray is seeded
with the better of two cells of its own ray, at the table entries of its
left and upper neighbours' obstructions, and
block bounds (shared per tile of nodes, and per node from maxima over the
smallest of a few rectangles that holds each chunk's cells) then skip nearly
all of the table (:func:`._kernels.grid_rays_seeded`).  The result equals
:func:`gisvis.horizon.sweep.compute_horizon` in ray mode at each node, bit
for bit (sector mode runs the per-station sector kernel on every node).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np

from gisvis._validate import finite as _finite
from gisvis._validate import one_of
from gisvis.errors import ClippedWarning, CoverageError, CRSError, ParameterError
from gisvis.geo import grid_to_true_az, meridian_convergence, true_to_grid_az
from gisvis.io.raster import open_raster_grid, read_dsm
from gisvis.provenance import atomic_output
from gisvis.horizon import _kernels as K
from gisvis.horizon.sweep import (
    EARTH_RADIUS_M,
    NORTHS,
    _check_options,
    _directions,
    _tan_to_deg,
    horizon_arrays,
    load_dsm,
    observer_z,
)

__all__ = ["HorizonGrid", "horizon_grid", "candidate_horizons", "horizon_azimuth"]

TILE = 8  # nodes per tile side for the shared chunk bounds


@dataclass
class HorizonGrid:
    """Horizons of a regular grid of candidate observer positions.

    Attributes
    ----------
    xs : ndarray, shape (nx,)
        Node x coordinates (west to east).
    ys : ndarray, shape (ny,)
        Node y coordinates (north to south, like raster rows).
    az_deg : ndarray, shape (n_az,)
    el_deg : ndarray, shape (ny, nx, n_az)
        Horizon elevation (NaN at invalid nodes and per ``edge_policy``).
    dist_m : ndarray, shape (ny, nx, n_az)
    edge : ndarray of bool, shape (ny, nx, n_az)
    z_m : ndarray, shape (ny, nx)
        Observer eye height of each node.
    valid : ndarray of bool, shape (ny, nx)
        False where the node is outside the DSM or on nodata.
    params : dict
    crs : pyproj.CRS or None
    """

    xs: np.ndarray
    ys: np.ndarray
    az_deg: np.ndarray
    el_deg: np.ndarray
    dist_m: np.ndarray
    edge: np.ndarray
    z_m: np.ndarray
    valid: np.ndarray
    params: dict = field(default_factory=dict)
    crs: object = None

    def save(self, path, *, overwrite: bool = False) -> Path:
        """Write to ``.npz`` (always available) or ``.nc`` (needs xarray + netCDF).

        Parameters
        ----------
        path : path-like
            Output; the suffix picks the format.
        overwrite : bool
            Replace an existing file.

        Returns
        -------
        pathlib.Path
        """
        import json

        path = Path(path)
        crs_wkt = "" if self.crs is None else self.crs.to_wkt()
        if path.suffix == ".nc":
            try:
                import xarray as xr
            except ImportError as exc:  # optional engine
                raise ParameterError(f"writing .nc needs xarray and netCDF4 ({exc}); "
                                     f"use a .npz path") from None
            ds = xr.Dataset(
                dict(el_deg=(("y", "x", "az"), self.el_deg), dist_m=(("y", "x", "az"), self.dist_m),
                     edge=(("y", "x", "az"), self.edge.astype(np.int8)),
                     z_m=(("y", "x"), self.z_m), valid=(("y", "x"), self.valid.astype(np.int8))),
                coords=dict(x=self.xs, y=self.ys, az=self.az_deg),
                attrs=dict(params=json.dumps(self.params, default=str), crs_wkt=crs_wkt))
            with atomic_output(path, overwrite) as tmp:
                ds.to_netcdf(tmp)
            return path
        if path.suffix != ".npz":
            raise ParameterError(f"unsupported suffix {path.suffix!r} (use .npz or .nc)")
        with atomic_output(path, overwrite) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, xs=self.xs, ys=self.ys, az_deg=self.az_deg,
                                    el_deg=self.el_deg, dist_m=self.dist_m, edge=self.edge,
                                    z_m=self.z_m, valid=self.valid,
                                    params=np.array(json.dumps(self.params, default=str)),
                                    crs_wkt=np.array(crs_wkt))
        return path

    @classmethod
    def load(cls, path) -> "HorizonGrid":
        """Read a grid written by :meth:`save` (``.npz``)."""
        import json

        from gisvis.grid import to_crs

        with np.load(path, allow_pickle=False) as f:
            wkt = str(f["crs_wkt"])
            return cls(xs=f["xs"], ys=f["ys"], az_deg=f["az_deg"], el_deg=f["el_deg"],
                       dist_m=f["dist_m"], edge=f["edge"], z_m=f["z_m"], valid=f["valid"],
                       params=json.loads(str(f["params"])), crs=to_crs(wkt) if wkt else None)


def horizon_grid(dsm, x: float, y: float, *, half_width_m: float = 30.0, spacing_m: float = 1.0,
                 observer_height_m: float = 1.5, step_deg: float = 1.0,
                 max_distance_m: float = 300.0, mode: str = "ray", edge_policy: str = "ignore",
                 north: str = "grid", curvature: bool = False,
                 refraction_coeff: float = 0.13, _fast: bool = True) -> HorizonGrid:
    """Horizons of every node of a square candidate grid centred near ``(x, y)``.

    Parameters
    ----------
    dsm : path-like or (ndarray, Grid)
        Surface model (see :func:`gisvis.horizon.sweep.load_dsm`).
    x, y : float
        Centre; snapped to the centre of the DSM cell containing it.
    half_width_m : float
        Nodes at offsets ``k * spacing_m`` with ``|k * spacing_m| <= half_width_m``.
    spacing_m : float
        Node spacing; a positive whole multiple of the DSM cell size.
    observer_height_m, step_deg, max_distance_m, mode, edge_policy, north, curvature, \
refraction_coeff
        As in :func:`gisvis.horizon.sweep.compute_horizon`.  With
        ``north="true"`` the meridian convergence of the centre node is used
        for all nodes (it varies by ~1e-3 degrees per 100 m east-west).
    _fast : bool
        Private: ``False`` runs the plain kernels (reference path for tests
        and benchmarks).  Same results.

    Returns
    -------
    HorizonGrid

    Raises
    ------
    CoverageError
        The centre lies outside the DSM.
    ParameterError
        Bad spacing/half width or options.
    """
    step, n_az, rad = _check_options(step_deg, max_distance_m, mode, edge_policy, north,
                                     refraction_coeff, observer_height_m)
    hw = _finite("half_width_m", half_width_m, nonneg=True)
    sp = _finite("spacing_m", spacing_m, positive=True)
    x = _finite("x", x)
    y = _finite("y", y)
    pad = hw + rad
    arr, grid = load_dsm(dsm, x=[x - hw, x + hw], y=[y - hw, y + hw], max_distance_m=rad)
    res = float(grid.res)
    ratio = sp / res
    step_cells = int(round(ratio))
    if step_cells < 1 or abs(ratio - step_cells) > 1e-6:
        raise ParameterError(f"spacing_m ({sp}) must be a whole multiple of the DSM cell "
                             f"size ({res})")
    if not bool(grid.contains(x, y)):
        raise CoverageError(f"grid centre ({x!r}, {y!r}) lies outside the DSM")
    nrow, ncol = arr.shape
    v, u = grid.rowcol(x, y)
    rc = min(max(int(math.floor(v)), 0), nrow - 1)
    cc = min(max(int(math.floor(u)), 0), ncol - 1)
    nk = int(math.floor(hw / sp + 1e-9))
    ks = np.arange(-nk, nk + 1)
    cols = cc + ks * step_cells
    rows = rc + ks * step_cells
    xs = grid.x0 + (cols + 0.5) * res
    ys = grid.y_top - (rows + 0.5) * res
    rr, cg = np.meshgrid(rows, cols, indexing="ij")
    xx, yy = np.meshgrid(xs, ys)
    inside = (rr >= 0) & (rr < nrow) & (cg >= 0) & (cg < ncol)
    z = observer_z(arr, grid, xx.ravel(), yy.ravel()).reshape(xx.shape) + observer_height_m
    valid = inside & np.isfinite(z)
    z = np.where(valid, z, np.nan)
    params = dict(observer_height_m=float(observer_height_m), step_deg=step,
                  max_distance_m=rad, mode=mode, edge_policy=edge_policy, north=north,
                  curvature=bool(curvature), refraction_coeff=float(refraction_coeff),
                  res_m=res, half_width_m=hw, spacing_m=sp, x=x, y=y, pad_m=pad)
    az = np.arange(n_az) * step
    shape = (len(ys), len(xs), n_az)

    conv = 0.0
    if north == "true":
        if grid.crs is None:
            raise CRSError("north='true' needs a DSM with a CRS")
        conv = float(meridian_convergence(grid.crs, [xs[nk]], [ys[nk]])[0])
    params["convergence_deg"] = conv

    if mode == "sector":
        out = horizon_arrays((arr, grid), xx.ravel(), yy.ravel(), zs=z.ravel(),
                             observer_height_m=observer_height_m, step_deg=step,
                             max_distance_m=rad, mode="sector", edge_policy=edge_policy,
                             north=north, curvature=curvature,
                             refraction_coeff=refraction_coeff, errors="mask", _fast=_fast)
        el = out["el_deg"].reshape(shape)
        dist = out["dist_m"].reshape(shape)
        edge = out["edge"].reshape(shape)
    else:
        de, dn = _directions(np.radians(az - conv))
        t_max = rad / res
        a = (1.0 - refraction_coeff) / (2.0 * EARTH_RADIUS_M) if curvature else 0.0
        el, o_d, o_edge = _grid_ray_mode(arr, rows, cols, rr, cg, z, res, de, dn, t_max, a,
                                         step_cells, _fast)
        bad = ~valid.ravel()
        if bad.any():  # NaN stays NaN through the edge policies below
            el[bad] = np.nan
            o_d[bad] = np.nan
            o_edge[bad] = False
        if edge_policy == "zero":
            el = np.where(o_edge, np.maximum(el, 0.0), el)
        elif edge_policy == "unknown":
            el = np.where(o_edge, np.nan, el)
        el = el.reshape(shape)
        dist = o_d.reshape(shape)
        edge = o_edge.reshape(shape)
    return HorizonGrid(xs=xs, ys=ys, az_deg=az, el_deg=el, dist_m=dist, edge=edge, z_m=z,
                       valid=valid, params=params, crs=grid.crs)


def _grid_ray_mode(arr, rows, cols, rr, cg, z, res, de, dn, t_max, a, step_cells, fast):
    """Ray-mode kernels on the node grid; returns ``(el_deg, dist_m, edge)``,
    shape ``(ny * nx, n_az)``, filled at valid nodes (finite ``z``).

    ``fast``: True -> :func:`._kernels.grid_rays_seeded`; False -> the plain
    gather :func:`._kernels.grid_rays` (reference).  Same results.
    """
    nrow, ncol = arr.shape
    ny, nx = z.shape
    n_az = de.size
    start, dcol, drow, tin, tout = K.build_offset_table(de, dn, t_max)
    if not fast:
        has_nan = bool(np.isnan(arr).any())
        hmax = float(np.nanmax(arr)) if not np.isnan(arr).all() else -np.inf
        zf = z.ravel().copy()
        # Nodes outside the DSM carry a NaN z and are skipped; clip their cell.
        r = np.clip(rr.ravel(), 0, nrow - 1).astype(np.int64)
        c = np.clip(cg.ravel(), 0, ncol - 1).astype(np.int64)
        o_tan = np.empty((zf.size, n_az))
        o_d = np.empty((zf.size, n_az))
        o_edge = np.empty((zf.size, n_az), bool)
        K.grid_rays(arr, r, c, zf, res, de, dn, start, dcol, drow, tin, tout, t_max, hmax, a,
                    has_nan, o_tan, o_d, o_edge)
        return _tan_to_deg(o_tan), o_d, o_edge  # in place: o_tan is ours
    # Only cells within range of the nodes matter: crop (whole-cell shifts
    # keep the arithmetic exact).
    pad = int(math.ceil(t_max)) + 2
    r_lo = max(int(rows.min()) - pad, 0)
    r_hi = min(int(rows.max()) + pad + 1, nrow)
    c_lo = max(int(cols.min()) - pad, 0)
    c_hi = min(int(cols.max()) + pad + 1, ncol)
    sub = np.ascontiguousarray(arr[r_lo:r_hi, c_lo:c_hi])
    nodata = np.isnan(sub)
    has_nan = bool(nodata.any())
    tile_cells = (TILE - 1) * step_cells + 1
    # Tile and per-node chunk bounds, in a frame padded with NaN (ignored) so
    # that every chunk box of a ray still in range lies inside the arrays:
    # the pad is the side of a chunk's tile box, so any that reaches into the
    # DSM fits.
    wbox = tile_cells + K.GRID_CHUNK
    cstart, cbr, cbc, csh = K.chunk_boxes(start, drow, dcol)
    used, csh = np.unique(csh, return_inverse=True)  # windows only for shapes in use
    win = K.window_max_shapes(sub, wbox, np.vstack([K.GRID_SHAPES[used], [(wbox, wbox)]]))
    wsh, wt = win[:-1], win[-1]
    if has_nan:
        wn = K.window_max_shapes(nodata.astype(np.float64), wbox,
                                 np.array([(wbox, wbox)], np.int64))[0]
    else:
        wn = np.zeros((1, 1), np.float32)  # not read
    # Thread t of T gets azimuths t, t + T, ...: every share mixes directions.
    n_thr = max(1, min(numba.get_num_threads(), n_az))
    az_order = np.concatenate([np.arange(t, n_az, n_thr) for t in range(n_thr)])
    # Azimuth-major in the kernel (contiguous writes per azimuth), node-major out.
    a_tan = np.empty((n_az, ny, nx))
    a_d = np.empty((n_az, ny, nx))
    a_edge = np.empty((n_az, ny, nx), bool)
    K.grid_rays_seeded(sub, wt, wn, wsh, wbox, TILE, tile_cells, (rows - r_lo).astype(np.int64),
                       (cols - c_lo).astype(np.int64), np.ascontiguousarray(z), res, de, dn,
                       start, dcol, drow, tin, tout, cstart, cbr, cbc,
                       csh.astype(np.int64).ravel(), t_max, a, has_nan,
                       az_order.astype(np.int64), a_tan, a_d, a_edge)
    el = np.empty((ny * nx, n_az))
    o_d = np.empty((ny * nx, n_az))
    o_edge = np.empty((ny * nx, n_az), bool)
    K.az_to_node_major(a_tan.reshape(n_az, -1), a_d.reshape(n_az, -1), a_edge.reshape(n_az, -1),
                       el, o_d, o_edge)
    return el, o_d, o_edge


# --------------------------------------------------------------------------- clipped grids

_BLOCK_M = 5.0  # block side of the low-percentile ground estimate
_BLOCK_PCT = 10.0


def horizon_azimuth(az_deg, obs_north, horizon_north, crs, x, y):
    """Satellite azimuths in the horizon's north reference.

    ``add_el_az`` gives true azimuths; horizons are grid-north by default.
    The turn is :func:`gisvis.geo.true_to_grid_az` (or its inverse) at
    ``(x, y)``; the convergence varies by ~1e-3 deg across a 100 m grid.
    """
    one_of("obs_north", obs_north, NORTHS)
    az = np.asarray(az_deg, dtype=np.float64)
    if obs_north == horizon_north:
        return az
    if crs is None:
        raise CRSError("converting true to grid azimuths needs a DSM with a CRS "
                       "(or pass obs_north='grid')")
    if obs_north == "true":
        return true_to_grid_az(az, crs, x, y)
    return grid_to_true_az(az, crs, x, y)


def _dsm_grid(dsm):
    """The DSM's :class:`~gisvis.grid.Grid` without reading a file's cells."""
    if isinstance(dsm, tuple):
        return read_dsm(dsm)[1]
    return open_raster_grid(dsm)[0]


def _ground_at(dsm, dtm, xs, ys, window_m):
    """Ground height under each node (DTM, or the blocked low-percentile estimate)."""
    from scipy.ndimage import minimum_filter

    xx, yy = np.meshgrid(xs, ys)
    if dtm is not None:
        arr, g = load_dsm(dtm, x=[xs.min(), xs.max()], y=[ys.min(), ys.max()],
                          max_distance_m=1.0)
        return observer_z(arr, g, xx.ravel(), yy.ravel()).reshape(xx.shape)
    arr, g = load_dsm(dsm, x=[xs.min(), xs.max()], y=[ys.min(), ys.max()],
                      max_distance_m=window_m + _BLOCK_M)
    b = max(int(round(_BLOCK_M / g.res)), 1)
    nr, nc = -(-arr.shape[0] // b), -(-arr.shape[1] // b)
    pad = np.full((nr * b, nc * b), np.nan)
    pad[:arr.shape[0], :arr.shape[1]] = arr
    blocks = pad.reshape(nr, b, nc, b).transpose(0, 2, 1, 3).reshape(nr, nc, b * b)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN blocks
        low = np.nanpercentile(blocks, _BLOCK_PCT, axis=2)
    low = np.where(np.isfinite(low), low, np.inf)
    w = 2 * int(math.ceil(window_m / (b * g.res))) + 1
    gmin = minimum_filter(low, size=w, mode="nearest")
    r, c = g.rowcol(xx, yy)
    br = np.clip(np.floor(r).astype(np.int64) // b, 0, nr - 1)
    bc = np.clip(np.floor(c).astype(np.int64) // b, 0, nc - 1)
    out = gmin[br, bc]
    return np.where(np.isfinite(out), out, np.nan)


def candidate_horizons(dsm, x, y, *, half_width_m: float = 30.0, spacing_m: float = 1.0,
                       dtm=None, building_height_m: float = 2.0, ground_window_m: float = 40.0,
                       **horizon_kwargs):
    """Horizons of the candidate grid, clipped to the DSM, with building nodes flagged.

    Parameters
    ----------
    dsm : path-like or (ndarray, Grid)
    x, y : float
        Grid centre (snapped to the DSM cell centre containing it).
    half_width_m, spacing_m : float
        See :func:`gisvis.horizon.candidates.horizon_grid`.
    dtm : path-like or (ndarray, Grid), optional
        Bare-ground model for the building test (default: estimated).
    building_height_m : float
        A node whose DSM is more than this above the ground is dropped.
    ground_window_m : float
        Half width of the ground-estimate neighbourhood.
    **horizon_kwargs
        ``observer_height_m, step_deg, max_distance_m, mode, edge_policy,
        north, curvature, refraction_coeff`` for ``horizon_grid``.

    Returns
    -------
    hgrid : gisvis.horizon.HorizonGrid
        Covering the part of the requested grid inside the DSM.
    candidate : ndarray of bool, shape (ny, nx)
        Valid and not in a building.

    Raises
    ------
    CoverageError
        The whole grid lies outside the DSM.

    Warns
    -----
    ClippedWarning
        Part of the grid lies outside the DSM.
    """
    hw = _finite("half_width_m", half_width_m, nonneg=True)
    sp = _finite("spacing_m", spacing_m, positive=True)
    x = _finite("x", x)
    y = _finite("y", y)
    bh = _finite("building_height_m", building_height_m, positive=True)
    gw = _finite("ground_window_m", ground_window_m, positive=True)
    g = _dsm_grid(dsm)
    step = int(round(sp / g.res))
    if step < 1 or abs(sp / g.res - step) > 1e-6:
        raise ParameterError(f"spacing_m ({sp}) must be a whole multiple of the DSM cell "
                             f"size ({g.res})")
    nk = int(math.floor(hw / sp + 1e-9))
    r, c = g.rowcol(x, y)
    cc, rc = int(math.floor(c)), int(math.floor(r))

    def inside_range(centre, n):
        ks = np.arange(-nk, nk + 1)
        idx = centre + ks * step
        ok = ks[(idx >= 0) & (idx < n)]
        return (int(ok.min()), int(ok.max())) if ok.size else None

    kx = inside_range(cc, g.width)
    ky = inside_range(rc, g.height)
    if kx is None or ky is None:
        raise CoverageError(f"the candidate grid around ({x:.3f}, {y:.3f}) "
                            f"(+-{hw:g} m) lies entirely outside the DSM")
    n_req = (2 * nk + 1) ** 2
    n_in = (kx[1] - kx[0] + 1) * (ky[1] - ky[0] + 1)
    if n_in < n_req:
        warnings.warn(f"candidate grid clipped to the DSM: {n_in} of {n_req} nodes inside",
                      ClippedWarning, stacklevel=3)
    # Centre the engine's square grid on an inside node and cut out the clipped rectangle.
    jx = min(max(0, kx[0]), kx[1])
    jy = min(max(0, ky[0]), ky[1])
    ext = max(kx[1] - jx, jx - kx[0], ky[1] - jy, jy - ky[0])
    xc = g.x0 + (cc + jx * step + 0.5) * g.res
    yc = g.y_top - (rc + jy * step + 0.5) * g.res
    hg = horizon_grid(dsm, xc, yc, half_width_m=ext * sp, spacing_m=sp, **horizon_kwargs)
    n_e = len(hg.xs) // 2
    cols = slice(n_e + kx[0] - jx, n_e + kx[1] - jx + 1)
    rows = slice(n_e + ky[0] - jy, n_e + ky[1] - jy + 1)
    if cols.stop - cols.start != len(hg.xs) or rows.stop - rows.start != len(hg.ys):
        import dataclasses
        hg = dataclasses.replace(
            hg, xs=hg.xs[cols], ys=hg.ys[rows], el_deg=hg.el_deg[rows, cols],
            dist_m=hg.dist_m[rows, cols], edge=hg.edge[rows, cols], z_m=hg.z_m[rows, cols],
            valid=hg.valid[rows, cols], params={**hg.params, "x": x, "y": y, "half_width_m": hw})
    surf = hg.z_m - float(hg.params["observer_height_m"])
    ground = _ground_at(dsm, dtm, hg.xs, hg.ys, gw)
    with np.errstate(invalid="ignore"):
        building = surf - ground > bh
    cand = hg.valid & ~building
    return hg, cand
