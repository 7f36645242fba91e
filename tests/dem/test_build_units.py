"""``res_m`` and the other ``_m`` options of the DSM build are metres whatever the CRS (issue #21)."""

import json

import numpy as np
import pytest

from gisvis.dem.build import build_dem
from gisvis.errors import CRSError
from gisvis.io.raster import read_raster

FT = 0.3048


def _cloud(seed=3):
    """Flat ground with two boxes, 60 m x 60 m, in metres."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 60, 40_000)
    y = rng.uniform(0, 60, 40_000)
    z = np.where((x > 10) & (x < 25) & (y > 30) & (y < 50), 12.0, 0.0)
    z = np.where((x > 35) & (x < 55) & (y > 5) & (y < 20), 20.0, z)
    return x + 1000.0, y + 2000.0, z


def _write_xyz(path, x, y, z):
    np.savetxt(path, np.column_stack([x, y, z]), fmt="%.6f")
    return path


def test_a_feet_cloud_gets_half_metre_cells_and_the_metric_surface(tmp_path):
    x, y, z = _cloud()
    metric = build_dem(_write_xyz(tmp_path / "m.xyz", x, y, z), tmp_path / "m.tif",
                       res_m=0.5, crs="EPSG:28992", quiet=True)
    feet = build_dem(_write_xyz(tmp_path / "f.xyz", x / FT, y / FT, z / FT), tmp_path / "f.tif",
                     res_m=0.5, crs="EPSG:2992", max_edge_m=5.0, quiet=True)
    a, ga = read_raster(metric)
    b, gb = read_raster(feet)
    assert gb.res == pytest.approx(0.5 / FT)                 # 1.64 ft cells: 0.5 m
    assert b.shape == a.shape                                # the same cells, in feet
    assert gb.x0 * FT == pytest.approx(ga.x0, abs=1e-6)
    both = np.isfinite(a) & np.isfinite(b)
    assert both.mean() > 0.95
    np.testing.assert_allclose(b[both] * FT, a[both], atol=1e-3)   # heights in feet
    import rasterio
    with rasterio.open(feet) as ds:
        prov = json.loads(ds.tags()["gisvis_provenance"])
    p = prov.get("params", prov)
    assert p["res_m"] == 0.5 and p["max_edge_m"] == 5.0 and p["crs_unit"] == "foot"


def test_a_geographic_cloud_is_refused_by_unit(tmp_path):
    x, y, z = _cloud()
    with pytest.raises(CRSError, match="geographic"):
        build_dem(_write_xyz(tmp_path / "g.xyz", x / 1e5, y / 1e5 + 40, z), tmp_path / "g.tif",
                  crs="EPSG:4326", quiet=True)
    assert not (tmp_path / "g.tif").exists()
