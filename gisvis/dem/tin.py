"""2.5D Delaunay TIN from a point cloud (Shewchuk's Triangle, robust predicates).

Coordinates are always shifted to a local origin before triangulating: at raw
projected coordinates (1e5..1e6 m) the predicates of non-robust tools lose the
centimetres that separate LiDAR points near walls.  Subtracting a nearby
origin is exact for points within a factor of two of it (Sterbenz), so the
shift loses nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gisvis._validate import one_of, positive
from gisvis.errors import DegenerateGeometryError, EmptyInputError, InputFormatError, ParameterError
from gisvis.grid import to_crs
from gisvis.dem import _kernels as K

__all__ = ["TIN", "build_tin", "dedup_points", "boundary_from_triangles", "DEDUP_METHODS"]

DEDUP_METHODS = {"max": K.DEDUP_MAX, "min": K.DEDUP_MIN, "mean": K.DEDUP_MEAN}

# Triangle switches: Q quiet, z zero-based, N/B/P skip copying vertices, boundary
# markers and segments back (~10% faster), n neighbours; divide-and-conquer (the default) is
# the fastest algorithm; never 'p'/'q' (they would add Steiner points).
_TRIANGLE_OPTS = "QzNBPn"  # n: neighbours, to find boundary edges


@dataclass(frozen=True, eq=False)
class TIN:
    """A triangulated irregular network.

    Parameters
    ----------
    vertices : ndarray, shape (n, 3), float64
        Vertex coordinates (x, y, z) in map units of ``crs``.
    triangles : ndarray, shape (m, 3), int32
        Vertex indices of each triangle.
    crs : pyproj.CRS or None
        Coordinate reference system of the vertices.
    origin : (float, float)
        Local origin subtracted from x, y for every computation.
    boundary : ndarray, shape (m,), uint8, optional
        Bit k set where the edge opposite ``triangles[:, k]`` borders no other
        triangle (hull, holes); derived from the triangles when None.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    crs: object = None
    origin: tuple = field(default=(0.0, 0.0))
    boundary: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.triangles.shape[0])

    def local_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """Vertex x, y relative to :attr:`origin`."""
        return (np.ascontiguousarray(self.vertices[:, 0] - self.origin[0]),
                np.ascontiguousarray(self.vertices[:, 1] - self.origin[1]))

    def boundary_bits(self) -> np.ndarray:
        """:attr:`boundary`, computed from the triangles when not stored."""
        if self.boundary is not None:
            return self.boundary
        return boundary_from_triangles(self.triangles)

    def to_pyvista(self):
        """The TIN as a :class:`pyvista.PolyData` surface (map coordinates)."""
        import pyvista as pv

        faces = np.empty((len(self), 4), dtype=np.int64)
        faces[:, 0] = 3
        faces[:, 1:] = self.triangles
        return pv.PolyData(np.asarray(self.vertices, dtype=np.float64), faces.ravel())

    def save(self, path, *, overwrite: bool = False) -> Path:
        """Write the TIN atomically as ``.ply``, ``.vtk`` or ``.vtp``.

        Raises
        ------
        ParameterError
            Unsupported extension.
        OutputExistsError, OutputWriteError
        """
        from gisvis.errors import OutputWriteError
        from gisvis.provenance import atomic_output

        path = Path(path)
        if path.suffix.lower() not in (".ply", ".vtk", ".vtp"):
            raise ParameterError(f"TIN output must end in .ply, .vtk or .vtp, got {path.name}")
        mesh = self.to_pyvista()
        with atomic_output(path, overwrite) as tmp:
            try:
                mesh.save(str(tmp), binary=True)
            except Exception as exc:  # pyvista/VTK raise assorted errors
                raise OutputWriteError(f"cannot write {path}: {exc}") from None
        return path


def _check_xyz(x, y, z):
    x = np.ascontiguousarray(x, dtype=np.float64).ravel()
    y = np.ascontiguousarray(y, dtype=np.float64).ravel()
    z = np.ascontiguousarray(z, dtype=np.float64).ravel()
    if not (x.size == y.size == z.size):
        raise ParameterError(f"x, y, z differ in length ({x.size}, {y.size}, {z.size})")
    if x.size == 0:
        raise EmptyInputError("no points")
    if not (np.isfinite(x).all() and np.isfinite(y).all() and np.isfinite(z).all()):
        raise InputFormatError("point coordinates contain NaN or infinite values")
    return x, y, z


def dedup_points(x, y, z, dedup: str = "max"):
    """Merge points with identical (x, y).

    Parameters
    ----------
    x, y, z : ndarray, shape (N,)
        Point coordinates.
    dedup : {"max", "min", "mean"}
        Height kept for duplicates (``"max"`` keeps the highest: roofs over walls).

    Returns
    -------
    x, y, z : ndarray
        The distinct points, in order of first occurrence.
    """
    one_of("dedup", dedup, sorted(DEDUP_METHODS))
    x = x + 0.0  # -0.0 -> 0.0 so equal coordinates have equal bit patterns
    y = y + 0.0
    idx, zd = K._dedup_xy(x, y, z, DEDUP_METHODS[dedup])
    if idx.size == x.size:
        return x, y, zd
    return x[idx], y[idx], zd


def _triangulate_local(u, v, max_edge_m=None):
    """Delaunay triangles (int32, (m, 3)) of distinct local points, and boundary bits.

    With ``max_edge_m``, triangles with a longer edge are dropped; the edges
    they shared become boundary edges.
    """
    from triangle.core import triang

    if u.size < 3:
        raise DegenerateGeometryError(f"need at least 3 distinct points, got {u.size}")
    pts = np.column_stack((u, v))
    res, _ = triang({"pointlist": pts}, _TRIANGLE_OPTS)
    tri = res.get("trianglelist")
    if tri is None or tri.shape[0] == 0:
        raise DegenerateGeometryError(
            f"the {u.size} distinct points are collinear: no triangle can be formed")
    tri = np.ascontiguousarray(tri, dtype=np.int32)
    neigh = np.ascontiguousarray(res["neighborlist"], dtype=np.int32)
    if max_edge_m is None:
        keep = np.ones(tri.shape[0], dtype=np.bool_)
        return tri, K._boundary_bits(neigh, keep)
    keep = K._edges_within(u, v, tri, float(max_edge_m))
    bnd = K._boundary_bits(neigh, keep)
    return tri[keep], bnd[keep]


def boundary_from_triangles(tri) -> np.ndarray:
    """Boundary bits (see :class:`TIN`) from the triangles alone, by matching edges."""
    tri = np.asarray(tri, dtype=np.int64)
    m = tri.shape[0]
    a = tri[:, [1, 2, 0]].ravel()  # edge k is opposite vertex k
    b = tri[:, [2, 0, 1]].ravel()
    key = np.minimum(a, b) * (int(tri.max()) + 1) + np.maximum(a, b)
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    lone = (cnt[inv.ravel()] == 1).reshape(m, 3)
    return (lone[:, 0] * 1 + lone[:, 1] * 2 + lone[:, 2] * 4).astype(np.uint8)


def build_tin(points, y=None, z=None, *, crs=None, dedup: str = "max", max_edge_m=None,
              origin=None) -> TIN:
    """Build a 2.5D Delaunay TIN.

    Parameters
    ----------
    points : PointCloud or ndarray
        A :class:`gisvis.pointcloud.PointCloud`, an (N, 3) array, or the x
        array (then pass ``y`` and ``z``).
    y, z : ndarray, shape (N,), optional
        Coordinates when ``points`` is the x array.
    crs : optional
        CRS (default: the cloud's).
    dedup : {"max", "min", "mean"}
        Height kept where several points share x, y.
    max_edge_m : float, optional
        Drop triangles with any edge longer than this (gaps become holes).
    origin : (float, float), optional
        Local origin; default the lower-left corner of the points.

    Returns
    -------
    TIN

    Raises
    ------
    EmptyInputError, InputFormatError, ParameterError
    DegenerateGeometryError
        Fewer than 3 distinct points, collinear points, or no triangle left
        after ``max_edge_m``.
    """
    x, y, z, crs = _unpack(points, y, z, crs)
    positive("max_edge_m", max_edge_m, allow_none=True)
    x, y, z = dedup_points(x, y, z, dedup)
    if origin is None:
        origin = (float(x.min()), float(y.min()))
    u = x - origin[0]
    v = y - origin[1]
    tri, bnd = _triangulate_local(u, v, max_edge_m)
    if tri.shape[0] == 0:
        raise DegenerateGeometryError(f"no triangle has all edges <= max_edge_m={max_edge_m}")
    return TIN(np.column_stack((x, y, z)), tri, crs, (float(origin[0]), float(origin[1])), bnd)


def _unpack(points, y, z, crs):
    """(x, y, z, crs) from a PointCloud, an (N, 3) array or three arrays."""
    if hasattr(points, "x") and hasattr(points, "z"):
        x, y, z = points.x, points.y, points.z
        crs = crs if crs is not None else getattr(points, "crs", None)
    elif y is None and z is None:
        if isinstance(points, (tuple, list)) and len(points) == 3:
            x, y, z = points
        else:
            a = np.asarray(points, dtype=np.float64)
            if a.ndim != 2 or a.shape[1] != 3:
                raise ParameterError(f"expected an (N, 3) array or (x, y, z), got shape {a.shape}")
            x, y, z = a[:, 0], a[:, 1], a[:, 2]
    else:
        x = points
    x, y, z = _check_xyz(x, y, z)
    return x, y, z, (None if crs is None else to_crs(crs))
