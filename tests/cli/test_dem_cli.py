"""``gisvis dem build`` through click's CliRunner."""

import numpy as np
import pytest
from click.testing import CliRunner

from gisvis.cli.main import cli
from gisvis.dem import build_dem
from gisvis.io.raster import read_raster

from dem_reference import X0, Y0, write_las


@pytest.fixture
def las_nocrs(tmp_path, rng):
    n = 5000
    x, y = X0 + rng.random(n) * 30, Y0 + rng.random(n) * 20
    z = 1 + np.hypot(x - X0 - 15, y - Y0 - 10) * 0.2
    cls = np.where(rng.random(n) < 0.5, 6, 2).astype(np.uint8)
    return write_las(tmp_path / "in.las", x, y, z, cls)


def test_build_writes_the_api_result(las_nocrs, tmp_path):
    out = tmp_path / "cli.tif"
    r = CliRunner().invoke(cli, ["dem", "build", str(las_nocrs), "-o", str(out), "--res-m", "0.5",
                                 "--crs", "EPSG:28992", "--max-edge-m", "2.5", "--classes", "2,6",
                                 "--quiet"])
    assert r.exit_code == 0, r.output
    api = build_dem(las_nocrs, tmp_path / "api.tif", res_m=0.5, crs="EPSG:28992",
                    max_edge_m=2.5, classes=[2, 6], quiet=True)
    a, ga = read_raster(out)
    b, gb = read_raster(api)
    assert ga == gb and np.array_equal(a, b, equal_nan=True)
    assert np.isfinite(a).mean() > 0.9


def test_build_options_reach_the_api(las_nocrs, tmp_path):
    out = tmp_path / "max.tif"
    r = CliRunner().invoke(cli, ["dem", "build", str(las_nocrs), "-o", str(out), "--res-m", "1",
                                 "--crs", "EPSG:28992", "--method", "max", "--classes", "6",
                                 "--quiet"])
    assert r.exit_code == 0, r.output
    api = build_dem(las_nocrs, tmp_path / "api.tif", res_m=1, crs="EPSG:28992", method="max",
                    classes=[6], quiet=True)
    assert np.array_equal(read_raster(out)[0], read_raster(api)[0], equal_nan=True)
    assert read_raster(out)[1].res == 1.0
    r = CliRunner().invoke(cli, ["dem", "build", str(las_nocrs), "-o", str(tmp_path / "t.tif"),
                                 "--crs", "EPSG:28992", "--tile-size-m", "8",
                                 "--tin-output", str(tmp_path / "m.vtp")])
    assert r.exit_code == 1 and "--tin-output" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(cli, ["dem", "build", str(las_nocrs), "-o", str(tmp_path / "t.tif"),
                                 "--crs", "EPSG:28992", "--cog", "--dedup", "min",
                                 "--tin-output", str(tmp_path / "m.vtp"), "--quiet"])
    assert r.exit_code == 0, r.output
    import pyvista as pv
    api = build_dem(las_nocrs, tmp_path / "api2.tif", crs="EPSG:28992", dedup="min", quiet=True)
    assert np.array_equal(read_raster(tmp_path / "t.tif")[0], read_raster(api)[0], equal_nan=True)
    assert pv.read(tmp_path / "m.vtp").n_cells > 1000


def test_tile_size_progress_and_quiet(las_nocrs, tmp_path):
    r = CliRunner().invoke(cli, ["dem", "build", str(las_nocrs), "-o", str(tmp_path / "a.tif"),
                                 "--crs", "EPSG:28992", "--tile-size-m", "8", "--workers", "1"])
    assert r.exit_code == 0, r.output
    assert "DEM tiles" in r.output  # the progress bar (stderr is mixed in)
    r = CliRunner().invoke(cli, ["dem", "build", str(las_nocrs), "-o", str(tmp_path / "b.tif"),
                                 "--crs", "EPSG:28992", "--tile-size-m", "8", "--workers", "1",
                                 "--quiet"])
    assert r.exit_code == 0 and "DEM tiles" not in r.output
    assert np.array_equal(read_raster(tmp_path / "a.tif")[0], read_raster(tmp_path / "b.tif")[0],
                          equal_nan=True)


@pytest.mark.parametrize("args, msg", [
    (["--res-m", "0"], "--res-m"),
    (["--res-m", "-1"], "--res-m"),
    ([], "CRS"),                                   # file has none and no --crs
    (["--crs", "EPSG:28992", "--classes", "9"], "class"),
    (["--crs", "EPSG:28992", "--max-edge-m", "-2"], "--max-edge-m"),
    (["--crs", "NOT-A-CRS"], "CRS"),
])
def test_errors_are_one_line_without_traceback(las_nocrs, tmp_path, args, msg):
    out = tmp_path / "bad.tif"
    r = CliRunner().invoke(cli, ["dem", "build", str(las_nocrs), "-o", str(out), *args])
    assert r.exit_code != 0
    assert "Traceback" not in r.output
    lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error") and msg.lower() in lines[0].lower(), \
        r.output
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.las"]


def test_existing_output_without_overwrite_fails(las_nocrs, tmp_path):
    out = tmp_path / "dsm.tif"
    base = ["dem", "build", str(las_nocrs), "-o", str(out), "--crs", "EPSG:28992", "--quiet"]
    assert CliRunner().invoke(cli, base).exit_code == 0
    before = out.read_bytes()
    r = CliRunner().invoke(cli, base + ["--res-m", "1"])
    assert r.exit_code == 1 and "exists" in r.output and "Traceback" not in r.output
    assert out.read_bytes() == before
    r = CliRunner().invoke(cli, base + ["--res-m", "1", "--overwrite"])
    assert r.exit_code == 0 and read_raster(out)[1].res == 1.0


def test_missing_input(tmp_path):
    r = CliRunner().invoke(cli, ["dem", "build", str(tmp_path / "nope.laz"), "-o",
                                 str(tmp_path / "o.tif"), "--crs", "EPSG:28992"])
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert not (tmp_path / "o.tif").exists()
