"""Numba kernels of the batch layer (private; used by :mod:`gisvis.batch.dem_streamed`)."""

from __future__ import annotations

import numpy as np

from gisvis._jit import jit


@jit
def _tile_index(v, tile_m, n_tiles):
    """``clip(floor(v / tile_m), 0, n_tiles - 1)`` as an int."""
    t = np.floor(v / tile_m)
    if t < 0.0:
        return 0
    if t > n_tiles - 1:
        return n_tiles - 1
    return int(t)


@jit
def _bucket_by_tile(x, y, z, x0, y_top, tile_m, buf, nty, ntx):
    """Group points by every tile whose bounds grown by ``buf`` hold them (one copy each).

    Tile (ty, tx) covers x in [x0 + tx * tile_m, ...) and y below y_top - ty * tile_m,
    clipped to the grid (points beyond the edge go to the edge tiles), with the same
    arithmetic as numpy's ``clip(floor((x - buf - x0) / tile_m), 0, ntx - 1)``.

    Returns
    -------
    offsets : int64 (nty * ntx + 1,)
        Rows ``offsets[t]:offsets[t + 1]`` of ``xyz`` belong to tile ``t = ty * ntx + tx``.
    xyz : float64 (total, 3)
        The points, tile by tile, in input order within a tile.
    """
    n = x.size
    nt = nty * ntx
    lo_x = np.empty(n, np.int64)
    hi_x = np.empty(n, np.int64)
    lo_y = np.empty(n, np.int64)
    hi_y = np.empty(n, np.int64)
    counts = np.zeros(nt, np.int64)
    for i in range(n):
        a = _tile_index(x[i] - buf - x0, tile_m, ntx)
        b = _tile_index(x[i] + buf - x0, tile_m, ntx)
        c = _tile_index(y_top - y[i] - buf, tile_m, nty)
        d = _tile_index(y_top - y[i] + buf, tile_m, nty)
        lo_x[i], hi_x[i], lo_y[i], hi_y[i] = a, b, c, d
        for ty in range(c, d + 1):
            for tx in range(a, b + 1):
                counts[ty * ntx + tx] += 1
    offsets = np.zeros(nt + 1, np.int64)
    for t in range(nt):
        offsets[t + 1] = offsets[t] + counts[t]
    pos = offsets[:nt].copy()
    xyz = np.empty((offsets[nt], 3))
    for i in range(n):
        for ty in range(lo_y[i], hi_y[i] + 1):
            for tx in range(lo_x[i], hi_x[i] + 1):
                t = ty * ntx + tx
                k = pos[t]
                xyz[k, 0] = x[i]
                xyz[k, 1] = y[i]
                xyz[k, 2] = z[i]
                pos[t] = k + 1
    return offsets, xyz


@jit
def _xyz_in_box(xyz, x0, y0, x1, y1):
    """Columns x, y, z (contiguous copies) of the rows of ``xyz`` inside the closed box."""
    n = xyz.shape[0]
    m = 0
    for i in range(n):
        if xyz[i, 0] >= x0 and xyz[i, 0] <= x1 and xyz[i, 1] >= y0 and xyz[i, 1] <= y1:
            m += 1
    x = np.empty(m)
    y = np.empty(m)
    z = np.empty(m)
    k = 0
    for i in range(n):
        if xyz[i, 0] >= x0 and xyz[i, 0] <= x1 and xyz[i, 1] >= y0 and xyz[i, 1] <= y1:
            x[k], y[k], z[k] = xyz[i, 0], xyz[i, 1], xyz[i, 2]
            k += 1
    return x, y, z
