"""Raster grid geometry: transform, CRS, shape, nodata; xy <-> row/col.

A :class:`Grid` is the georeferencing of a north-up raster.  Row 0 is the
northern edge; cell centres sit at ``x0 + (col + 0.5) * res`` and
``y_top - (row + 0.5) * res``.  Grids built by gisvis are aligned to whole
multiples of the cell size, so tiles and separate runs share cell centres
exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from affine import Affine
from pyproj import CRS

from gisvis._validate import positive
from gisvis.errors import CRSError, ParameterError

__all__ = ["Grid", "aligned_grid", "to_crs", "CrsUnits", "crs_units"]


def to_crs(crs) -> CRS:
    """Parse anything pyproj understands (``"EPSG:28992"``, WKT, int) into a CRS.

    Parameters
    ----------
    crs : str, int, pyproj.CRS or rasterio CRS
        The coordinate reference system.

    Returns
    -------
    pyproj.CRS

    Raises
    ------
    CRSError
        If ``crs`` is None or cannot be parsed.
    """
    if crs is None:
        raise CRSError("no CRS given")
    if isinstance(crs, CRS):
        return crs
    try:
        if hasattr(crs, "to_wkt"):
            return CRS.from_wkt(crs.to_wkt())
        return CRS.from_user_input(crs)
    except Exception as exc:  # pyproj raises its own CRSError
        raise CRSError(f"cannot parse CRS {crs!r}: {exc}") from None


@dataclass(frozen=True)
class Grid:
    """A north-up raster grid.

    Parameters
    ----------
    x0 : float
        Western edge (map units).
    y_top : float
        Northern edge (map units).
    res : float
        Square cell size in metres (map units).
    width, height : int
        Number of columns and rows.
    crs : pyproj.CRS or None
        Coordinate reference system.
    """

    x0: float
    y_top: float
    res: float
    width: int
    height: int
    crs: CRS | None = None

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return (self.height, self.width)

    @property
    def transform(self) -> Affine:
        """The rasterio/GDAL affine transform."""
        return Affine(self.res, 0.0, self.x0, 0.0, -self.res, self.y_top)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(left, bottom, right, top)."""
        return (self.x0, self.y_top - self.height * self.res,
                self.x0 + self.width * self.res, self.y_top)

    def cell_centers(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the x of each column centre and the y of each row centre."""
        xs = self.x0 + (np.arange(self.width) + 0.5) * self.res
        ys = self.y_top - (np.arange(self.height) + 0.5) * self.res
        return xs, ys

    def rowcol(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Fractional (row, col) of map coordinates; cell centres are at .5."""
        col = (np.asarray(x, dtype=float) - self.x0) / self.res
        row = (self.y_top - np.asarray(y, dtype=float)) / self.res
        return row, col

    def xy(self, row, col) -> tuple[np.ndarray, np.ndarray]:
        """Map coordinates of the centres of cells (row, col)."""
        x = self.x0 + (np.asarray(col, dtype=float) + 0.5) * self.res
        y = self.y_top - (np.asarray(row, dtype=float) + 0.5) * self.res
        return x, y

    def contains(self, x, y) -> np.ndarray:
        """True where (x, y) lies inside the grid's bounds."""
        left, bottom, right, top = self.bounds
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        return (x >= left) & (x <= right) & (y >= bottom) & (y <= top)

    def window(self, row_off: int, col_off: int, height: int, width: int) -> "Grid":
        """The sub-grid of a window (offsets in cells)."""
        return Grid(self.x0 + col_off * self.res, self.y_top - row_off * self.res,
                    self.res, width, height, self.crs)

    @classmethod
    def from_transform(cls, transform: Affine, width: int, height: int, crs=None) -> "Grid":
        """Build a grid from a north-up affine transform with square cells."""
        if abs(transform.b) > 0 or abs(transform.d) > 0:
            raise ParameterError("rotated rasters are not supported")
        if not math.isclose(transform.a, -transform.e, rel_tol=1e-9):
            raise ParameterError(
                f"cells must be square (got {transform.a} x {-transform.e})")
        if transform.a <= 0 or transform.e >= 0:
            raise ParameterError("only north-up rasters are supported")
        return cls(float(transform.c), float(transform.f), float(transform.a),
                   int(width), int(height), None if crs is None else to_crs(crs))


def aligned_grid(xmin: float, ymin: float, xmax: float, ymax: float, res: float,
                 crs=None) -> Grid:
    """The smallest grid aligned to multiples of ``res`` covering a bounding box.

    Parameters
    ----------
    xmin, ymin, xmax, ymax : float
        Extent to cover, in map units.
    res : float
        Cell size (> 0).
    crs : optional
        CRS of the grid.

    Returns
    -------
    Grid
        Edges at integer multiples of ``res``.
    """
    positive("res", res)
    if not all(math.isfinite(v) for v in (xmin, ymin, xmax, ymax)):
        raise ParameterError("extent must be finite")
    x0 = math.floor(xmin / res) * res
    y0 = math.floor(ymin / res) * res
    x1 = math.ceil(xmax / res) * res
    y1 = math.ceil(ymax / res) * res
    # A point exactly on the upper edge still needs a cell.
    if x1 <= xmax:
        x1 += res
    if y1 <= ymax:
        y1 += res
    width = int(round((x1 - x0) / res))
    height = int(round((y1 - y0) / res))
    return Grid(x0, y1, res, width, height, None if crs is None else to_crs(crs))


class CrsUnits(NamedTuple):
    """Linear units of a CRS, as metres per unit (:func:`crs_units`)."""

    horizontal_m: float   # metres per horizontal unit (0.3048 for the international foot)
    vertical_m: float     # metres per height unit
    horizontal: str       # unit names, e.g. "metre", "foot", "US survey foot"
    vertical: str
    vertical_given: bool  # False: the CRS names no height unit (taken as the horizontal one)

    @property
    def metric(self) -> bool:
        """True when both units are the metre (no conversion needed)."""
        return self.horizontal_m == 1.0 and self.vertical_m == 1.0


def crs_units(crs) -> CrsUnits:
    """The horizontal and vertical units of a projected CRS.

    gisvis's ``_m`` parameters and outputs are metres whatever the CRS; the
    engines that meet a CRS in feet convert with these factors.  The vertical
    unit is the CRS's own when it has a height axis (a compound CRS such as
    ``EPSG:2992+6360``); otherwise it is taken as equal to the horizontal one
    (``vertical_given`` False: callers warn).

    Parameters
    ----------
    crs : anything :func:`to_crs` accepts, or None
        None (a DSM without CRS) is taken as metres.

    Returns
    -------
    CrsUnits

    Raises
    ------
    CRSError
        A geographic CRS (degrees are no length: reproject to a projected CRS).

    Examples
    --------
    >>> crs_units("EPSG:2992")[:3]
    (0.3048, 0.3048, 'foot')
    >>> crs_units("EPSG:28992").metric
    True
    """
    if crs is None:
        return CrsUnits(1.0, 1.0, "metre", "metre", False)
    c = to_crs(crs)
    if c.is_geographic:
        raise CRSError(f"{c.name} ({c.to_string()}) is geographic: its coordinates are "
                       "degrees, not lengths; reproject the raster to a projected CRS "
                       "(e.g. gdalwarp -t_srs EPSG:<UTM zone>)")
    axes = c.axis_info
    hor = [a for a in axes if a.direction in ("east", "west", "north", "south")]
    up = [a for a in axes if a.direction in ("up", "down")]
    if not hor:
        return CrsUnits(1.0, 1.0, "metre", "metre", False)
    h_m, h_name = float(hor[0].unit_conversion_factor), hor[0].unit_name
    if up:
        return CrsUnits(h_m, float(up[0].unit_conversion_factor), h_name, up[0].unit_name, True)
    return CrsUnits(h_m, h_m, h_name, h_name, False)
