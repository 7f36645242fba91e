"""GeoTIFF reading and writing with rasterio (tiled, compressed, CRS, nodata, COG).

This is the one place where gisvis touches GDAL rasters, so the DEM stage, the
horizon stage and later stages share CRS handling, nodata conventions and
provenance tags.  In memory, nodata is always NaN (float32/float64).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from pyproj import CRS

from gisvis.errors import CRSError, InputFormatError, InputNotFoundError, ParameterError
from gisvis.grid import Grid
from gisvis.provenance import atomic_output

__all__ = ["write_raster", "raster_window_writer", "read_raster", "read_dsm", "open_raster_grid",
           "NODATA"]

NODATA = -9999.0


def write_raster(path, array, grid: Grid, *, nodata: float = NODATA, tags: dict | None = None,
                 cog: bool = False, overwrite: bool = False, blocksize: int = 256,
                 compress: str = "deflate") -> Path:
    """Write a single-band float raster atomically as a tiled, compressed GeoTIFF.

    Parameters
    ----------
    path : path-like
        Output ``.tif``.
    array : ndarray, shape (grid.height, grid.width)
        Values; NaN marks nodata.
    grid : Grid
        Georeferencing; ``grid.crs`` must be set.
    nodata : float
        Value written for NaN cells.
    tags : dict, optional
        Dataset tags (values are JSON-encoded unless already ``str``), e.g.
        ``{"gisvis_provenance": provenance_json(...)}``.
    cog : bool
        Write a Cloud Optimized GeoTIFF (GDAL COG driver, with overviews).
    overwrite : bool
        Replace an existing file.
    blocksize : int
        Tile size in pixels (multiple of 16).
    compress : str
        GDAL compression.

    Returns
    -------
    pathlib.Path
    """
    array = np.asarray(array)
    if array.shape != grid.shape:
        raise ParameterError(f"array shape {array.shape} != grid shape {grid.shape}")
    with raster_window_writer(path, grid, nodata=nodata, tags=tags, cog=cog, overwrite=overwrite,
                              blocksize=blocksize, compress=compress) as dst:
        dst.write_window(array, 0, 0)
    return Path(path)


def _open(path):
    import rasterio
    from rasterio.errors import RasterioIOError

    p = Path(path)
    if not p.exists():  # exists, not is_file: GDAL opens some formats from a folder
        raise InputNotFoundError(f"{p}: no such file")
    try:
        return rasterio.open(p)
    except RasterioIOError as exc:
        raise InputFormatError(f"{p}: not a readable raster ({exc})") from None
    except Exception as exc:  # GDAL's other complaints about a corrupt file (CPLE_*, ...)
        raise InputFormatError(f"{p}: not a readable raster ({type(exc).__name__}: {exc})") from None


def open_raster_grid(path) -> tuple[Grid, float | None]:
    """Read only the georeferencing of a raster: its :class:`Grid` and nodata value.

    Raises
    ------
    InputFormatError
        Unreadable file.
    CRSError
        The raster has no CRS.
    """
    with _open(path) as src:
        return _grid_nodata(src, path)


def _grid_nodata(src, path) -> tuple[Grid, float | None]:
    """The :class:`Grid` and nodata of an open rasterio dataset (CRSError without a CRS).

    A file's georeferencing is checked at the door: a NaN/inf or zero cell size or
    origin, or an empty raster, is an InputFormatError (it would otherwise turn every
    coordinate into NaN downstream); a rotated or non-square grid is one too.
    """
    if src.crs is None:
        raise CRSError(f"{path}: raster has no CRS; assign one, e.g. "
                       f"gdal_edit.py -a_srs EPSG:XXXX {path}")
    t = src.transform
    if not all(math.isfinite(v) for v in (t.a, t.b, t.c, t.d, t.e, t.f)) or t.a == 0 or t.e == 0:
        raise InputFormatError(f"{path}: corrupt georeferencing (geotransform "
                               f"{[t.c, t.a, t.b, t.f, t.d, t.e]})")
    if src.width < 1 or src.height < 1 or src.count < 1:
        raise InputFormatError(f"{path}: empty raster ({src.width} x {src.height}, "
                               f"{src.count} bands)")
    try:
        grid = Grid.from_transform(t, src.width, src.height, src.crs)
    except ParameterError as exc:
        raise InputFormatError(f"{path}: unsupported raster grid ({exc})") from None
    return grid, src.nodata


def read_raster(path, window: tuple[int, int, int, int] | None = None) -> tuple[np.ndarray, Grid]:
    """Read band 1 of a raster as float64 with NaN for nodata.

    Parameters
    ----------
    path : path-like
        GeoTIFF or any GDAL raster with a CRS.
    window : (row_off, col_off, height, width), optional
        Read only this window (clipped to the raster).  Only the needed blocks are
        read, so rasters larger than memory work.

    Returns
    -------
    array : ndarray, shape (rows, cols), float64
    grid : Grid
        Georeferencing of the returned array (the window's, if given).
    """
    from rasterio.windows import Window

    with _open(path) as src:
        grid, nodata = _grid_nodata(src, path)
        if window is None:
            r0, c0, h, w = 0, 0, src.height, src.width
        else:
            r0, c0, h, w = window
            r1, c1 = min(r0 + h, src.height), min(c0 + w, src.width)
            r0, c0 = max(r0, 0), max(c0, 0)
            h, w = max(r1 - r0, 0), max(c1 - c0, 0)
        try:
            a = src.read(1, window=Window(c0, r0, w, h), masked=False).astype(np.float64)
        except Exception as exc:
            raise InputFormatError(f"{path}: cannot read raster data ({exc})") from None
    if nodata is not None:
        a[a == nodata] = np.nan
    a[~np.isfinite(a)] = np.nan
    return a, grid.window(r0, c0, h, w)


def read_dsm(dsm, *, x=None, y=None, margin_m=None, finite: bool = True):
    """A surface model (or any single-band raster) as ``(float64 array, Grid)``, NaN = nodata.

    The one DSM loader of gisvis: the horizon engines, the simulator, the shadow matcher
    and the map figures all open their rasters here.

    Parameters
    ----------
    dsm : path-like or (ndarray, Grid)
        A raster file, or an array of shape ``(grid.height, grid.width)`` and its
        :class:`~gisvis.grid.Grid`.
    x, y : float or array-like, optional
        Points of interest in the raster's CRS.  With a path and ``margin_m``, only the
        window within ``margin_m`` + 1 cell of the points is read (whole raster if the
        points are not all finite or the window is empty).
    margin_m : float, optional
        Half width of that window beyond the points' bounding box (> 0).
    finite : bool, default True
        Replace +-inf of an array input by NaN.  False leaves them (a caller that
        replaces them only in the window it uses); a file's non-finite cells are always
        NaN.

    Returns
    -------
    array : ndarray, shape (M, N), float64, C-contiguous
        A new array for a file; for an array input, the caller's own array when it is
        already C-contiguous float64 without +-inf (do not modify it).
    grid : Grid
        Its georeferencing (the window's when windowed); ``grid.crs`` a pyproj CRS.

    Raises
    ------
    InputFormatError
        Unreadable raster.
    ParameterError
        Not a path or ``(array, Grid)``; array and grid shapes disagree; bad ``margin_m``.
    """
    from gisvis._validate import finite
    from gisvis.grid import to_crs

    if isinstance(dsm, tuple):
        if len(dsm) != 2 or not isinstance(dsm[1], Grid):
            raise ParameterError("dsm must be a path or a tuple (array, Grid)")
        arr = np.asarray(dsm[0], dtype=np.float64)
        grid = dsm[1]
        if arr.ndim != 2 or arr.shape != grid.shape:
            raise ParameterError(f"DSM array shape {arr.shape} != grid shape {grid.shape}")
        if finite and arr.size and (np.fmax.reduce(arr, axis=None) == np.inf
                                    or np.fmin.reduce(arr, axis=None) == -np.inf):
            arr = np.where(np.isfinite(arr), arr, np.nan)
        if grid.crs is not None and not isinstance(grid.crs, CRS):
            grid = dataclasses.replace(grid, crs=to_crs(grid.crs))
        return np.ascontiguousarray(arr), grid
    window = None
    if x is not None and y is not None and margin_m is not None:
        rad = finite("margin_m", margin_m, positive=True)
        grid, _ = open_raster_grid(dsm)
        xs = np.atleast_1d(np.asarray(x, float))
        ys = np.atleast_1d(np.asarray(y, float))
        if xs.size and np.isfinite(xs).all() and np.isfinite(ys).all():
            pad = rad + grid.res
            r0 = int(math.floor((grid.y_top - (ys.max() + pad)) / grid.res))
            r1 = int(math.ceil((grid.y_top - (ys.min() - pad)) / grid.res))
            c0 = int(math.floor((xs.min() - pad - grid.x0) / grid.res))
            c1 = int(math.ceil((xs.max() + pad - grid.x0) / grid.res))
            r0, c0 = max(r0, 0), max(c0, 0)
            r1, c1 = min(r1, grid.height), min(c1, grid.width)
            if r1 > r0 and c1 > c0:
                window = (r0, c0, r1 - r0, c1 - c0)
    arr, grid = read_raster(dsm, window=window)
    return np.ascontiguousarray(arr), grid


class _WindowWriter:
    """Handle yielded by :func:`raster_window_writer`."""

    def __init__(self, dst, nodata):
        self._dst = dst
        self._nodata = nodata

    def write_window(self, array, row_off: int, col_off: int) -> None:
        """Write ``array`` (NaN = nodata) with its top-left cell at (row_off, col_off)."""
        from rasterio.windows import Window

        a = np.asarray(array)
        data = np.where(np.isfinite(a), a, self._nodata).astype(np.float32)
        self._dst.write(data, 1, window=Window(col_off, row_off, a.shape[1], a.shape[0]))


def raster_window_writer(path, grid: Grid, *, nodata: float = NODATA, tags: dict | None = None,
                         cog: bool = False, overwrite: bool = False, blocksize: int = 256,
                         compress: str = "deflate"):
    """Context manager writing a raster window by window, atomically.

    Same file layout as :func:`write_raster` (tiled, compressed, CRS, nodata,
    tags, optional COG), for rasters larger than memory.  Yields an object with
    ``write_window(array, row_off, col_off)``; the file appears at ``path`` only
    when the block exits without error.
    """
    import contextlib

    import rasterio

    if grid.crs is None:
        raise CRSError("refusing to write a GeoTIFF without a CRS")
    profile = dict(driver="GTiff", width=grid.width, height=grid.height, count=1,
                   dtype="float32", crs=grid.crs.to_wkt(), transform=grid.transform,
                   nodata=nodata, tiled=True, blockxsize=blocksize, blockysize=blocksize,
                   compress=compress, predictor=3, BIGTIFF="IF_SAFER")
    str_tags = {k: (v if isinstance(v, str) else json.dumps(v, default=str))
                for k, v in (tags or {}).items()}

    @contextlib.contextmanager
    def _cm():
        with atomic_output(path, overwrite) as tmp:
            src = tmp.with_name(tmp.name + ".src.tif") if cog else tmp
            try:
                with rasterio.open(src, "w", **profile) as dst:
                    dst.update_tags(**str_tags)
                    yield _WindowWriter(dst, nodata)
                if cog:
                    from rasterio.shutil import copy as rio_copy
                    rio_copy(src, tmp, driver="COG", compress=compress.upper(),
                             blocksize=blocksize, predictor="YES", overview_resampling="nearest")
            finally:
                if cog:
                    src.unlink(missing_ok=True)

    return _cm()
