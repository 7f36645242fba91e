"""gisvis against peer tools: scipy LinearNDInterpolator, gdal_grid, whitebox-workflows."""

import shutil
import subprocess

import numpy as np
import pytest

from gisvis.dem import dedup_points, points_to_dem

from dem_reference import X0, Y0


def scipy_linear(x, y, z, grid):
    """scipy's qhull-based linear interpolation on locally shifted coordinates."""
    from scipy.interpolate import LinearNDInterpolator
    ox, oy = grid.x0, grid.y_top - grid.height * grid.res
    xs, ys = grid.cell_centers()
    cx, cy = np.meshgrid(xs - ox, ys - oy)
    return LinearNDInterpolator(np.column_stack((x - ox, y - oy)), z)(cx, cy)


def gdal_linear(x, y, z, grid, tmp_path):
    """``gdal_grid -a linear`` (GDAL's own Delaunay) on locally shifted coordinates."""
    import rasterio
    ox, oy = grid.x0, grid.y_top - grid.height * grid.res
    csv = tmp_path / "pts.csv"
    np.savetxt(csv, np.column_stack((x - ox, y - oy, z)), delimiter=",", header="x,y,z",
               comments="", fmt="%.17g")
    vrt = tmp_path / "pts.vrt"
    vrt.write_text(
        '<OGRVRTDataSource><OGRVRTLayer name="pts"><SrcDataSource>' + str(csv) +
        '</SrcDataSource><GeometryType>wkbPoint</GeometryType><GeometryField '
        'encoding="PointFromColumns" x="x" y="y" z="z"/></OGRVRTLayer></OGRVRTDataSource>')
    out = tmp_path / "gdal.tif"
    w, h = grid.width * grid.res, grid.height * grid.res
    subprocess.run(["gdal_grid", "-q", "-a", "linear:radius=0:nodata=-9999", "-txe", "0", repr(w),
                    "-tye", repr(h), "0", "-outsize", str(grid.width), str(grid.height),
                    "-ot", "Float64", "-l", "pts", str(vrt), str(out)], check=True,
                   capture_output=True)
    with rasterio.open(out) as src:
        a = src.read(1)
    a[a == -9999] = np.nan
    return a


def _random_cloud(rng, n=3000):
    x = X0 + rng.random(n) * 50
    y = Y0 + rng.random(n) * 35
    z = 10 + 4 * np.sin((x - X0) / 5) * np.cos((y - Y0) / 7) + rng.normal(0, 0.3, n)
    return x, y, z


def test_matches_scipy_linearnd_on_random_cloud(rng):
    x, y, z = _random_cloud(rng)
    dem, grid = points_to_dem((x, y, z))
    ref = scipy_linear(x, y, z, grid)
    assert np.array_equal(np.isnan(dem), np.isnan(ref))
    np.testing.assert_allclose(dem, ref, atol=1e-9, rtol=0)


@pytest.mark.skipif(shutil.which("gdal_grid") is None, reason="gdal_grid not installed "
                    "(apt-get install gdal-bin)")
def test_matches_gdal_grid_linear_on_random_cloud(rng, tmp_path):
    x, y, z = _random_cloud(rng)
    dem, grid = points_to_dem((x, y, z))
    ref = gdal_linear(x, y, z, grid, tmp_path)
    both = np.isfinite(dem) & np.isfinite(ref)
    # GDAL tests "inside a triangle" with a tolerance: it may fill a few hull cells more
    assert (np.isfinite(dem) & ~np.isfinite(ref)).sum() == 0
    assert (~np.isfinite(dem) & np.isfinite(ref)).sum() <= 0.002 * dem.size
    np.testing.assert_allclose(dem[both], ref[both], atol=1e-6, rtol=0)
    assert both.mean() > 0.9


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("gdal_grid") is None, reason="gdal_grid not installed")
def test_matches_gdal_grid_on_delft(delft_laz, tmp_path):
    import laspy
    las = laspy.read(str(delft_laz))
    x, y, z = dedup_points(np.asarray(las.x), np.asarray(las.y), np.asarray(las.z))
    dem, grid = points_to_dem((x, y, z), crs="EPSG:28992")
    ref = gdal_linear(x, y, z, grid, tmp_path)
    both = np.isfinite(dem) & np.isfinite(ref)
    assert both.sum() > 0.95 * np.isfinite(dem).sum()
    np.testing.assert_allclose(dem[both], ref[both], atol=1e-3, rtol=0)


def _whitebox():
    try:
        import whitebox_workflows as wbw
        return wbw
    except Exception:
        return None


@pytest.mark.slow
@pytest.mark.skipif(_whitebox() is None, reason="whitebox-workflows not installed (optional peer)")
def test_matches_whitebox_lidar_tin_gridding(rng, tmp_path):
    import laspy
    wbw = _whitebox()
    x, y, z = _random_cloud(rng, 4000)
    header = laspy.LasHeader(point_format=1, version="1.2")
    header.scales = np.array([0.001] * 3)
    header.offsets = np.array([X0, Y0, 0.0])
    las = laspy.LasData(header)
    las.x, las.y, las.z = x, y, z
    las.return_number = np.ones(x.size, np.uint8)
    las.number_of_returns = np.ones(x.size, np.uint8)
    p = tmp_path / "pts.las"
    las.write(str(p))
    x, y, z = (np.asarray(getattr(laspy.read(str(p)), k)) for k in "xyz")
    wbe = wbw.WbEnvironment()
    wbe.verbose = False
    out = tmp_path / "wb.tif"
    try:
        tool = wbe.lidar.interpolation_gridding.lidar_tin_gridding
        tool(input=str(p), resolution=0.5, output=str(out), interpolation_parameter="elevation",
             returns_included="all")
    except Exception as exc:  # licensing or API differences between versions
        pytest.skip(f"whitebox-workflows lidar_tin_gridding unavailable: {exc}")
    if not out.exists():
        pytest.skip("whitebox-workflows wrote no raster")
    import rasterio
    from gisvis.grid import Grid
    with rasterio.open(out) as src:
        theirs = src.read(1).astype(float)
        theirs[theirs == src.nodata] = np.nan
        wgrid = Grid.from_transform(src.transform, src.width, src.height)
    # whitebox puts its grid origin at the data's corner: evaluate ours on its grid
    ours, _ = points_to_dem((x, y, z), grid=wgrid)
    both = np.isfinite(ours) & np.isfinite(theirs)
    assert both.sum() > 0.8 * np.isfinite(ours).sum()
    # whitebox computes in float32 (1.5 mm on an exact plane): 5 mm tolerance
    np.testing.assert_allclose(ours[both], theirs[both], atol=5e-3, rtol=0)
