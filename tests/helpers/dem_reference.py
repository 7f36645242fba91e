"""Independent references for the DEM tests (plain numpy, laspy)."""

import numpy as np

# Projected coordinates like RD New (EPSG:28992): large offsets exercise the
# local-origin shift.
X0, Y0 = 84_800.0, 447_400.0


def brute_force_tin_raster(vx, vy, vz, tri, grid):
    """Plain-numpy TIN -> raster: for every cell centre, search all triangles.

    Independent of the numba kernel: barycentric coordinates by Cramer's rule
    in map coordinates relative to the first vertex, a small tolerance for
    centres on edges, the first containing triangle wins.
    """
    xs, ys = grid.cell_centers()
    cx, cy = np.meshgrid(xs, ys)
    cx, cy = cx.ravel(), cy.ravel()
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    x1, y1 = vx[b] - vx[a], vy[b] - vy[a]
    x2, y2 = vx[c] - vx[a], vy[c] - vy[a]
    det = x1 * y2 - x2 * y1
    out = np.full(cx.size, np.nan)
    for i in range(cx.size):
        px, py = cx[i] - vx[a], cy[i] - vy[a]
        l1 = (px * y2 - x2 * py) / det
        l2 = (x1 * py - px * y1) / det
        l0 = 1 - l1 - l2
        hit = np.flatnonzero((l0 >= -1e-12) & (l1 >= -1e-12) & (l2 >= -1e-12))
        if hit.size:
            t = hit[0]
            out[i] = l0[t] * vz[a[t]] + l1[t] * vz[b[t]] + l2[t] * vz[c[t]]
    return out.reshape(grid.shape)


def write_las(path, x, y, z, classification=None, epsg=None, scale=0.001):
    """A LAS file written with laspy directly (independent of gisvis.pointcloud)."""
    import laspy
    header = laspy.LasHeader(point_format=1, version="1.2")
    header.scales = np.array([scale] * 3)
    header.offsets = np.array([np.floor(x.min()), np.floor(y.min()), 0.0])
    if epsg is not None:
        from pyproj import CRS
        header.add_crs(CRS.from_epsg(epsg))
    las = laspy.LasData(header)
    las.x, las.y, las.z = x, y, z
    if classification is not None:
        las.classification = classification
    las.write(str(path))
    return path
