"""Real DSMs: Göteborg (1 m, EPSG:3007) and Delft AHN3 LiDAR (0.5 m, EPSG:28992).

Points were picked by inspecting the rasters: a street a few metres wide
between tall buildings, an open square, a canal.  Skipped when the shared data
are absent.
"""

import numpy as np
import pytest

from gisvis.horizon import compute_horizon, compute_horizons, horizon_grid, load_dsm
from gisvis.horizon import _reference as R

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def goteborg(shared_data):
    p = shared_data / "dsm" / "goteborg_DSM.tif"
    if not p.exists():
        pytest.skip(f"{p} missing")
    return p


GBG_CANYON = (147825.5, 6398708.5)  # 6 m street between 15-45 m buildings
GBG_OPEN = (147923.5, 6398587.5)    # open ground, 24 m to the nearest building


def test_goteborg_canyon_high_open_low(goteborg):
    canyon, open_ = compute_horizons(goteborg, *zip(GBG_CANYON, GBG_OPEN))
    assert np.median(canyon.el_deg) > 45
    assert np.median(open_.el_deg) < 25
    assert np.median(canyon.el_deg) > np.median(open_.el_deg) + 25
    # The canyon is walled on two opposite sides, open along the street.
    assert canyon.el_deg.max() > 70 and canyon.el_deg.min() < 35
    # 300 m range leaves the 234 m DSM everywhere: flagged, values kept.
    assert canyon.edge.all() and np.isfinite(canyon.el_deg).all()
    # Eye 1.5 m above the bilinear surface (street level).
    dsm, grid = load_dsm(goteborg)
    r, c = grid.rowcol(*GBG_CANYON)
    assert canyon.observer[2] == pytest.approx(dsm[int(r), int(c)] + 1.5, abs=0.5)


def test_goteborg_equals_bruteforce_and_sector_bounds(goteborg):
    dsm, grid = load_dsm(goteborg)
    x, y = GBG_CANYON[0] + 0.137, GBG_CANYON[1] - 0.261
    m = compute_horizon((dsm, grid), x, y, step_deg=10, max_distance_m=150)
    ref = R.ray_mask(dsm, grid, x, y, m.observer[2], m.az_deg, 150)
    np.testing.assert_allclose(m.el_deg, ref["el_deg"], atol=1e-9)
    s = compute_horizon((dsm, grid), x, y, step_deg=10, max_distance_m=150, mode="sector")
    assert np.all(s.el_deg >= m.el_deg - 1e-12)


@pytest.fixture(scope="module")
def delft_dsm(shared_data):
    p = shared_data / "lidar" / "ahn3_cropped_1.laz"
    if not p.exists():
        pytest.skip(f"{p} missing")
    from scipy import ndimage

    from gisvis.dem.build import points_to_dem
    from gisvis.pointcloud import read_points

    cloud = read_points(p, crs="EPSG:28992")
    # A quick 0.5 m DSM: highest point per cell (the DEM stage's "max" method),
    # holes filled from the nearest cell.
    dsm, g = points_to_dem(cloud, res_m=0.5, method="max")
    idx = ndimage.distance_transform_edt(np.isnan(dsm), return_distances=False,
                                         return_indices=True)
    return dsm[tuple(idx)], g


DELFT_CANAL = (84986.25, 447601.75)   # middle of the ~35 m wide canal
DELFT_STREET = (84892.25, 447479.25)  # row-house street, 4 m between facades


def test_delft_canal_low_street_high(delft_dsm):
    canal, street = compute_horizons(delft_dsm, *zip(DELFT_CANAL, DELFT_STREET))
    assert canal.observer[2] == pytest.approx(-0.5 + 1.5, abs=0.3)  # water at ~-0.5 m NAP
    assert np.median(street.el_deg) > 55
    assert np.median(canal.el_deg) < 40
    assert np.median(street.el_deg) > np.median(canal.el_deg) + 20


def test_delft_candidate_grid_matches_stations(delft_dsm):
    dsm, g = delft_dsm
    hg = horizon_grid(delft_dsm, *DELFT_STREET, half_width_m=2, spacing_m=1.0, step_deg=2)
    xx, yy = np.meshgrid(hg.xs, hg.ys)
    ms = compute_horizons(delft_dsm, xx.ravel(), yy.ravel(), step_deg=2)
    np.testing.assert_allclose(hg.el_deg.reshape(-1, 180), [m.el_deg for m in ms], atol=1e-9)


def grass_horizon(tif, crs, x, y, step_deg, max_distance_m):
    """Run GRASS r.horizon in point mode (compass azimuths, degrees) in a temp location."""
    import shutil
    import subprocess
    import tempfile

    grass = shutil.which("grass")
    if grass is None:
        pytest.skip("GRASS GIS (grass) not installed")
    with tempfile.TemporaryDirectory() as tmp:
        script = f"{tmp}/run.sh"
        with open(script, "w") as fh:
            fh.write("#!/bin/bash\nset -e\n"
                     f"r.in.gdal input={tif} output=dsm -o --quiet\n"
                     "g.region raster=dsm\n"
                     f"r.horizon -d -c elevation=dsm coordinates={x},{y} step={step_deg} "
                     f"maxdistance={max_distance_m} file=- --quiet\n")
        import os

        os.chmod(script, 0o755)
        out = subprocess.run([grass, "--tmp-location", crs, "--exec", script],
                             capture_output=True, text=True, timeout=300)
    rows = [ln.split(",") for ln in out.stdout.splitlines() if ln[:1].isdigit()]
    if not rows:
        pytest.skip(f"r.horizon gave no output: {out.stderr[-300:]}")
    a = np.array(rows, float)
    return dict(zip(np.round(a[:, 0], 6) % 360, a[:, 1]))


def test_goteborg_against_grass_r_horizon(goteborg):
    # r.horizon: eye at the DEM value of the point (no observer height), true
    # north with -c, and the DSM sampled at points every cell along the ray,
    # taking the nearest cell and the sample's distance.  Our exact traversal
    # uses every crossed cell at its nearest point, so it is >= r.horizon up to
    # sampling noise; where r.horizon steps over a building corner between two
    # samples it reads lower.
    x, y = GBG_CANYON
    dsm, grid = load_dsm(goteborg)
    r, c = grid.rowcol(x, y)
    z = float(dsm[int(r), int(c)])
    ours = compute_horizon(goteborg, x, y, z=z, step_deg=10, north="true")
    gr = grass_horizon(goteborg, "EPSG:3007", x, y, 10, 300)
    theirs = np.array([gr[a] for a in ours.az_deg])
    diff = ours.el_deg - theirs
    assert np.all(diff > -0.5)
    assert 0 <= np.median(diff) < 5
    assert np.mean(np.abs(diff) < 5) > 0.75
