"""PDAL's statistical outlier filter written out by brute force (an O(N^2) reference).

``filters.outlier`` (method "statistical"): each point's mean distance to its ``k`` nearest
neighbours; outliers lie above ``mean + multiplier * stdev`` of those means (``stdev`` with
``N - 1``).  No tree: the full distance row of every point, for a few thousand points.
"""

import numpy as np


def brute_mean_knn(x, y, z, k):
    """Mean distance to the k nearest other points, from the full N x N distances."""
    p = np.column_stack((x, y, z))
    out = np.empty(len(p))
    for i in range(len(p)):
        d = np.sqrt(((p - p[i]) ** 2).sum(axis=1))
        d = np.delete(d, i)  # the point itself; its duplicates stay as neighbours at 0
        out[i] = np.sort(d)[:k].mean()
    return out


def brute_outliers(x, y, z, k, mult):
    """True for PDAL's statistical outliers."""
    d = brute_mean_knn(x, y, z, k)
    n = d.size
    mean = d.sum() / n
    stdev = np.sqrt(((d - mean) ** 2).sum() / (n - 1))
    return d > mean + mult * stdev
