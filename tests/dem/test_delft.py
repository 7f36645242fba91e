"""Real data: AHN3 LiDAR of Delft (row houses, street trees, a canal).

``ahn3_cropped_2.laz`` has no CRS in its header; it is RD New (EPSG:28992).
"""

import numpy as np
import pytest

from gisvis.dem import build_dem, dedup_points, points_to_dem
from gisvis.io.raster import read_raster

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def delft(delft_laz):
    import laspy
    las = laspy.read(str(delft_laz))
    return (np.asarray(las.x), np.asarray(las.y), np.asarray(las.z),
            np.asarray(las.classification))


@pytest.fixture(scope="module")
def delft_dsm(delft):
    x, y, z, _ = delft
    return points_to_dem((x, y, z), crs="EPSG:28992", workers=1)


def _cell_max(x, y, z, grid):
    col = np.floor((x - grid.x0) / grid.res).astype(int)
    row = np.floor((grid.y_top - y) / grid.res).astype(int)
    out = np.full(grid.shape, -np.inf)
    np.maximum.at(out, (row, col), z)
    out[np.isinf(out)] = np.nan
    return out


def test_roof_heights_agree_with_building_points(delft, delft_dsm):
    from scipy.ndimage import binary_erosion
    x, y, z, c = delft
    dsm, grid = delft_dsm
    m = c == 6
    roof_max = _cell_max(x[m], y[m], z[m], grid)
    # cells whose 8 neighbours also hold roof points: away from walls and eaves
    core = binary_erosion(np.isfinite(roof_max), np.ones((3, 3), bool))
    assert core.sum() > 5000
    diff = dsm[core] - roof_max[core]
    # Tolerance: AHN3 heights have ~5 cm precision, and a 0.5 m cell on a 45 deg
    # roof spans 0.5 m of height, so the cell's highest point lies up to ~0.25 m
    # above the TIN at the centre; chimneys and dormers give the long tail.
    assert np.median(np.abs(diff)) < 0.15
    assert np.percentile(np.abs(diff), 75) < 0.30
    assert np.median(diff) < 0  # the cell maximum sits above the centre value
    assert 5 < np.median(dsm[core]) < 25  # row-house roofs, metres above NAP


def test_canal_becomes_nodata_with_max_edge(delft, delft_dsm):
    from scipy import ndimage
    from scipy.spatial import cKDTree
    x, y, z, c = delft
    full, grid = delft_dsm
    gapped, _ = points_to_dem((x, y, z), crs="EPSG:28992", max_edge_m=3.0, grid=grid)
    gap = np.isnan(gapped) & np.isfinite(full)
    labels, n = ndimage.label(gap)
    sizes = ndimage.sum(gap, labels, range(1, n + 1))
    canal = labels == (1 + int(np.argmax(sizes)))
    # the canal: one band of > 1500 m^2 without returns, bridged by the TIN without max_edge
    assert canal.sum() * grid.res ** 2 > 1500
    # its cells are far from any return ...
    tree = cKDTree(np.column_stack((x, y)))
    xs, ys = grid.cell_centers()
    rr, cc = np.nonzero(canal)
    d, _ = tree.query(np.column_stack((xs[cc], ys[rr])))
    assert np.median(d) > 1.5
    # ... and lined by the water-class returns (class 9, at canal level ~ -0.4 m NAP)
    w = c == 9
    dist_to_canal = ndimage.distance_transform_edt(~canal) * grid.res
    col = np.floor((x[w] - grid.x0) / grid.res).astype(int)
    row = np.floor((grid.y_top - y[w]) / grid.res).astype(int)
    # (returns survive only on the banks, where triangles are short: within a couple
    # of max_edge lengths of the gap; measured: median 2 m, 90 % within 4.8 m)
    assert np.mean(dist_to_canal[row, col] < 5.0) > 0.8
    assert np.median(z[w]) < 0.5
    # elsewhere (streets, roofs) max_edge changes nothing
    keep = np.isfinite(gapped)
    assert np.array_equal(gapped[keep], full[keep])


def test_agrees_with_scipy_linearnd_to_a_millimetre(delft):
    """scipy LinearNDInterpolator (qhull) on the same deduplicated, shifted points.

    On a 30 m x 40 m crop (~9k points, roofs, walls and street): the point location
    in ``LinearNDInterpolator.__call__`` is very slow on the full tile with scipy 1.17.
    """
    from scipy.interpolate import LinearNDInterpolator
    x, y, z, _ = delft
    m = (x > 85010) & (x < 85040) & (y > 447500) & (y < 447540)
    x, y, z = dedup_points(x[m], y[m], z[m], "max")
    dsm, grid = points_to_dem((x, y, z), crs="EPSG:28992")
    ox, oy = grid.x0, grid.y_top - grid.height * grid.res
    xs, ys = grid.cell_centers()
    cx, cy = np.meshgrid(xs - ox, ys - oy)
    ref = LinearNDInterpolator(np.column_stack((x - ox, y - oy)), z)(cx, cy)
    assert np.array_equal(np.isfinite(ref), np.isfinite(dsm))
    both = np.isfinite(ref)
    assert both.mean() > 0.95
    assert np.max(np.abs(ref[both] - dsm[both])) < 1e-3


@pytest.mark.parametrize("max_edge_m, tile", [(None, 37.0), (3.0, 25.0)])
def test_tiled_equals_untiled_on_delft(delft, delft_dsm, max_edge_m, tile):
    x, y, z, _ = delft
    full, grid = delft_dsm if max_edge_m is None else points_to_dem(
        (x, y, z), crs="EPSG:28992", max_edge_m=max_edge_m, workers=1)
    tiled, _ = points_to_dem((x, y, z), crs="EPSG:28992", max_edge_m=max_edge_m,
                             tile_size_m=tile, workers=2)
    assert np.array_equal(tiled, full, equal_nan=True)


def test_build_dem_on_the_laz_file(delft_laz, delft, tmp_path):
    x, y, z, c = delft
    a = build_dem(delft_laz, tmp_path / "dsm.tif", crs="EPSG:28992", max_edge_m=3.0, quiet=True)
    b = build_dem(delft_laz, tmp_path / "dsm_t.tif", crs="EPSG:28992", max_edge_m=3.0,
                  tile_size_m=30, quiet=True)
    da, ga = read_raster(a)
    db, _ = read_raster(b)
    assert np.array_equal(da, db, equal_nan=True)
    assert ga.crs.to_epsg() == 28992 and ga.res == 0.5
    ref, _ = points_to_dem((x, y, z), crs="EPSG:28992", max_edge_m=3.0, grid=ga)
    np.testing.assert_array_equal(da, ref.astype(np.float32).astype(np.float64))
    g = build_dem(delft_laz, tmp_path / "ground.tif", crs="EPSG:28992", classes=[2],
                  max_edge_m=5.0, quiet=True)
    dg, _ = read_raster(g)
    both = np.isfinite(dg) & np.isfinite(da)
    assert (dg[both] <= da[both] + 0.05).mean() > 0.99  # ground never above the DSM


@pytest.mark.parametrize("name", ["ahn3_cropped_1.laz", "ahn3_cropped_2.laz"])
def test_default_build_equals_single_process_build(delft_laz, name, monkeypatch):
    """Real AHN3 tiles: the default in-memory build (forked strips, per-strip dedup)
    gives the DSM of the whole cloud triangulated in one process, bit for bit."""
    import laspy

    import gisvis.dem.build as B

    path = delft_laz.with_name(name)
    if not path.exists():
        pytest.skip(f"{path} missing")
    las = laspy.read(str(path))
    x, y, z = np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)
    monkeypatch.setattr(B, "_STRIP_POINTS", max(x.size // 5, 1000))  # several strips each
    monkeypatch.setattr(B, "_PARALLEL_POINTS", 1000)
    for me in (None, 2.0):
        one, grid = points_to_dem((x, y, z), crs="EPSG:28992", max_edge_m=me, workers=1)
        auto, g2 = points_to_dem((x, y, z), crs="EPSG:28992", max_edge_m=me)
        assert g2 == grid
        assert np.array_equal(auto, one, equal_nan=True)
