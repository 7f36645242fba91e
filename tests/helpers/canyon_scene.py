"""The analytic canyon scene shared by the shadow-matching and uncertainty tests.

Flat-roofed boxes on flat ground, with their exact horizon (ray/slab intersection) as the
independent truth.
"""

import numpy as np
import pandas as pd

from gisvis.grid import Grid

RES = 0.5
X0, Y0, SIZE = 1000.0, 2000.0, 200.0
# Flat-roofed boxes (local u0, u1, v0, v1, height) along an east-west street
# (v 95..110) with gaps, so the pattern of blocked satellites pins the position.
BOXES = [
    (20, 60, 110, 140, 30.0), (66, 100, 110, 150, 45.0), (108, 150, 110, 135, 25.0),
    (20, 55, 70, 95, 35.0), (60, 110, 60, 95, 20.0), (118, 160, 75, 95, 40.0),
]
EYE_M = 1.5


def canyon_dsm():
    """The box scene as a 0.5 m DSM (box edges on cell edges) and its Grid."""
    return flat_dsm(BOXES)


def in_box(x, y, margin=0.0):
    u, v = np.asarray(x) - X0, np.asarray(y) - Y0
    out = np.zeros(np.shape(u), bool)
    for u0, u1, v0, v1, _ in BOXES:
        out |= (u > u0 - margin) & (u < u1 + margin) & (v > v0 - margin) & (v < v1 + margin)
    return out


def analytic_horizon(x, y, az_deg, z0=EYE_M, max_d=300.0):
    """Exact horizon elevation of the boxes (ray/slab intersection; -inf if none)."""
    u, v = x - X0, y - Y0
    a = np.radians(np.asarray(az_deg, float))
    dx, dy = np.sin(a), np.cos(a)
    best = np.full(a.shape, -np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for u0, u1, v0, v1, h in BOXES:
            t1, t2 = (u0 - u) / dx, (u1 - u) / dx
            s1, s2 = (v0 - v) / dy, (v1 - v) / dy
            tmin = np.where(dx == 0, -np.inf, np.minimum(t1, t2))
            tmax = np.where(dx == 0, np.inf, np.maximum(t1, t2))
            smin = np.where(dy == 0, -np.inf, np.minimum(s1, s2))
            smax = np.where(dy == 0, np.inf, np.maximum(s1, s2))
            te, tx = np.maximum(tmin, smin), np.minimum(tmax, smax)
            hit = (te <= tx) & (te > 0) & (te < max_d)
            best = np.where(hit, np.maximum(best, np.degrees(np.arctan((h - z0) / te))), best)
    return best


def synthetic_session(tx, ty, *, n_epochs=20, n_sats=30, seed=1, margin_deg=0.5):
    """Random sky; LOS exactly from the analytic horizon at (tx, ty)."""
    rng = np.random.default_rng(seed)
    az = rng.uniform(0, 360, (n_epochs, n_sats))
    el = rng.uniform(10, 80, (n_epochs, n_sats))
    h = analytic_horizon(tx, ty, az.ravel()).reshape(az.shape)
    h = np.where(np.isfinite(h), h, -1.0)
    keep = np.abs(el - h) > margin_deg  # no satellite grazing a roof edge
    los = el > h
    ep = np.repeat(np.arange(n_epochs)[:, None], n_sats, 1)
    sv = np.tile(np.array([f"G{i + 1:02d}" for i in range(n_sats)]), (n_epochs, 1))
    return pd.DataFrame({"gps_time_ns": ep[keep] * 1_000_000_000, "sv": sv[keep],
                         "az_deg": az[keep], "el_deg": el[keep],
                         "cn0_dbhz": np.where(los[keep], 45.0, 22.0), "los": los[keep]})


def flat_dsm(boxes=()):
    """An open field: flat ground at 0 m, optionally with boxes (u0, u1, v0, v1, h)."""
    n = int(SIZE / RES)
    g = Grid(X0, Y0 + SIZE, RES, n, n, "EPSG:28992")
    xs, ys = g.cell_centers()
    uu, vv = np.meshgrid(xs - X0, ys - Y0)
    z = np.zeros((n, n))
    for u0, u1, v0, v1, h in boxes:
        z[(uu > u0) & (uu < u1) & (vv > v0) & (vv < v1)] = h
    return z, g


