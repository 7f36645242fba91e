"""Rasters with corrupt georeferencing are refused when read (issue 21).

Mutations of the real Goteborg DSM, written at test time with rasterio.
"""

import math
import shutil

import numpy as np
import pytest

from gisvis.errors import InputFormatError
from gisvis.io.raster import read_dsm, read_raster


@pytest.fixture
def dsm_copy(shared_data, tmp_path):
    src = shared_data / "dsm" / "goteborg_DSM.tif"
    if not src.is_file():
        pytest.skip(f"{src} missing")
    dst = tmp_path / "dsm.tif"
    shutil.copyfile(src, dst)
    return src, dst


@pytest.mark.parametrize("k, value", [(0, math.nan), (0, math.inf), (4, math.nan), (2, math.inf)])
def test_non_finite_geotransform_refused(dsm_copy, k, value):
    import rasterio
    from affine import Affine

    _, p = dsm_copy
    with rasterio.open(p, "r+") as ds:
        t = list(ds.transform)[:6]
        t[k] = value
        ds.transform = Affine(*t)
    for reader in (read_raster, read_dsm):
        with pytest.raises(InputFormatError, match=r"dsm\.tif: (corrupt georeferencing|unsupported)"):
            reader(p)


def test_infinite_cells_become_nodata(dsm_copy):
    import rasterio

    src, p = dsm_copy
    with rasterio.open(p, "r+") as ds:
        a = ds.read(1)
        a[5, 7], a[9, 2] = np.inf, -np.inf
        ds.write(a, 1)
    got, grid = read_raster(p)
    ref, ref_grid = read_raster(src)
    assert np.isnan(got[5, 7]) and np.isnan(got[9, 2]) and not np.isinf(got).any()
    ref[5, 7] = ref[9, 2] = np.nan
    np.testing.assert_array_equal(got, ref)
    assert grid == ref_grid

