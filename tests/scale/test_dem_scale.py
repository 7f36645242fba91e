"""Streamed DEM build: equals the untiled build_dem; tiles on dask give the same raster."""

import numpy as np
import pytest

from gisvis.dem.build import build_dem
from gisvis.errors import OutputExistsError, ParameterError
from gisvis.grid import to_crs
from gisvis.pointcloud import PointCloud, write_las
from gisvis.rasterio_io import read_raster
from gisvis.scale.dem import build_dem_streamed, run_dem_streamed


@pytest.fixture(scope="module")
def laz(tmp_path_factory):
    rng = np.random.default_rng(0)
    n = 60_000
    x = rng.uniform(1000, 1120, n)
    y = rng.uniform(5000, 5090, n)
    z = 10 + 3 * np.sin(x / 7) + 12 * (((x // 20) % 2) * ((y // 20) % 2))
    p = tmp_path_factory.mktemp("dem") / "a.laz"
    write_las(p, PointCloud(x, y, z, crs=to_crs("EPSG:28992")))
    return p


@pytest.fixture(scope="module")
def reference(laz, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "ref.tif"
    build_dem(laz, out, res_m=0.5, quiet=True, workers=1)  # untiled: one triangulation
    return read_raster(out)


def same(a, b):
    assert a.shape == b.shape
    assert np.array_equal(np.isnan(a), np.isnan(b))
    assert np.nanmax(np.abs(a - b)) <= 1e-4  # float32 file; untiled vs tiled are bit-equal


def test_streamed_equals_untiled(tmp_path, laz, reference):
    s = run_dem_streamed(laz, tmp_path / "s.tif", tile_size_m=25.0, progress=False, cog=False)
    got, g = read_raster(tmp_path / "s.tif")
    assert g == reference[1]
    same(got, reference[0])
    assert s.n_items == 60_000 and s.n_partitions == 5 * 4


def test_streamed_on_dask_equals_in_process(tmp_path, laz, reference, client):
    out = build_dem_streamed(laz, tmp_path / "d.tif", tile_size_m=30.0, progress=False,
                             client=client)
    got, _ = read_raster(out)
    same(got, reference[0])
    import rasterio
    with rasterio.open(out) as src:  # a tiled COG
        assert src.profile["tiled"]
        assert src.tags(ns="IMAGE_STRUCTURE").get("LAYOUT") == "COG"


def test_max_method_exact(tmp_path, laz):
    ref_p = tmp_path / "m_ref.tif"
    build_dem(laz, ref_p, res_m=1.0, method="max", quiet=True)
    out = build_dem_streamed(laz, tmp_path / "m.tif", res_m=1.0, method="max",
                             tile_size_m=17.0, progress=False, cog=False)
    a, _ = read_raster(ref_p)
    b, _ = read_raster(out)
    assert np.array_equal(a, b, equal_nan=True)


def test_bad_arguments(tmp_path, laz):
    with pytest.raises(ParameterError):
        build_dem_streamed(laz, tmp_path / "x.tif", tile_size_m=0, progress=False)
    with pytest.raises(ParameterError):
        build_dem_streamed(laz, tmp_path / "x.tif", method="idw", progress=False)
    with pytest.raises(ParameterError, match="at most one"):
        build_dem_streamed(laz, tmp_path / "x.tif", workers=2, scheduler="tcp://x:1",
                           progress=False)
    (tmp_path / "e.tif").write_bytes(b"keep")
    with pytest.raises(OutputExistsError):
        build_dem_streamed(laz, tmp_path / "e.tif", progress=False)
    assert (tmp_path / "e.tif").read_bytes() == b"keep"
    assert not list(tmp_path.glob(".*spill*"))
