"""The seeded candidate-grid kernel reads flat offsets with no bounds tests.

Its safety argument (cells of entries in range lie inside the DSM; chunk and
tile boxes lie inside the padded windows) is checked here by running it with
numba's bounds checking switched on, in a fresh process and cache, over grids
that reach past the DSM's edges and corners, with nodata, and comparing with
the plain gather kernel.
"""

import os
import subprocess
import sys

CODE = r"""
import numpy as np
from gisvis.grid import Grid
from gisvis.horizon import horizon_grid

rng = np.random.default_rng(3)
dsm = rng.uniform(0.0, 20.0, (90, 70))
dsm[rng.random(dsm.shape) < 0.02] = np.nan
dsm[30:40, 20:45] = 35.0
g = Grid(0.0, 45.0, 0.5, 70, 90)
n = 0
for x, y in [(0.3, 44.7), (34.8, 0.2), (17.5, 22.5), (0.2, 0.2), (34.9, 44.9)]:
    for hw in (4.0, 12.0):
        for dist in (15.0, 60.0):
            kw = dict(half_width_m=hw, spacing_m=1.0, max_distance_m=dist, step_deg=3.0)
            fast = horizon_grid((dsm, g), x, y, **kw)
            plain = horizon_grid((dsm, g), x, y, _fast=False, **kw)
            for f in ("el_deg", "dist_m", "edge"):
                assert np.array_equal(getattr(fast, f), getattr(plain, f), equal_nan=True), f
            n += 1
print("OK", n)
"""


def test_seeded_grid_reads_stay_in_bounds(tmp_path):
    env = dict(os.environ, NUMBA_BOUNDSCHECK="1", NUMBA_CACHE_DIR=str(tmp_path))
    r = subprocess.run([sys.executable, "-c", CODE], env=env, capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.split() == ["OK", "20"]
