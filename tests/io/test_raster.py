import json

import numpy as np
import pytest
import rasterio
from rasterio.transform import Affine

from gisvis.errors import CRSError, InputFormatError, InputNotFoundError, OutputExistsError
from gisvis.grid import Grid, to_crs
from gisvis.io.raster import read_raster, write_raster


@pytest.fixture
def grid():
    return Grid(358700.0, 178000.0, 0.5, 300, 200, to_crs("EPSG:5186"))


@pytest.mark.parametrize("cog", [False, True])
def test_roundtrip_values_nodata_crs_tags(tmp_path, grid, cog):
    rng = np.random.default_rng(1)
    a = rng.normal(50, 10, grid.shape).astype(np.float32).astype(np.float64)
    a[5:9, 7:20] = np.nan
    out = write_raster(tmp_path / "d.tif", a, grid, tags={"gisvis_provenance": {"k": 1}}, cog=cog)
    b, g2 = read_raster(out)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_array_equal(a[~np.isnan(a)], b[~np.isnan(b)])
    assert g2 == grid
    with rasterio.open(out) as src:
        assert src.crs.to_epsg() == 5186
        assert src.profile["tiled"] and src.compression is not None
        assert json.loads(src.tags()["gisvis_provenance"]) == {"k": 1}
        if cog:
            assert src.overviews(1)


def test_windowed_read_equals_slice(tmp_path, grid):
    a = np.arange(grid.width * grid.height, dtype=float).reshape(grid.shape)
    out = write_raster(tmp_path / "d.tif", a, grid)
    w, gw = read_raster(out, window=(20, 30, 50, 40))
    np.testing.assert_array_equal(w, a[20:70, 30:70])
    assert gw.xy(0, 0) == grid.xy(20, 30)
    # clipped at the edges
    w2, gw2 = read_raster(out, window=(-5, 290, 10, 50))
    np.testing.assert_array_equal(w2, a[0:5, 290:300])
    assert gw2.xy(0, 0) == grid.xy(0, 290)


def test_no_crs_refused(tmp_path):
    with pytest.raises(CRSError):
        write_raster(tmp_path / "d.tif", np.zeros((2, 2)), Grid(0, 2, 1, 2, 2))
    assert not (tmp_path / "d.tif").exists()


def test_no_overwrite(tmp_path, grid):
    a = np.zeros(grid.shape)
    write_raster(tmp_path / "d.tif", a, grid)
    with pytest.raises(OutputExistsError):
        write_raster(tmp_path / "d.tif", a, grid)


def test_corrupt_raster(tmp_path, grid):
    out = write_raster(tmp_path / "d.tif", np.zeros(grid.shape), grid)
    data = out.read_bytes()
    (tmp_path / "bad.tif").write_bytes(data[:200])
    with pytest.raises(InputFormatError):
        read_raster(tmp_path / "bad.tif")
    with pytest.raises(InputFormatError):
        read_raster(tmp_path / "nothing.tif")
    with pytest.raises(InputNotFoundError, match="nothing.tif: no such file"):  # as every reader
        read_raster(tmp_path / "nothing.tif")


def test_raster_without_crs_read(tmp_path):
    p = tmp_path / "nocrs.tif"
    with rasterio.open(p, "w", driver="GTiff", width=3, height=3, count=1, dtype="float32",
                       transform=Affine(1, 0, 0, 0, -1, 3)) as dst:  # from_origin warns
        dst.write(np.zeros((1, 3, 3), np.float32))
    with pytest.raises(CRSError, match="no CRS"):
        read_raster(p)
