"""build_dem's filters and --bounds against DSMs built from files pre-filtered with numpy.

The inputs are the real AHN3 points (``../shared/data``), rewritten with laspy as LAS 1.4
point format 6 with injected ASPRS noise (class 7 below the surface, 18 above) and far
outliers.  The reference for each filter is the DSM of a second file holding exactly the
points the filter should keep (selected with plain numpy masks, or the O(N^2) brute force of
tests/pointcloud/test_point_filters.py), so the check is independent of the filter code.
"""

import json

import laspy
import numpy as np
import pytest
import rasterio
from click.testing import CliRunner

from gisvis.cli.main import cli
from gisvis.dem import build_dem
from gisvis.errors import EmptyInputError, ParameterError
from gisvis.dem import points_to_dem
from gisvis.io.raster import open_raster_grid, read_raster
from knn_reference import brute_outliers  # tests/helpers: the O(N^2) reference

RD = "EPSG:28992"


def _write(path, x, y, z, cls, scales, offsets):
    hdr = laspy.LasHeader(version="1.4", point_format=6)
    hdr.scales, hdr.offsets = scales, offsets
    hdr.add_crs(__import__("pyproj").CRS(RD))
    las = laspy.LasData(hdr)
    las.x, las.y, las.z, las.classification = x, y, z, cls
    las.write(str(path))
    return path


@pytest.fixture(scope="module")
def noisy(delft_laz, tmp_path_factory):
    """A 60 x 60 m real patch plus 300 noise points (classes 7, 18) and 30 far outliers."""
    src = laspy.read(str(delft_laz))
    x, y, z = np.asarray(src.x), np.asarray(src.y), np.asarray(src.z)
    cls = np.asarray(src.classification)
    x0, y0 = x.min() + 6, y.min() + 60  # the tile is 72 m x 229 m
    m = (x >= x0) & (x < x0 + 60) & (y >= y0) & (y < y0 + 60)
    x, y, z, cls = x[m], y[m], z[m], cls[m]
    rng = np.random.default_rng(11)
    k = 300
    j = rng.choice(x.size, k, replace=False)
    nx, ny = x[j] + rng.uniform(-0.2, 0.2, k), y[j] + rng.uniform(-0.2, 0.2, k)
    ncls = rng.choice([7, 18], k)
    nz = np.where(ncls == 7, z[j] - rng.uniform(3, 20, k), z[j] + rng.uniform(10, 60, k))
    nx, ny = np.clip(nx, x.min(), x.max()), np.clip(ny, y.min(), y.max())
    d = tmp_path_factory.mktemp("noisy")
    sc, off = src.header.scales, src.header.offsets
    clean = _write(d / "clean.las", x, y, z, cls, sc, off)
    both = _write(d / "noisy.las", np.r_[x, nx], np.r_[y, ny], np.r_[z, nz], np.r_[cls, ncls],
                  sc, off)
    back = laspy.read(str(both))  # the quantised coordinates, as gisvis reads them
    return {"clean": clean, "noisy": both, "n_noise": k, "dir": d, "x": np.asarray(back.x),
            "y": np.asarray(back.y), "z": np.asarray(back.z),
            "cls": np.asarray(back.classification), "sc": sc, "off": off}


def _dsm(path):
    with rasterio.open(path) as src:
        prov = json.loads(src.tags()["gisvis_provenance"])
    return read_raster(path)[0], prov


def _as_written(dem):
    """An in-memory DEM as the GeoTIFF stores it (float32)."""
    return dem.astype(np.float32).astype(np.float64)


def test_noise_dropped_by_default_equals_the_clean_file(noisy, tmp_path):
    a = build_dem(noisy["noisy"], tmp_path / "a.tif", res_m=0.5, quiet=True)
    b = build_dem(noisy["clean"], tmp_path / "b.tif", res_m=0.5, quiet=True)
    (da, pa), (db, _) = _dsm(a), _dsm(b)
    assert np.array_equal(da, db, equal_nan=True)
    assert pa["params"]["filters"]["removed"] == {"noise": noisy["n_noise"]}
    kept = build_dem(noisy["noisy"], tmp_path / "k.tif", res_m=0.5, keep_noise=True, quiet=True)
    dk, pk = _dsm(kept)
    assert not np.array_equal(dk, db, equal_nan=True)
    assert pk["params"]["filters"]["removed"] == {} and pk["params"]["filters"]["keep_noise"]


def test_z_window_equals_numpy_prefiltered_file(noisy, tmp_path):
    x, y, z, c = noisy["x"], noisy["y"], noisy["z"], noisy["cls"]
    keep = (z >= 0.0) & (z <= 15.0) & ~np.isin(c, [7, 18])
    got = build_dem(noisy["noisy"], tmp_path / "g.tif", res_m=0.5, z_min=0.0, z_max=15.0,
                    quiet=True)
    dg, pg = _dsm(got)
    grid, _ = open_raster_grid(got)  # the file's header extent: filters move no grid
    dw = _as_written(points_to_dem(np.column_stack((x[keep], y[keep], z[keep])), grid=grid,
                                   crs=RD)[0])
    assert np.array_equal(dg, dw, equal_nan=True)
    removed = pg["params"]["filters"]["removed"]
    assert removed["noise"] == noisy["n_noise"]
    assert removed["z_window"] == int((~np.isin(c, [7, 18]) & ~((z >= 0) & (z <= 15))).sum())


def test_outlier_filter_equals_brute_force(noisy, tmp_path):
    x, y, z, c = noisy["x"], noisy["y"], noisy["z"], noisy["cls"]
    rng = np.random.default_rng(2)
    sub = np.sort(rng.choice(x.size, 2500, replace=False))
    x, y, z, c = x[sub], y[sub], z[sub], c[sub]
    src = _write(tmp_path / "sub.las", x, y, z, c, noisy["sc"], noisy["off"])
    clean = ~np.isin(c, [7, 18])
    out = brute_outliers(x[clean], y[clean], z[clean], 8, 2.0)
    keep = np.flatnonzero(clean)[~out]
    got = build_dem(src, tmp_path / "g.tif", res_m=1.0, outlier_k=8, quiet=True)
    dg, pg = _dsm(got)
    assert pg["params"]["filters"]["removed"]["outliers"] == int(out.sum()) > 0
    grid, _ = open_raster_grid(got)
    dw = _as_written(points_to_dem(np.column_stack((x[keep], y[keep], z[keep])), grid=grid,
                                   crs=RD)[0])
    assert np.array_equal(dg, dw, equal_nan=True)


def test_bounds_equal_a_numpy_crop(noisy, tmp_path):
    x, y, z, c = noisy["x"], noisy["y"], noisy["z"], noisy["cls"]
    b = (float(x.min() + 10.3), float(y.min() + 12.1), float(x.min() + 40.2),
         float(y.min() + 35.7))
    inside = (x >= b[0]) & (x <= b[2]) & (y >= b[1]) & (y <= b[3]) & ~np.isin(c, [7, 18])
    got = build_dem(noisy["noisy"], tmp_path / "g.tif", res_m=0.5, bounds=b, quiet=True)
    dg, pg = _dsm(got)
    grid, _ = open_raster_grid(got)
    assert grid.x0 <= b[0] and grid.x0 + grid.width * grid.res >= b[2]
    assert grid.width * grid.res < (b[2] - b[0]) + 1.0  # the window, not the file
    dw = _as_written(points_to_dem(np.column_stack((x[inside], y[inside], z[inside])), grid=grid,
                                   crs=RD)[0])
    assert np.array_equal(dg, dw, equal_nan=True)
    assert pg["params"]["bounds"] == pytest.approx(list(b))


def test_tiled_build_with_filters_equals_untiled(noisy, tmp_path):
    kw = dict(res_m=0.5, z_max=20.0, max_edge_m=3.0, quiet=True)
    a = build_dem(noisy["noisy"], tmp_path / "a.tif", **kw)
    t = build_dem(noisy["noisy"], tmp_path / "t.tif", tile_size_m=20.0, **kw)
    (da, pa), (dt, pt) = _dsm(a), _dsm(t)
    assert np.array_equal(da, dt, equal_nan=True)
    assert pa["params"]["filters"]["removed"] == pt["params"]["filters"]["removed"]
    with pytest.raises(ParameterError, match="outlier"):
        build_dem(noisy["noisy"], tmp_path / "x.tif", tile_size_m=20.0, outlier_k=8, quiet=True)


def test_empty_window_after_filters_leaves_no_file(noisy, tmp_path):
    out = tmp_path / "e.tif"
    with pytest.raises(EmptyInputError, match="--z-min/--z-max"):
        build_dem(noisy["noisy"], out, z_min=500.0, quiet=True)
    assert not out.exists()
    r = CliRunner().invoke(cli, ["dem", "build", str(noisy["noisy"]), "-o", str(out),
                                 "--z-min", "500"])
    assert r.exit_code != 0 and not out.exists()
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "no points left after the filters" in lines[0]
    r = CliRunner().invoke(cli, ["dem", "build", str(noisy["noisy"]), "-o", str(out),
                                 "--bounds", "0,0,10,10"])
    assert r.exit_code != 0 and "miss the file's extent" in r.output and not out.exists()


def test_cli_prints_what_each_filter_removed(noisy, tmp_path):
    out = tmp_path / "c.tif"
    r = CliRunner().invoke(cli, ["dem", "build", str(noisy["noisy"]), "-o", str(out),
                                 "--z-max", "20", "--outlier-k", "8", "--res-m", "1"])
    assert r.exit_code == 0, r.output
    _, prov = _dsm(out)
    rem = prov["params"]["filters"]["removed"]
    line = next(ln for ln in r.output.splitlines() if ln.startswith("filters:"))
    assert f"{rem['noise']} noise" in line and f"{rem['z_window']} outside the z window" in line
    assert f"{rem['outliers']} statistical outliers" in line
    r = CliRunner().invoke(cli, ["dem", "build", str(noisy["noisy"]), "-o", str(out),
                                 "--overwrite", "--quiet"])
    assert r.exit_code == 0 and "filters:" not in r.output


def test_streamed_build_takes_the_point_filters_and_bounds(noisy, tmp_path):
    from gisvis.batch.dem_streamed import build_dem_streamed

    x, y = noisy["x"], noisy["y"]
    b = (float(x.min() + 5), float(y.min() + 5), float(x.min() + 50), float(y.min() + 45))
    kw = dict(res_m=0.5, z_max=20.0, max_edge_m=3.0, bounds=b)
    a = build_dem(noisy["noisy"], tmp_path / "a.tif", quiet=True, **kw)
    s = build_dem_streamed(noisy["noisy"], tmp_path / "s.tif", tile_size_m=20.0, cog=False,
                           progress=False, **kw)
    (da, pa), (ds, ps) = _dsm(a), _dsm(s.output)
    assert np.array_equal(da, ds, equal_nan=True)
    assert pa["params"]["filters"]["removed"] == ps["params"]["filters"]["removed"]
    r = CliRunner().invoke(cli, ["dem", "build", str(noisy["noisy"]), "-o",
                                 str(tmp_path / "x.tif"), "--streamed", "--outlier-k", "8"])
    assert r.exit_code != 0 and "--outlier-k" in r.output


def test_streamed_cli_prints_what_the_filters_removed(noisy, tmp_path):
    out = tmp_path / "s.tif"
    r = CliRunner().invoke(cli, ["dem", "build", str(noisy["noisy"]), "-o", str(out),
                                 "--streamed", "--tile-size-m", "30", "--z-max", "20"])
    assert r.exit_code == 0, r.output
    _, prov = _dsm(out)
    rem = prov["params"]["filters"]["removed"]
    line = next(ln for ln in r.output.splitlines() if ln.startswith("filters:"))
    assert f"{rem['noise']} noise" in line and f"{rem['z_window']} outside the z window" in line
