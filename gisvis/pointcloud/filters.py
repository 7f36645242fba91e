"""What a surveyor removes from a cloud before a DSM: noise classes, a height window, outliers.

Three filters, applied in this order by :func:`filter_points` (and by
:func:`gisvis.dem.build_dem`, which records what each removed in the GeoTIFF's provenance):

1. **ASPRS noise classes** 7 (low point, noise) and 18 (high noise), dropped unless
   ``keep_noise=True``.  A cloud without classification loses nothing.
2. **Height window** ``z_min <= z <= z_max`` (either bound optional), in the cloud's
   vertical units -- the names carry no ``_m`` because a cloud in feet is filtered in feet.
3. **Statistical outliers**, as PDAL's ``filters.outlier`` (``method="statistical"``):
   for every point the mean 3D distance to its ``k`` nearest neighbours; a point is an
   outlier when that mean exceeds ``mean + std * stdev`` over all points (``stdev`` the
   sample standard deviation, PDAL's choice).  Off unless ``outlier_k`` is given.  The
   neighbours come from scipy's ``cKDTree`` queried in blocks with all cores
   (``workers=-1``), so memory stays ``O(block * k)`` besides the tree.

The first two look at one point at a time, so a streamed read applies them chunk by chunk
(:meth:`PointFilters.apply_local`, as ``read_points(..., filters=)`` and
``iter_point_chunks(..., filters=)`` do); the outlier filter needs every neighbour, so it
runs on the whole cloud in memory.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gisvis._validate import positive, positive_int
from gisvis.errors import EmptyInputError, ParameterError

__all__ = ["NOISE_CLASSES", "PointFilters", "FilterReport", "filter_points", "outlier_mask",
           "mean_knn_distance"]

NOISE_CLASSES = (7, 18)  # ASPRS: 7 low point (noise), 18 high noise (LAS 1.4)
_QUERY_BLOCK = 500_000  # points per cKDTree query: (block, k + 1) distances in memory


def mean_knn_distance(x, y, z, k: int = 8, *, workers: int = -1) -> np.ndarray:
    """Mean 3D distance from each point to its ``k`` nearest other points.

    Parameters
    ----------
    x, y, z : ndarray, shape (N,)
        Coordinates (N > k).
    k : int
        Neighbours per point (> 0).
    workers : int
        Threads for the tree queries (-1 = all cores).

    Returns
    -------
    ndarray, shape (N,), float64
        For a point with duplicates, the duplicates count as neighbours at distance 0.
    """
    from scipy.spatial import cKDTree

    pts = np.column_stack((np.asarray(x, np.float64), np.asarray(y, np.float64),
                           np.asarray(z, np.float64)))
    # centred: the tree's distance arithmetic on RD New/UTM coordinates loses no digits
    pts -= pts.mean(axis=0) if len(pts) else 0.0
    tree = cKDTree(pts)
    out = np.empty(len(pts))
    for a in range(0, len(pts), _QUERY_BLOCK):
        d, _ = tree.query(pts[a:a + _QUERY_BLOCK], k=k + 1, workers=workers)
        # column 0 is the point itself (or a duplicate at 0): the k+1 nearest distances
        # minus that zero are the k nearest others
        out[a:a + _QUERY_BLOCK] = d.sum(axis=1) / k
    return out


def outlier_mask(x, y, z, k: int = 8, std: float = 2.0, *, workers: int = -1) -> np.ndarray:
    """Statistical outliers, as PDAL ``filters.outlier`` with ``method="statistical"``.

    Parameters
    ----------
    x, y, z : ndarray, shape (N,)
        Coordinates.
    k : int
        Neighbours per point (PDAL ``mean_k``, default 8).
    std : float
        Threshold in standard deviations above the mean (PDAL ``multiplier``, default 2).
    workers : int
        Threads for the neighbour queries (-1 = all cores).

    Returns
    -------
    ndarray of bool, shape (N,)
        True where the point's mean neighbour distance exceeds
        ``mean + std * stdev`` (``stdev`` with ``N - 1``).  All False when N <= k.
    """
    positive_int("k", k)
    positive("std", std)
    n = np.asarray(x).shape[0]
    if n <= k:
        return np.zeros(n, bool)
    d = mean_knn_distance(x, y, z, k, workers=workers)
    threshold = d.mean() + std * d.std(ddof=1)
    return d > threshold


@dataclass
class FilterReport:
    """How many points each filter removed.

    Attributes
    ----------
    n_in : int
        Points given to the filters.
    removed : dict of str to int
        ``{"noise": ..., "z_window": ..., "outliers": ...}``, only the filters that ran.
    settings : dict
        The filters' parameters (for provenance).
    """

    n_in: int = 0
    removed: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)

    @property
    def n_out(self) -> int:
        """Points kept."""
        return self.n_in - sum(self.removed.values())

    def add(self, other: "FilterReport") -> "FilterReport":
        """Counts of two chunks together (same settings)."""
        removed = dict(self.removed)
        for k, v in other.removed.items():
            removed[k] = removed.get(k, 0) + v
        return FilterReport(self.n_in + other.n_in, removed, dict(self.settings or other.settings))

    def as_dict(self) -> dict:
        """Plain JSON-able record: settings, points in, removed per filter, kept."""
        return {**self.settings, "points_in": int(self.n_in),
                "removed": {k: int(v) for k, v in self.removed.items()},
                "points_kept": int(self.n_out)}

    def line(self) -> str:
        """One console line, e.g. ``filters: 12 noise (classes 7, 18), 3 outliers removed;
        208417 of 208432 points kept``."""
        names = {"noise": "noise (classes 7, 18)", "z_window": "outside the z window",
                 "outliers": "statistical outliers"}
        parts = [f"{v} {names.get(k, k)}" for k, v in self.removed.items()]
        return (f"filters: {', '.join(parts) or 'nothing'} removed; "
                f"{self.n_out} of {self.n_in} points kept")


class PointFilters:
    """The filters' settings, checked once; apply them to clouds or chunks.

    :attr:`report` keeps the running totals, so one instance passed through a chunked
    read (``read_points(..., filters=)``) counts the whole file.

    Parameters
    ----------
    keep_noise : bool
        Keep ASPRS classes 7 and 18 (default: drop them).
    z_min, z_max : float, optional
        Keep ``z_min <= z <= z_max`` (cloud units).
    outlier_k : int, optional
        Statistical outlier filter with this many neighbours (off when None).
    outlier_std : float
        Its threshold in standard deviations (default 2.0, PDAL's).
    """

    def __init__(self, *, keep_noise: bool = False, z_min=None, z_max=None, outlier_k=None,
                 outlier_std: float = 2.0):
        if not isinstance(keep_noise, (bool, np.bool_)):
            raise ParameterError(f"keep_noise must be True or False, got {keep_noise!r}")
        for name, v in (("z_min", z_min), ("z_max", z_max)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float, np.number))
                                  or not np.isfinite(v)):
                raise ParameterError(f"{name} must be a finite number or None, got {v!r}")
        if z_min is not None and z_max is not None and z_min > z_max:
            raise ParameterError(f"z_min ({z_min}) is above z_max ({z_max}): the window is empty")
        if outlier_k is not None:
            positive_int("outlier_k", outlier_k)
        positive("outlier_std", outlier_std)
        self.keep_noise = bool(keep_noise)
        self.z_min = None if z_min is None else float(z_min)
        self.z_max = None if z_max is None else float(z_max)
        self.outlier_k = None if outlier_k is None else int(outlier_k)
        self.outlier_std = float(outlier_std)
        #: running totals of every cloud or chunk filtered so far
        self.report = FilterReport(0, {}, self.settings())

    def copy(self) -> "PointFilters":
        """The same settings with a fresh (zero) :attr:`report`."""
        return PointFilters(keep_noise=self.keep_noise, z_min=self.z_min, z_max=self.z_max,
                            outlier_k=self.outlier_k, outlier_std=self.outlier_std)

    @property
    def needs_whole_cloud(self) -> bool:
        """True when the outlier filter is on (it needs every point's neighbours)."""
        return self.outlier_k is not None

    def settings(self) -> dict:
        """The parameters, as recorded in provenance."""
        return {"keep_noise": self.keep_noise, "z_min": self.z_min, "z_max": self.z_max,
                "outlier_k": self.outlier_k,
                "outlier_std": self.outlier_std if self.outlier_k is not None else None}

    def apply_local(self, cloud):
        """Noise classes and the height window (point by point: fine on a chunk).

        Adds the chunk's points and removals to :attr:`report`; returns the points kept.
        """
        keep = np.ones(len(cloud), bool)
        removed = {}
        if not self.keep_noise:
            noise = (np.isin(cloud.classification, NOISE_CLASSES)
                     if cloud.classification is not None else np.zeros(len(cloud), bool))
            removed["noise"] = int(noise.sum())
            keep &= ~noise
        if self.z_min is not None or self.z_max is not None:
            inside = np.ones(len(cloud), bool)
            if self.z_min is not None:
                inside &= cloud.z >= self.z_min
            if self.z_max is not None:
                inside &= cloud.z <= self.z_max
            removed["z_window"] = int((keep & ~inside).sum())
            keep &= inside
        self.report = self.report.add(FilterReport(len(cloud), removed, self.settings()))
        return cloud if keep.all() else cloud.filter(keep)

    def apply_outliers(self, cloud):
        """The statistical outlier filter on a whole cloud (no-op when ``outlier_k`` is None).

        Adds its removals to :attr:`report`; returns the points kept.
        """
        if self.outlier_k is None:
            return cloud
        out = outlier_mask(cloud.x, cloud.y, cloud.z, self.outlier_k, self.outlier_std)
        self.report = self.report.add(FilterReport(0, {"outliers": int(out.sum())}))
        return cloud.filter(~out) if out.any() else cloud

    def apply(self, cloud):
        """All three filters on a whole cloud (:meth:`apply_local`, then outliers)."""
        return self.apply_outliers(self.apply_local(cloud))

    def check_not_empty(self, source) -> None:
        """EmptyInputError naming the options when the filters removed every point."""
        report = self.report
        if report.n_in > 0 and report.n_out == 0:
            flags = {"noise": "keep_noise=True (--keep-noise)",
                     "z_window": "a wider z_min/z_max (--z-min/--z-max)",
                     "outliers": "a larger outlier_std (--outlier-std) or no outlier_k"}
            hint = " or ".join(flags[k] for k, v in report.removed.items() if v)
            raise EmptyInputError(
                f"{source}: no points left after the filters ({report.line()}); pass {hint}")


def filter_points(cloud, *, keep_noise: bool = False, z_min=None, z_max=None, outlier_k=None,
                  outlier_std: float = 2.0):
    """Drop noise classes, points outside a height window and statistical outliers.

    Parameters
    ----------
    cloud : PointCloud
        The points (not modified).
    keep_noise : bool
        Keep ASPRS classes 7 (low noise) and 18 (high noise); default drops them.
    z_min, z_max : float, optional
        Keep ``z_min <= z <= z_max``, in the cloud's vertical units.
    outlier_k : int, optional
        Neighbours of the statistical outlier filter (PDAL ``mean_k``; 8 is PDAL's
        default); None (default) turns it off.
    outlier_std : float
        Its threshold: mean neighbour distance above ``mean + outlier_std * stdev``
        (PDAL ``multiplier``).

    Returns
    -------
    cloud : PointCloud
        The points kept.
    report : FilterReport
        Points removed per filter (``report.line()`` for the console).

    Raises
    ------
    ParameterError
        Bad settings.
    EmptyInputError
        No point is left (the message names the option that keeps more).
    """
    flt = PointFilters(keep_noise=keep_noise, z_min=z_min, z_max=z_max, outlier_k=outlier_k,
                       outlier_std=outlier_std)
    out = flt.apply(cloud)
    flt.check_not_empty(cloud.source or "point cloud")
    return out, flt.report
