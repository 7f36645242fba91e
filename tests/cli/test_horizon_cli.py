"""``gisvis horizon point|batch|grid``: outputs equal the Python API; errors are one line."""

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from gisvis.cli.main import cli
from gisvis.grid import Grid, to_crs
from gisvis.horizon import HorizonGrid, compute_horizon, horizon_grid
from gisvis.io.raster import write_raster
from gisvis.skymask import read_skymask, read_skymasks

RD = "EPSG:28992"


@pytest.fixture(scope="module")
def dsm_path(tmp_path_factory):
    dsm = np.zeros((80, 80))
    dsm[:, 50] = 12.0   # wall east of the observer
    dsm[10:14, 10:30] = 6.5
    p = tmp_path_factory.mktemp("cli") / "dsm.tif"
    write_raster(p, dsm, Grid(0.0, 80.0, 1.0, 80, 80, to_crs(RD)))
    return p


def invoke(*args):
    return CliRunner().invoke(cli, ["horizon", *map(str, args)])


@pytest.mark.parametrize("ext", [".csv", ".gpkg"])
def test_point_output_equals_api(tmp_path, dsm_path, ext):
    out = tmp_path / f"m{ext}"
    r = invoke("point", dsm_path, "--x", 40.5, "--y", 40.5, "--observer-height-m", 2.0, "--step-deg", 2,
               "--max-distance-m", 60, "--mode", "sector", "--edge-policy", "zero",
               "--station-id", "P1", "-o", out)
    assert r.exit_code == 0, r.output
    api = compute_horizon(dsm_path, 40.5, 40.5, observer_height_m=2.0, step_deg=2.0,
                          max_distance_m=60.0, mode="sector", edge_policy="zero",
                          station_id="P1")
    assert read_skymask(out) == api
    assert f"{api.sky_view_factor():.4f}" in r.output


def test_point_geojson_and_quiet(tmp_path, dsm_path):
    out = tmp_path / "m.geojson"
    r = invoke("point", dsm_path, "--x", 40.5, "--y", 40.5, "-o", out, "--quiet")
    assert r.exit_code == 0 and r.output == ""
    import json
    assert len(json.loads(out.read_text())["features"]) == 3


def test_point_outside_dsm_one_line_error(tmp_path, dsm_path):
    out = tmp_path / "m.csv"
    r = invoke("point", dsm_path, "--x", 500, "--y", 40, "-o", out)
    assert r.exit_code == 1
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and "outside" in lines[0]
    assert "Traceback" not in r.output and not out.exists()


def test_point_existing_output_refused(tmp_path, dsm_path):
    out = tmp_path / "m.csv"
    out.write_text("keep")
    r = invoke("point", dsm_path, "--x", 40.5, "--y", 40.5, "-o", out)
    assert r.exit_code == 1 and "exists" in r.output and out.read_text() == "keep"
    r = invoke("point", dsm_path, "--x", 40.5, "--y", 40.5, "-o", out, "--overwrite")
    assert r.exit_code == 0
    assert read_skymask(out) == compute_horizon(dsm_path, 40.5, 40.5)


def test_point_bad_extension(tmp_path, dsm_path):
    r = invoke("point", dsm_path, "--x", 40.5, "--y", 40.5, "-o", tmp_path / "m.txt")
    assert r.exit_code == 1 and r.output.startswith("Error: ")


def test_batch_equals_api(tmp_path, dsm_path):
    st = tmp_path / "st.csv"
    pd.DataFrame({"id": ["a", "b", "c"], "x": [40.5, 20.5, 60.5],
                  "y": [40.5, 60.5, 20.5]}).to_csv(st, index=False)
    out = tmp_path / "b.gpkg"
    r = invoke("batch", dsm_path, st, "--crs", RD, "--max-distance-m", 40, "--step-deg", 5,
               "--layers", "all", "-o", out, "--quiet")
    assert r.exit_code == 0, r.output
    assert r.output == ""
    got = {m.station_id: m for m in read_skymasks(out)}
    for sid, x, y in (("a", 40.5, 40.5), ("b", 20.5, 60.5), ("c", 60.5, 20.5)):
        assert got[sid] == compute_horizon(dsm_path, x, y, max_distance_m=40.0, step_deg=5.0,
                                           station_id=sid)
    r = invoke("batch", dsm_path, st, "--crs", RD, "-o", out, "--quiet")
    assert r.exit_code == 1 and "exists" in r.output


def test_batch_without_crs_takes_the_dsms_with_a_note(tmp_path, dsm_path):
    st = tmp_path / "st.csv"
    st.write_text("id,x,y\na,40.5,40.5\n")
    r = invoke("batch", dsm_path, st, "-o", tmp_path / "b.gpkg", "--quiet")
    assert r.exit_code == 0, r.output
    assert "no CRS: taken to be in the DSM's CRS" in r.output and "--crs" in r.output
    r2 = invoke("batch", dsm_path, st, "--crs", RD, "-o", tmp_path / "c.gpkg", "--quiet")
    assert r2.exit_code == 0, r2.output
    assert "no CRS" not in r2.output
    assert read_skymasks(tmp_path / "b.gpkg") == read_skymasks(tmp_path / "c.gpkg")


def test_batch_station_outside_lists_id(tmp_path, dsm_path):
    st = tmp_path / "st.csv"
    st.write_text("id,x,y\nin,40.5,40.5\nfar_away,900,40\n")
    r = invoke("batch", dsm_path, st, "--crs", RD, "-o", tmp_path / "b.gpkg", "--quiet")
    assert r.exit_code == 1 and "far_away" in r.output and "Traceback" not in r.output


def test_grid_equals_api(tmp_path, dsm_path):
    out = tmp_path / "g.npz"
    r = invoke("grid", dsm_path, "--x", 40, "--y", 40, "--half-width-m", 3, "--spacing-m", 2,
               "--step-deg", 10, "--max-distance-m", 50, "-o", out)
    assert r.exit_code == 0, r.output
    got = HorizonGrid.load(out)
    api = horizon_grid(dsm_path, 40.0, 40.0, half_width_m=3.0, spacing_m=2.0, step_deg=10.0,
                       max_distance_m=50.0)
    for k in ("xs", "ys", "az_deg", "el_deg", "dist_m", "edge", "z_m", "valid"):
        assert np.array_equal(getattr(got, k), getattr(api, k),
                              equal_nan=k not in ("edge", "valid"))
    r = invoke("grid", dsm_path, "--x", 40, "--y", 40, "-o", out)
    assert r.exit_code == 1 and "exists" in r.output


def test_batch_on_error_skip_lists_failures_and_query_prints_a_mask(tmp_path, dsm_path):
    import io

    from gisvis.skymask import read_failures

    st = tmp_path / "st.csv"
    st.write_text("id,x,y\nin,40.5,40.5\nfar_away,900,40\n")
    out = tmp_path / "b.gpkg"
    r = invoke("batch", dsm_path, st, "--crs", RD, "--max-distance-m", 40, "--on-error", "skip",
               "-o", out)
    assert r.exit_code == 0, r.output
    assert "failed far_away: CoverageError" in r.output
    assert "1 of 2 station(s) failed and were skipped" in r.output
    assert read_failures(out)["item_id"].tolist() == ["far_away"]
    r = invoke("query", out, "--station", "in")
    assert r.exit_code == 0, r.output
    assert r.output.startswith("# station in;")
    got = pd.read_csv(io.StringIO(r.output), comment="#")
    ref = compute_horizon(dsm_path, 40.5, 40.5, max_distance_m=40.0)  # independent run
    np.testing.assert_array_equal(got["az_deg"], ref.az_deg)
    np.testing.assert_allclose(got["el_deg"], ref.el_deg, rtol=1e-6, atol=1e-6)  # float32
    np.testing.assert_allclose(got["dist_m"], ref.dist_m, atol=1e-3)
    assert (got["edge"].to_numpy() == ref.edge).all()
    r = invoke("query", out, "--station", "nope")
    assert r.exit_code == 1 and r.output.strip().count("\n") == 0 and "nope" in r.output
    r = invoke("batch", dsm_path, st, "--crs", RD, "-o", tmp_path / "f.gpkg", "--quiet")
    assert r.exit_code == 1 and "far_away" in r.output and "Traceback" not in r.output
    assert "--on-error skip" in r.output  # the way past it
