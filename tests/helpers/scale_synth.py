"""Synthetic DSM scene and stations shared by the tests/batch modules."""

import os

import numpy as np
import pandas as pd

from gisvis.grid import Grid, to_crs

RD = "EPSG:28992"
GRID = Grid(1000.0, 2200.0, 1.0, 200, 200, to_crs(RD))
MAXD = 25.0


def scene():
    rng = np.random.default_rng(3)
    dsm = np.zeros(GRID.shape)
    for _ in range(60):
        r, c = rng.integers(0, 192, 2)
        # quarter metres: exact in the float32 GeoTIFF
        dsm[r:r + rng.integers(2, 9), c:c + rng.integers(2, 9)] = round(rng.uniform(3, 30) * 4) / 4
    return dsm


def street_stations(n, seed=11):
    rng = np.random.default_rng(seed)
    dsm = scene()
    xs, ys = [], []
    while len(xs) < n:
        x, y = rng.uniform(1002, 1198), rng.uniform(2002, 2198)
        if dsm[int(2200 - y), int(x - 1000)] == 0:
            xs.append(x)
            ys.append(y)
    return pd.DataFrame({"id": [f"s{i:03d}" for i in range(n)], "x": xs, "y": ys})


SESSIONS = ("tall_buildings", "high_rise")  # the two shortest sample logs


class KillFirstTask:
    """Worker-plugin body: the first partition task to start kills its worker process.

    Tests combine it with ``distributed.WorkerPlugin`` (imported lazily there).
    """

    name = "gisvis-test-kill-first"

    def __init__(self, marker):
        self.marker = marker

    def setup(self, worker):
        pass

    def teardown(self, worker):
        pass

    def transition(self, key, start, finish, **kw):
        if finish == "executing" and str(key).startswith("gisvis-_run_item") \
                and not os.path.exists(self.marker):
            open(self.marker, "w").close()
            os._exit(1)
