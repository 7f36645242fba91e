"""build_dem: files in, GeoTIFF out; errors leave no partial output."""

import json
import os

import numpy as np
import pytest
import rasterio

from gisvis.dem import build_dem, points_to_dem
from gisvis.errors import (CRSError, DegenerateGeometryError, EmptyInputError, InputFormatError,
                           OutputExistsError, OutputWriteError, ParameterError)
from gisvis.io.raster import read_raster

from dem_reference import X0, Y0, write_las


@pytest.fixture
def las_file(tmp_path, rng):
    n = 20000
    x = X0 + rng.random(n) * 60
    y = Y0 + rng.random(n) * 40
    z = 2 + 0.1 * (x - X0) + rng.normal(0, 0.05, n)
    cls = np.where(rng.random(n) < 0.3, 6, 2).astype(np.uint8)
    return write_las(tmp_path / "cloud.las", x, y, z, cls, epsg=28992)


def _quantised(path):
    import laspy
    las = laspy.read(str(path))
    return np.asarray(las.x), np.asarray(las.y), np.asarray(las.z), np.asarray(las.classification)


def test_geotiff_equals_in_memory_result(las_file, tmp_path):
    out = build_dem(las_file, tmp_path / "dsm.tif", max_edge_m=3.0, quiet=True)
    dem, grid = read_raster(out)
    x, y, z, _ = _quantised(las_file)
    ref, rgrid = points_to_dem((x, y, z), max_edge_m=3.0, crs="EPSG:28992")
    assert grid.shape == rgrid.shape and grid.x0 == rgrid.x0 and grid.y_top == rgrid.y_top
    np.testing.assert_array_equal(dem, ref.astype(np.float32).astype(np.float64))
    with rasterio.open(out) as src:
        assert src.crs.to_epsg() == 28992
        assert src.nodata == -9999.0
        assert src.profile["tiled"] and src.compression is not None
        prov = json.loads(src.tags()["gisvis_provenance"])
    assert prov["params"]["res_m"] == 0.5 and prov["params"]["max_edge_m"] == 3.0
    assert prov["inputs"][0]["name"] == "cloud.las"
    import hashlib
    assert prov["inputs"][0]["sha256"] == hashlib.sha256(las_file.read_bytes()).hexdigest()
    assert grid.x0 % 0.5 == 0 and grid.y_top % 0.5 == 0


def test_classes_filter_and_max_method(las_file, tmp_path):
    x, y, z, c = _quantised(las_file)
    out = build_dem(las_file, tmp_path / "ground.tif", classes=[2], method="max", quiet=True)
    dem, grid = read_raster(out)
    m = c == 2
    col = np.floor((x[m] - grid.x0) / grid.res).astype(int)
    row = np.floor((grid.y_top - y[m]) / grid.res).astype(int)
    ref = np.full(grid.shape, -np.inf)
    np.maximum.at(ref, (row, col), z[m])
    ref[np.isinf(ref)] = np.nan
    np.testing.assert_array_equal(dem, ref.astype(np.float32).astype(np.float64))


def test_tiled_file_equals_untiled_file(las_file, tmp_path):
    a = build_dem(las_file, tmp_path / "a.tif", max_edge_m=2.0, quiet=True)
    b = build_dem(las_file, tmp_path / "b.tif", max_edge_m=2.0, tile_size_m=13, quiet=True,
                  workers=1)
    c = build_dem(las_file, tmp_path / "c.tif", tile_size_m=20, quiet=True, workers=2)
    d = build_dem(las_file, tmp_path / "d.tif", quiet=True, workers=1)
    assert np.array_equal(read_raster(a)[0], read_raster(b)[0], equal_nan=True)
    assert np.array_equal(read_raster(c)[0], read_raster(d)[0], equal_nan=True)


def test_cog_and_tin_output(las_file, tmp_path):
    import pyvista as pv
    out = build_dem(las_file, tmp_path / "cog.tif", cog=True, tin_output=tmp_path / "tin.ply",
                    quiet=True)
    with rasterio.open(out) as src:
        assert src.tags(ns="IMAGE_STRUCTURE").get("LAYOUT") == "COG"
        assert "gisvis_provenance" in src.tags()
    mesh = pv.read(tmp_path / "tin.ply")
    x, y, z, _ = _quantised(las_file)
    assert mesh.n_points == np.unique(np.column_stack((x, y)), axis=0).shape[0]
    ref = build_dem(las_file, tmp_path / "plain.tif", quiet=True)
    assert np.array_equal(read_raster(out)[0], read_raster(ref)[0], equal_nan=True)


def _no_partial(folder, allowed=()):
    left = sorted(p.name for p in folder.iterdir() if p.name not in allowed)
    assert left == [], left


def test_existing_output_needs_overwrite(las_file, tmp_path):
    out = tmp_path / "dsm.tif"
    out.write_bytes(b"keep me")
    with pytest.raises(OutputExistsError):
        build_dem(las_file, out, quiet=True)
    assert out.read_bytes() == b"keep me"
    build_dem(las_file, out, overwrite=True, quiet=True)
    assert read_raster(out)[0].shape[0] > 0
    _no_partial(tmp_path, {"cloud.las", "dsm.tif"})


def test_unwritable_output(las_file, tmp_path):
    with pytest.raises(OutputWriteError):
        build_dem(las_file, tmp_path / "missing" / "dsm.tif", quiet=True)
    if os.geteuid() != 0:  # root can write anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(OutputWriteError):
            build_dem(las_file, ro / "dsm.tif", quiet=True)


@pytest.mark.parametrize("case", ["res0", "resneg", "nocrs", "empty_class", "collinear",
                                  "near_collinear",
                                  "nan", "garbage", "two_points", "bad_method", "bad_tin_ext"])
def test_bad_input_raises_and_leaves_nothing(tmp_path, rng, case):
    n = 200
    x, y, z = X0 + rng.random(n) * 10, Y0 + rng.random(n) * 10, rng.random(n)
    kw = dict(crs="EPSG:28992", quiet=True)
    err = None
    if case in ("res0", "resneg"):
        src = write_las(tmp_path / "in.las", x, y, z)
        kw["res_m"] = 0 if case == "res0" else -0.5
        err = ParameterError
    elif case == "nocrs":
        src = write_las(tmp_path / "in.las", x, y, z)
        kw.pop("crs")
        err = CRSError
    elif case == "empty_class":
        src = write_las(tmp_path / "in.las", x, y, z, np.full(n, 2, np.uint8))
        kw["classes"] = [6]
        err = EmptyInputError
    elif case == "collinear":
        src = write_las(tmp_path / "in.las", X0 + rng.random(n) * 10, np.full(n, Y0 + 3), z)
        err = DegenerateGeometryError
    elif case == "near_collinear":  # collinear up to the 1 mm LAS quantisation
        t = rng.random(n) * 10
        src = write_las(tmp_path / "in.las", X0 + t, Y0 + 2 * t, z)
        err = DegenerateGeometryError
    elif case == "two_points":
        src = write_las(tmp_path / "in.las", X0 + np.array([0.0, 1, 0, 1]),
                        Y0 + np.array([0.0, 1, 0, 1]), np.ones(4))
        err = DegenerateGeometryError
    elif case == "nan":
        src = tmp_path / "in.xyz"
        np.savetxt(src, np.column_stack((x, y, z)))
        with open(src, "a") as f:
            f.write(f"{X0 + 1} nan 3.0\n")
        err = InputFormatError
    elif case == "garbage":
        src = tmp_path / "in.laz"
        src.write_bytes(b"not a laz file at all" * 10)
        err = InputFormatError
    elif case == "bad_method":
        src = write_las(tmp_path / "in.las", x, y, z)
        kw["method"] = "idw"
        err = ParameterError
    elif case == "bad_tin_ext":
        src = write_las(tmp_path / "in.las", x, y, z)
        kw["tin_output"] = tmp_path / "mesh.obj"
        err = ParameterError
    with pytest.raises(err):
        build_dem(src, tmp_path / "out.tif", **kw)
    _no_partial(tmp_path, {src.name})


def test_failure_during_tiled_write_leaves_nothing(las_file, tmp_path, monkeypatch):
    from gisvis.dem import build as B
    calls = {"n": 0}
    real = B.TileEngine.run

    def flaky(self, window, points_in):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError("disk full (simulated)")
        return real(self, window, points_in)

    monkeypatch.setattr(B.TileEngine, "run", flaky)
    with pytest.raises(OSError):
        build_dem(las_file, tmp_path / "dsm.tif", tile_size_m=10, quiet=True, workers=1)
    _no_partial(tmp_path, {"cloud.las"})


def test_failure_in_worker_process_is_reraised(rng, monkeypatch):
    from gisvis.dem import build as B

    def broken(self, window, points_in):
        raise DegenerateGeometryError("simulated worker failure")

    monkeypatch.setattr(B.TileEngine, "run", broken)  # forked workers inherit it
    x, y, z = rng.random(1000), rng.random(1000), rng.random(1000)
    with pytest.raises(DegenerateGeometryError, match="simulated"):
        points_to_dem((x, y, z), workers=2)


def test_spawned_file_workers_equal_serial(las_file, tmp_path):
    a = build_dem(las_file, tmp_path / "a.tif", tile_size_m=15, max_edge_m=2.0, quiet=True,
                  workers=2)
    b = build_dem(las_file, tmp_path / "b.tif", max_edge_m=2.0, quiet=True, workers=1)
    assert np.array_equal(read_raster(a)[0], read_raster(b)[0], equal_nan=True)
