"""Numba kernels of the DEM stage (private; the validated API is :mod:`gisvis.dem.build`).

All kernels work in a *local* frame: coordinates relative to a local origin
(the grid's lower-left corner), so that differences of nearby vertices keep
full double precision.  A window of the output grid is described by
``col0`` (its western edge, in cells east of the origin) and ``row_top`` (its
northern edge, in cells north of the origin).  Cell centres are computed as
``(col0 + c + 0.5) * res`` and ``(row_top - r - 0.5) * res``; with integer
offsets these are bit-identical for a tile and for the whole grid, which is
what makes tiled output equal untiled output exactly.

Point-in-triangle ownership follows a symbolic-perturbation rule: a cell
centre exactly on an edge belongs to the triangle on the left of the edge
directed from its lexicographically smaller (x, then y) end to its larger end
(as if the centre were nudged by (-eps**2, +eps)).  Each edge function is
evaluated in that canonical direction, so the two triangles sharing an edge
compute the very same number with opposite meaning: every centre inside the
triangulation is owned by exactly one triangle, which makes the parallel loop
over triangles race-free and the result independent of triangle order.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from gisvis._jit import jit

DEDUP_MAX, DEDUP_MIN, DEDUP_MEAN = 0, 1, 2


@jit
def _hash_mix(a, b):
    # splitmix64-style mixing of the two coordinate bit patterns.
    h = a * np.uint64(0x9E3779B97F4A7C15) ^ (b + np.uint64(0x632BE59BD9B4E019))
    h ^= h >> np.uint64(31)
    h *= np.uint64(0xBF58476D1CE4E5B9)
    h ^= h >> np.uint64(29)
    return h


@jit
def _dedup_xy(x, y, z, mode):
    """Merge points with identical (x, y); returns (kept index, merged z).

    Kept points are the first occurrences, in input order; their z is the
    max / min / mean of the duplicates (``mode`` 0 / 1 / 2).  An open-addressing
    hash table on the exact bit patterns keeps this O(n).
    """
    n = x.size
    cap = 1
    while cap < 2 * n:
        cap *= 2
    mask = np.uint64(cap - 1)
    table = np.full(cap, -1, np.int64)
    slot_of = np.empty(n, np.int64)  # output slot of each input point
    first = np.empty(n, np.int64)
    zout = np.empty(n, np.float64)
    count = np.zeros(n, np.int64)
    m = 0
    xb = x.view(np.uint64)
    yb = y.view(np.uint64)
    for i in range(n):
        h = _hash_mix(xb[i], yb[i]) & mask
        while True:
            j = table[h]
            if j < 0:
                table[h] = m
                first[m] = i
                zout[m] = z[i]
                count[m] = 1
                slot_of[i] = m
                m += 1
                break
            k = first[j]
            if x[k] == x[i] and y[k] == y[i]:
                if mode == DEDUP_MAX:
                    if z[i] > zout[j]:
                        zout[j] = z[i]
                elif mode == DEDUP_MIN:
                    if z[i] < zout[j]:
                        zout[j] = z[i]
                else:
                    zout[j] += z[i]
                count[j] += 1
                break
            h = (h + np.uint64(1)) & mask
    if mode == DEDUP_MEAN:
        for j in range(m):
            zout[j] /= count[j]
    return first[:m].copy(), zout[:m].copy()


@jit
def _edges_within(vx, vy, tri, max_edge):
    """True for triangles whose three edges are all <= max_edge."""
    m = tri.shape[0]
    out = np.empty(m, np.bool_)
    lim = max_edge * max_edge
    for t in range(m):
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        d0 = (vx[a] - vx[b]) ** 2 + (vy[a] - vy[b]) ** 2
        d1 = (vx[b] - vx[c]) ** 2 + (vy[b] - vy[c]) ** 2
        d2 = (vx[c] - vx[a]) ** 2 + (vy[c] - vy[a]) ** 2
        out[t] = d0 <= lim and d1 <= lim and d2 <= lim
    return out


@jit
def _boundary_bits(neigh, keep):
    """Bit k set where the neighbour opposite vertex k is missing or dropped."""
    m = neigh.shape[0]
    out = np.zeros(m, np.uint8)
    for t in range(m):
        for k in range(3):
            nb = neigh[t, k]
            if nb < 0 or not keep[nb]:
                out[t] |= np.uint8(1 << k)
    return out


@jit
def _less(ax, ay, bx, by):
    return ax < bx or (ax == bx and ay < by)


@jit
def _rasterize_range(vx, vy, vz, tri, bnd, t0, t1, col0, row_top, res, out, owner, track):
    """Rasterize triangles ``t0 .. t1-1`` into ``out`` (see :func:`_rasterize_tin`)."""
    height, width = out.shape
    for t in range(t0, t1):
        i0, i1, i2 = tri[t, 0], tri[t, 1], tri[t, 2]
        # bit k of bnd: the edge opposite vertex k borders no triangle
        b0 = (bnd[t] & 1) != 0
        b1 = (bnd[t] & 2) != 0
        b2 = (bnd[t] & 4) != 0
        # Sort the vertices lexicographically so the arithmetic (and its rounding)
        # does not depend on how the triangle was listed.
        if _less(vx[i1], vy[i1], vx[i0], vy[i0]):
            i0, i1 = i1, i0
            b0, b1 = b1, b0
        if _less(vx[i2], vy[i2], vx[i1], vy[i1]):
            i1, i2 = i2, i1
            b1, b2 = b2, b1
            if _less(vx[i1], vy[i1], vx[i0], vy[i0]):
                i0, i1 = i1, i0
                b0, b1 = b1, b0
        x0, y0, z0 = vx[i0], vy[i0], vz[i0]
        x1, y1, z1 = vx[i1], vy[i1], vz[i1]
        x2, y2, z2 = vx[i2], vy[i2], vz[i2]
        area2 = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
        if area2 == 0.0:
            continue
        s = 1.0 if area2 > 0.0 else -1.0
        # With p0 < p1 < p2, edges p0->p1, p1->p2, p0->p2 are canonical.  For a
        # counter-clockwise (s > 0) triangle the interior is left of the first two
        # and right of the third; ties go to the triangle on the left.  Edges on
        # the boundary (hull, holes) have no other claimant and always include.
        inc01 = s > 0.0 or b2
        inc12 = s > 0.0 or b0
        inc02 = s < 0.0 or b1
        xmin = min(x0, x1, x2)
        xmax = max(x0, x1, x2)
        ymin = min(y0, y1, y2)
        ymax = max(y0, y1, y2)
        # Candidate centres; the 1e-7-cell slack covers rounding of the division,
        # the edge tests below decide exactly.
        c_lo = max(int(np.ceil(xmin / res - col0 - 0.5 - 1e-7)), 0)
        c_hi = min(int(np.floor(xmax / res - col0 - 0.5 + 1e-7)), width - 1)
        r_lo = max(int(np.ceil(row_top - ymax / res - 0.5 - 1e-7)), 0)
        r_hi = min(int(np.floor(row_top - ymin / res - 0.5 + 1e-7)), height - 1)
        if c_lo > c_hi or r_lo > r_hi:
            continue
        dz1 = z1 - z0
        dz2 = z2 - z0
        for r in range(r_lo, r_hi + 1):
            py = (row_top - r - 0.5) * res
            for c in range(c_lo, c_hi + 1):
                px = (col0 + c + 0.5) * res
                e01 = (x1 - x0) * (py - y0) - (y1 - y0) * (px - x0)
                e12 = (x2 - x1) * (py - y1) - (y2 - y1) * (px - x1)
                e02 = (x2 - x0) * (py - y0) - (y2 - y0) * (px - x0)
                w2 = s * e01   # weight of p2 (opposite edge p0p1)
                w0 = s * e12   # weight of p0
                w1 = -s * e02  # weight of p1
                if w2 < 0.0 or (w2 == 0.0 and not inc01):
                    continue
                if w0 < 0.0 or (w0 == 0.0 and not inc12):
                    continue
                if w1 < 0.0 or (w1 == 0.0 and not inc02):
                    continue
                if w1 == 0.0 and w2 == 0.0:
                    v = z0
                elif w0 == 0.0 and w2 == 0.0:
                    v = z1
                elif w0 == 0.0 and w1 == 0.0:
                    v = z2
                else:
                    v = z0 + (w1 * dz1 + w2 * dz2) / (w0 + w1 + w2)
                out[r, c] = v
                if track:
                    owner[r, c] = t


@jit(parallel=True)
def _rasterize_tin(vx, vy, vz, tri, bnd, col0, row_top, res, height, width, owner):
    """Linear (barycentric) interpolation of a TIN at cell centres.

    Parameters
    ----------
    vx, vy : float64 (n,)
        Vertex coordinates in the local frame.
    vz : float64 (n,)
        Vertex heights.
    tri : int32 (m, 3)
        Triangles (any orientation).
    bnd : uint8 (m,)
        Bit k set where the edge opposite ``tri[:, k]`` is on the boundary of the
        triangulation (hull or hole): centres on it are always included.
    col0, row_top : float
        Window position in cells (see module docstring).
    res : float
        Cell size.
    height, width : int
        Window shape.
    owner : int32 (height, width) or (0, 0)
        If not empty, receives the index of the triangle that set each cell
        (-1 where none); used to verify tiles.

    Returns
    -------
    float64 (height, width), NaN where no triangle covers the centre.
    """
    out = np.full((height, width), np.nan)
    track = owner.shape[0] == height and owner.shape[1] == width and height > 0
    if track:
        owner[:, :] = -1
    m = tri.shape[0]
    nchunk = 256
    for k in prange(nchunk):
        _rasterize_range(vx, vy, vz, tri, bnd, (m * k) // nchunk, (m * (k + 1)) // nchunk,
                         col0, row_top, res, out, owner, track)
    return out


@jit
def _rasterize_tin_serial(vx, vy, vz, tri, bnd, col0, row_top, res, height, width, owner):
    """:func:`_rasterize_tin` without threads (for forked worker processes)."""
    out = np.full((height, width), np.nan)
    track = owner.shape[0] == height and owner.shape[1] == width and height > 0
    if track:
        owner[:, :] = -1
    _rasterize_range(vx, vy, vz, tri, bnd, 0, tri.shape[0], col0, row_top, res, out, owner, track)
    return out


@jit
def _max_into(out, x, y, z, col0, row_top, res):
    """Raise ``out`` (NaN = empty) to the highest point per cell, in place."""
    height, width = out.shape
    for i in range(x.size):
        c = int(np.floor(x[i] / res - col0))
        r = int(np.floor(row_top - y[i] / res))
        if c < 0 or c >= width or r < 0 or r >= height:
            continue
        v = out[r, c]
        if not (v >= z[i]):  # NaN or lower
            out[r, c] = z[i]


@jit
def _rasterize_max(x, y, z, col0, row_top, res, height, width):
    """Highest point per cell (local frame); NaN where a cell holds no point.

    A point on a cell boundary goes to the cell east / south of it
    (``floor``), as rasterio's ``rowcol`` does.
    """
    out = np.full((height, width), np.nan)
    _max_into(out, x, y, z, col0, row_top, res)
    return out


@jit
def _extreme_points(x, y):
    """Indices of the points extreme in x, y, x+y and x-y (8 directions), one pass."""
    ids = np.zeros(8, np.int64)
    best = np.empty(8)
    best[:] = np.inf
    for i in range(x.size):
        xi, yi = x[i], y[i]
        vals = (xi, yi, xi + yi, xi - yi, -xi, -yi, -(xi + yi), -(xi - yi))
        for k in range(8):
            if vals[k] < best[k]:
                best[k] = vals[k]
                ids[k] = i
    return ids


@jit
def _outside_convex(x, y, px, py):
    """True for points not strictly inside the convex polygon (px, py) (CCW)."""
    n = x.size
    k = px.size
    out = np.zeros(n, np.bool_)
    for i in range(n):
        for e in range(k):
            f = (e + 1) % k
            if (px[f] - px[e]) * (y[i] - py[e]) - (py[f] - py[e]) * (x[i] - px[e]) <= 0.0:
                out[i] = True
                break
    return out


@jit
def _circumcircles(vx, vy, tri, sel):
    """Centres (x, y) and radii of the circumcircles of ``tri[sel]``; inf radius if flat.

    The radius gets a small safety margin against rounding.
    """
    k = sel.size
    cx_out = np.empty(k)
    cy_out = np.empty(k)
    r_out = np.empty(k)
    for j in range(k):
        t = sel[j]
        ax, ay = vx[tri[t, 0]], vy[tri[t, 0]]
        bx, by = vx[tri[t, 1]] - ax, vy[tri[t, 1]] - ay
        cx, cy = vx[tri[t, 2]] - ax, vy[tri[t, 2]] - ay
        d = 2.0 * (bx * cy - by * cx)
        if d == 0.0:
            cx_out[j], cy_out[j], r_out[j] = ax, ay, np.inf
            continue
        b2 = bx * bx + by * by
        c2 = cx * cx + cy * cy
        ux = (cy * b2 - by * c2) / d
        uy = (bx * c2 - cx * b2) / d
        cx_out[j] = ax + ux
        cy_out[j] = ay + uy
        r_out[j] = np.sqrt(ux * ux + uy * uy) * (1.0 + 1e-9) + 1e-9
    return cx_out, cy_out, r_out


@jit
def _unseen_point_in_disks(x, y, seen, cx, cy, r):
    """True if a point not ``seen`` by a tile lies in any of the disks.

    x, y are all points (local frame); the disks are circumcircles of triangles
    found with only the seen points.  One pass over the points.
    """
    k = cx.size
    bx0 = np.empty(k)
    bx1 = np.empty(k)
    by0 = np.empty(k)
    by1 = np.empty(k)
    r2 = np.empty(k)
    for j in range(k):
        bx0[j], bx1[j] = cx[j] - r[j], cx[j] + r[j]
        by0[j], by1[j] = cy[j] - r[j], cy[j] + r[j]
        r2[j] = r[j] * r[j]
    for i in range(x.size):
        if seen[i]:
            continue
        xi, yi = x[i], y[i]
        for j in range(k):
            if xi < bx0[j] or xi > bx1[j] or yi < by0[j] or yi > by1[j]:
                continue
            if (xi - cx[j]) ** 2 + (yi - cy[j]) ** 2 <= r2[j]:
                return True
    return False


@jit(inline="always")
def _ring_dist2(xi, yi, px, py):
    """Squared distance of one point to the closed polyline (px, py)."""
    k = px.size
    best = np.inf
    for e in range(k):
        f = (e + 1) % k
        ex, ey = px[f] - px[e], py[f] - py[e]
        L2 = ex * ex + ey * ey
        t = 0.0
        if L2 > 0.0:
            t = ((xi - px[e]) * ex + (yi - py[e]) * ey) / L2
            t = min(max(t, 0.0), 1.0)
        dx = px[e] + t * ex - xi
        dy = py[e] + t * ey - yi
        d = dx * dx + dy * dy
        if d < best:
            best = d
    return best


@jit
def _dist_to_ring(x, y, px, py):
    """Distance of each point to the closed polyline (px, py) (e.g. the hull boundary)."""
    n = x.size
    out = np.empty(n)
    for i in range(n):
        out[i] = np.sqrt(_ring_dist2(x[i], y[i], px, py))
    return out


@jit
def _dist_to_ring_capped(x, y, px, py, qx, qy, cap):
    """Distance to the closed ring (px, py), exact up to ``cap``, a lower bound above it.

    (qx, qy) is a convex polygon (counter-clockwise) inside the ring's convex
    polygon (e.g. the hull's extreme points).  A point at distance d inside
    it is at least d from the ring, so points deeper than ``cap`` skip the
    loop over the ring's edges and get d instead: ``out <= cap`` is exact.
    """
    n = x.size
    kq = qx.size
    nx = np.zeros(kq)  # unit inward normals of the inner polygon's edges
    ny = np.zeros(kq)
    for e in range(kq):
        f = (e + 1) % kq
        ex, ey = qx[f] - qx[e], qy[f] - qy[e]
        L = np.sqrt(ex * ex + ey * ey)
        if L > 0.0:
            nx[e], ny[e] = -ey / L, ex / L
    out = np.empty(n)
    for i in range(n):
        lb = np.inf
        for e in range(kq):
            d = nx[e] * (x[i] - qx[e]) + ny[e] * (y[i] - qy[e])
            if d < lb:
                lb = d
        if kq >= 3 and lb > cap:
            out[i] = lb
            continue
        out[i] = np.sqrt(_ring_dist2(x[i], y[i], px, py))
    return out
