"""Horizons against whitebox-workflows' ``skyline_analysis`` (second peer after GRASS).

What whitebox-workflows 2.0 gives and how it is compared:

* Its output is one horizon trace per station: a 2D LineString with one
  vertex per azimuth step.  Vertex ``k`` holds the horizon found along the
  compass azimuth ``k`` degrees (clockwise from grid north), but it is placed
  at the *mathematical* angle ``k`` (counter-clockwise from east): a wall east
  of the station shows up north of it in the trace.  Only the vertex's
  distance from the station is therefore used.
* It samples the DSM along the ray and reports the sampled cell's centre.  Our
  exact traversal takes the nearest point of every crossed cell above the eye
  (the farthest below it), so:

  - its distances are longer than ours by up to a cell diagonal where it hits
    the same cell (wall faces: about half a cell);
  - the elevation implied by its point (the DSM height of the cell that holds
    the point, seen from the same eye) can never exceed ours: that point lies
    on our ray, inside a cell our traversal crossed.

* The eye is set to the station's DSM cell + 1.5 m on both sides
  (``observer_hgt_offset=1.5``; ``compute_horizon(z=...)``).

Skipped when whitebox-workflows is not installed.  It misreads compressed
GeoTIFFs (deflate or LZW with the floating-point predictor: it sees values of
~1e-38), so the DSM is handed over uncompressed (``write_raster(...,
compress="none")``).
"""

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest

from gisvis.grid import Grid, to_crs
from gisvis.horizon import compute_horizon, load_dsm
from gisvis.io.raster import write_raster

wbw = pytest.importorskip("whitebox_workflows", reason="whitebox-workflows not installed")


def skyline_distances(dsm, grid, x, y, height_m, max_dist_m):
    """whitebox-workflows' horizon distance (m) at compass azimuths 0, 1, ..., 359."""
    import geopandas as gpd
    import shapely

    with tempfile.TemporaryDirectory() as tmp:
        tif, pts, out = Path(tmp, "dsm.tif"), Path(tmp, "pts.shp"), Path(tmp, "sky.shp")
        write_raster(tif, dsm, grid, compress="none")  # it misreads compressed tiles
        gpd.GeoDataFrame({"id": [1]}, geometry=[shapely.Point(x, y)], crs=grid.crs).to_file(pts)
        env = wbw.WbEnvironment()
        env.verbose = False
        env.skyline_analysis(env.read_raster(str(tif)), env.read_vector(str(pts)),
                             max_dist=max_dist_m, observer_hgt_offset=height_m,
                             output_as_polygons=False, az_fraction=1.0, output_path=str(out),
                             report_path=str(Path(tmp, "report.html")))
        xy = np.array(gpd.read_file(out).geometry.iloc[0].coords)[:, :2]
    assert len(xy) == 360
    return np.hypot(xy[:, 0] - x, xy[:, 1] - y)


def implied_elevation(dsm, grid, x, y, z0, dist_m):
    """Elevation (deg) of the DSM cell at ``dist_m`` along each compass azimuth."""
    az = np.radians(np.arange(dist_m.size, dtype=float))
    r, c = grid.rowcol(x + dist_m * np.sin(az), y + dist_m * np.cos(az))
    r = np.clip(np.floor(r).astype(int), 0, grid.height - 1)
    c = np.clip(np.floor(c).astype(int), 0, grid.width - 1)
    return np.degrees(np.arctan2(dsm[r, c] - z0, dist_m))


def test_wall_against_whitebox_skyline():
    # A 10 m wall, cells 140-143 (x 1070-1072 m), across the whole 100 m DSM;
    # the eye 1.5 m above flat ground at x 1050.25: the wall face is 19.75 m east.
    grid = Grid(1000.0, 1100.0, 0.5, 200, 200, to_crs("EPSG:28992"))
    dsm = np.zeros(grid.shape)
    dsm[:, 140:144] = 10.0
    x = y = 1050.25
    theirs = skyline_distances(dsm, grid, x, y, 1.5, 100.0)
    ours = compute_horizon((dsm, grid), x, y, z=1.5, max_distance_m=100.0)
    az = np.arange(360)
    on_wall = (az >= 30) & (az <= 150)  # the wall's ends are 49.75 m north and south
    face = 19.75 / np.sin(np.radians(az[on_wall]))
    np.testing.assert_allclose(ours.dist_m[on_wall], face, rtol=1e-12)
    np.testing.assert_allclose(ours.el_deg[on_wall], np.degrees(np.arctan(8.5 / face)),
                               rtol=1e-12)
    # Theirs: a point in the wall's first column, at most a cell diagonal beyond the face.
    gap = theirs[on_wall] - face
    assert np.all(gap >= 0) and np.all(gap <= math.sqrt(2) * grid.res + 1e-9)
    assert theirs[90] == pytest.approx(20.0)  # the centre of cell 140 at azimuth 90
    el = implied_elevation(dsm, grid, x, y, 1.5, theirs)
    assert np.all(el[on_wall] <= ours.el_deg[on_wall])
    assert np.all(ours.el_deg[on_wall] - el[on_wall] < 1.0)
    # Beyond the wall's ends (azimuths 21.65-158.35 see it) only bare ground
    # below the eye; theirs there ends at the DSM edge, farther than the wall.
    off = (az < 21) | (az > 159)
    assert np.all(ours.el_deg[off] < 0.0)
    assert np.all(theirs[off] > 49.0)


@pytest.mark.slow
@pytest.mark.parametrize("x, y, median_max", [
    (147825.5, 6398708.5, 5.0),  # 6 m street between 15-45 m buildings
    (147923.5, 6398587.5, 1.0),  # open ground, 24 m to the nearest building
    (147800.3, 6398650.7, 2.5),  # courtyard corner, off the cell centre
])
def test_goteborg_against_whitebox_skyline(shared_data, x, y, median_max):
    p = shared_data / "dsm" / "goteborg_DSM.tif"
    if not p.exists():
        pytest.skip(f"{p} missing")
    dsm, grid = load_dsm(p)
    r, c = grid.rowcol(x, y)
    z0 = float(dsm[int(r), int(c)]) + 1.5
    ours = compute_horizon((dsm, grid), x, y, z=z0, max_distance_m=300.0)
    theirs_d = skyline_distances(dsm, grid, x, y, 1.5, 300.0)
    theirs = implied_elevation(dsm, grid, x, y, z0, theirs_d)
    diff = ours.el_deg - theirs
    # Never below theirs (their point lies in a cell we crossed), up to the
    # float32 copy of the heights they read.
    assert diff.min() > -0.1
    # Mostly the same obstruction, seen from its nearest point instead of the
    # cell centre: ours a little higher and a little nearer.
    assert np.median(diff) < median_max
    dd = theirs_d - ours.dist_m
    assert 0.0 < np.median(dd) < 1.5 * grid.res
