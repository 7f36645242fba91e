"""Fixtures of the viz tests: synthetic sky masks and a small run folder."""

import numpy as np
import pytest
from viz_helpers import make_mask


@pytest.fixture
def uniform_mask():
    return make_mask(np.full(360, 30.0))


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory):
    """The demo's DEM and horizon outputs (DSM, sky masks GeoPackage/GeoJSON) in a temp folder.

    The shipped sample DSM stands in for the one the demo rebuilds from the LAZ
    (``tests/test_demo.py`` runs the whole demo), which keeps these tests fast.
    """
    import shutil

    from gisvis.demo import _HORIZON, _gpkg_to_geojson
    from gisvis.batch.horizons import horizon_batch, read_stations
    from gisvis.sample import sample_paths

    src = sample_paths()
    out = tmp_path_factory.mktemp("demo_run")
    shutil.copy(src["dsm"], out / "campus_dsm.tif")
    horizon_batch(out / "campus_dsm.tif", read_stations(src["stations"], crs="EPSG:5186"),
                  out / "skymasks.gpkg", progress=False, **_HORIZON)
    _gpkg_to_geojson(out / "skymasks.gpkg", out / "skymasks.geojson", False)
    return out
