"""The bundled synthetic campus (gisvis.sample, sample_dem/).

Truth comes from the scene definition itself, checked independently with
shapely geometry (footprints, crowns) and from exact regeneration of the
committed files.
"""

import csv
import math

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point, Polygon

from gisvis import make_sample, sample
from gisvis.errors import InputFormatError, OutputExistsError, ParameterError
from gisvis.grid import to_crs
from gisvis.io.raster import read_raster

laspy = pytest.importorskip("laspy")

# Outside these zones the TIN of the noisy points must equal the analytic surface
# to within the clipped noise (3 * 1.5 cm) plus mm quantisation.
EDGE_BUFFER_M = 1.0
TOL_M = 0.05


@pytest.fixture(scope="module")
def committed(sample_dir):
    paths = {k: sample_dir / v for k, v in sample.FILE_NAMES.items()}
    missing = [p.name for p in paths.values() if not p.is_file()]
    if missing:
        pytest.fail(f"committed sample files missing: {missing}; run python sample_dem/make_sample.py")
    return paths


@pytest.fixture(scope="module")
def committed_las(committed):
    return laspy.read(committed["laz"])


def _footprints():
    return [Polygon(b["corners"]) for b in sample.campus_buildings()]


def _crowns():
    return [Point(t["x"], t["y"]).buffer(t["crown_radius_m"], quad_segs=32)
            for t in sample.campus_trees()]


def _ridges():
    out = []
    for b in sample.campus_buildings():
        if b["roof"] == "gable":
            c = b["corners"]
            out.append(LineString([(c[0] + c[3]) / 2, (c[1] + c[2]) / 2]))
    return out


def _edge_zone():
    """Where a 0.5 m TIN cannot match the analytic surface: walls, crowns, ridges, border."""
    b0, b1, b2, b3 = sample.CAMPUS_BOUNDS
    border = shapely.box(b0, b1, b2, b3).boundary
    parts = [p.boundary for p in _footprints()] + [c for c in _crowns()] + _ridges() + [border]
    zone = shapely.union_all([shapely.buffer(g, EDGE_BUFFER_M) for g in parts])
    shapely.prepare(zone)
    return zone


# --------------------------------------------------------------------- analytic scene

def test_classes_match_shapely_footprints_and_crowns():
    rng = np.random.default_rng(1)
    x0, y0, x1, y1 = sample.CAMPUS_BOUNDS
    x = rng.uniform(x0, x1, 200_000)
    y = rng.uniform(y0, y1, 200_000)
    _, _, cls = sample.campus_surface(x, y)
    in_bldg = np.zeros(x.size, bool)
    for fp in _footprints():
        in_bldg |= shapely.contains_xy(fp, x, y)
    in_tree = np.zeros(x.size, bool)
    for t in sample.campus_trees():
        in_tree |= np.hypot(x - t["x"], y - t["y"]) < t["crown_radius_m"]
    assert not (in_bldg & in_tree).any(), "a tree crown overlaps a building"
    expected = np.where(in_bldg, 6, np.where(in_tree, 5, 2))
    np.testing.assert_array_equal(cls, expected)
    assert {2, 5, 6} == set(np.unique(cls))


def test_flat_roofs_and_gable_ridges_have_their_listed_heights():
    for b in sample.campus_buildings():
        cx, cy = b["center"]
        z, _, cls = sample.campus_surface(cx, cy)
        assert cls == 6
        assert z == pytest.approx(b["ridge_z"], abs=1e-9)  # ridge passes through the centre
        c = b["corners"]
        # just inside a long edge: the eave (flat roof: the roof itself)
        edge_mid = (c[0] + c[1]) / 2
        inward = np.array([cx, cy]) - edge_mid
        p = edge_mid + inward / np.linalg.norm(inward) * 1e-6
        z_e, _, _ = sample.campus_surface(p[0], p[1])
        assert z_e == pytest.approx(b["roof_z"], abs=1e-4)
        assert b["roof_z"] - b["base_z"] == pytest.approx(b["height_m"], abs=0.011)


def test_building_heights_per_environment():
    hs = {}
    for b in sample.campus_buildings():
        hs.setdefault(b["environment"], []).append(b["height_m"])
    assert all(6 <= h <= 12 for h in hs["low_rise"])
    assert all(40 <= h <= 60 for h in hs["high_rise"]) and len(hs["high_rise"]) == 10
    assert all(20 <= h <= 30 for h in hs["tall_buildings"]) and len(hs["tall_buildings"]) == 4
    assert any(b["roof"] == "gable" for b in sample.campus_buildings())
    assert any(b["angle_deg"] % 90 for b in sample.campus_buildings())


def test_courtyard_is_a_20m_yard_enclosed_on_all_sides():
    tb1 = next(s for s in sample.campus_stations() if s["station_id"] == "TB1")
    yard = shapely.box(tb1["x_m"] - 10, tb1["y_m"] - 10, tb1["x_m"] + 10, tb1["y_m"] + 10)
    assert not any(fp.intersection(yard).area > 1e-9 for fp in _footprints())
    # every ray from the station meets a 20-30 m building within 15 m
    az = np.radians(np.arange(0, 360, 1.0))
    d = np.arange(0.25, 15.0, 0.25)
    xs = tb1["x_m"] + np.sin(az)[:, None] * d
    ys = tb1["y_m"] + np.cos(az)[:, None] * d
    z, z_g, cls = sample.campus_surface(xs, ys)
    assert (cls == 6).any(axis=1).all()
    first = np.argmax(cls == 6, axis=1)
    rel = z[np.arange(az.size), first] - z_g[np.arange(az.size), first]
    assert rel.min() > 19 and rel.max() < 31


def test_canyon_street_is_15m_between_tower_rows():
    for sid in ("HR1", "HR2"):
        s = next(s for s in sample.campus_stations() if s["station_id"] == sid)
        v = np.arange(-12, 12.001, 0.05)
        z, z_g, cls = sample.campus_surface(np.full(v.size, s["x_m"] + 15.0), s["y_m"] + v)
        open_v = v[cls == 2]
        assert open_v.min() == pytest.approx(-7.5, abs=0.06)
        assert open_v.max() == pytest.approx(7.5, abs=0.06)
        assert (z - z_g)[cls == 6].min() >= 39


# ------------------------------------------------------------------------ stations

def test_stations_stand_on_open_ground_away_from_walls_and_crowns(committed):
    stations = sample.campus_stations()
    assert [s["station_id"] for s in stations] == ["OF1", "LR1", "LR2", "HR1", "HR2", "TB1"]
    obstacles = shapely.union_all(_footprints() + _crowns())
    for s in stations:
        pt = Point(s["x_m"], s["y_m"])
        assert obstacles.distance(pt) >= 3.0, s["station_id"]
        z, z_g, cls = sample.campus_surface(s["x_m"], s["y_m"])
        assert cls == 2 and z == z_g
        assert s["height_m"] == 1.5
    # the committed DSM at each station is the bare ground there
    dsm, grid = read_raster(committed["dsm"])
    for s in stations:
        r, c = grid.rowcol(s["x_m"], s["y_m"])
        cell = dsm[int(r), int(c)]
        xc, yc = grid.xy(int(r), int(c))
        assert abs(cell - sample.campus_ground(xc, yc)) < TOL_M, s["station_id"]


def test_stations_csv_and_prj_match_the_scene(committed):
    with open(committed["stations"], newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["station_id", "x_m", "y_m", "height_m", "environment"]
    for row, s in zip(rows, sample.campus_stations(), strict=True):
        assert row["station_id"] == s["station_id"]
        assert row["environment"] == s["environment"]
        assert float(row["x_m"]) == s["x_m"] and float(row["y_m"]) == s["y_m"]
        assert float(row["height_m"]) == s["height_m"]
    assert to_crs(committed["stations_prj"].read_text()).to_epsg() == 5186


def test_readme_station_table_matches_the_scene(sample_dir):
    text = (sample_dir / "README.md").read_text()
    for s in sample.campus_stations():
        row = next((ln for ln in text.splitlines() if ln.startswith(f"| {s['station_id']} ")), None)
        assert row is not None, s["station_id"]
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert float(cells[1]) == s["x_m"] and float(cells[2]) == s["y_m"]


# ---------------------------------------------------------------------- point cloud

def test_committed_laz_header_crs_and_density(committed_las):
    h = committed_las.header
    assert h.parse_crs().to_epsg() == 5186
    assert h.point_format.id == 6
    np.testing.assert_array_equal(h.scales, [0.001, 0.001, 0.001])
    first = np.asarray(committed_las.return_number) == 1
    density = first.sum() / sample.CAMPUS_SIZE_M ** 2
    assert 2.0 <= density <= 4.0
    assert set(np.unique(committed_las.classification)) == {2, 5, 6}
    two = np.asarray(committed_las.return_number) == 2
    assert two.any()
    assert (np.asarray(committed_las.classification)[two] == 2).all()


def test_committed_laz_points_lie_on_the_analytic_surface(committed_las):
    x, y, z = (np.asarray(committed_las[k], dtype=np.float64) for k in ("x", "y", "z"))
    z_dsm, z_dtm, cls = sample.campus_surface(x, y)
    rn = np.asarray(committed_las.return_number)
    truth = np.where(rn == 2, z_dtm, z_dsm)
    assert np.abs(z - truth).max() <= 3 * sample.NOISE_M + 0.001
    assert 0.010 < np.std(z - truth) < 0.016
    first = rn == 1
    np.testing.assert_array_equal(np.asarray(committed_las.classification)[first], cls[first])


def test_committed_laz_equals_regeneration(committed_las):
    pts = sample.campus_point_cloud()
    h = committed_las.header
    for key, axis in (("x", 0), ("y", 1), ("z", 2)):
        ints = np.round((pts[key] - h.offsets[axis]) / h.scales[axis]).astype(np.int64)
        np.testing.assert_array_equal(np.asarray(committed_las[key.upper()]), ints)
    for key in ("classification", "return_number", "number_of_returns", "intensity"):
        np.testing.assert_array_equal(np.asarray(committed_las[key]), pts[key])


def test_full_regeneration_reproduces_the_committed_files(tmp_path, committed):
    paths = make_sample.make_sample_scene(tmp_path)
    assert set(paths) == set(committed)
    for key in ("laz", "stations", "stations_prj"):
        assert paths[key].read_bytes() == committed[key].read_bytes(), key
    for key in ("dsm", "dtm"):
        new, g_new = read_raster(paths[key])
        old, g_old = read_raster(committed[key])
        assert g_new == g_old
        np.testing.assert_array_equal(new, old)


def test_subarea_regeneration_writes_the_committed_points(tmp_path, committed, committed_las):
    ox, oy = sample.CAMPUS_ORIGIN
    bbox = (ox + 185, oy + 15, ox + 235, oy + 55)  # street trees, LR-A and LR-C edges
    paths = make_sample.make_sample_scene(tmp_path, bbox=bbox, dsm=False, dtm=False)
    sub = laspy.read(paths["laz"])
    x, y = np.asarray(committed_las.x), np.asarray(committed_las.y)
    keep = (x >= bbox[0]) & (x < bbox[2]) & (y >= bbox[1]) & (y < bbox[3])
    assert keep.sum() == len(sub.points) > 5000
    for key in ("X", "Y", "Z", "classification", "return_number"):
        np.testing.assert_array_equal(np.asarray(sub[key]), np.asarray(committed_las[key])[keep])
    assert set(np.unique(sub.classification)) == {2, 5, 6}
    assert paths["stations"].read_bytes() == committed["stations"].read_bytes()
    assert paths["stations_prj"].read_bytes() == committed["stations_prj"].read_bytes()


# ---------------------------------------------------------------------------- rasters

@pytest.fixture(scope="module")
def dsm_cells(committed):
    dsm, grid = read_raster(committed["dsm"])
    xs, ys = grid.cell_centers()
    X, Y = np.meshgrid(xs, ys)
    zone = _edge_zone()
    planar = ~shapely.contains_xy(zone, X, Y)
    return dsm, grid, X, Y, planar


def test_dsm_grid_covers_the_campus_at_half_metre(dsm_cells):
    dsm, grid, *_ = dsm_cells
    assert grid.res == 0.5
    assert grid.crs.to_epsg() == 5186
    l, b, r, t = grid.bounds
    x0, y0, x1, y1 = sample.CAMPUS_BOUNDS
    assert l <= x0 + 0.5 and b <= y0 + 0.5 and r >= x1 - 0.5 and t >= y1 - 0.5
    assert np.isfinite(dsm).mean() > 0.99


def test_dsm_matches_the_analytic_surface_on_planar_areas(dsm_cells):
    dsm, grid, X, Y, planar = dsm_cells
    z, _, cls = sample.campus_surface(X, Y)
    assert planar.mean() > 0.8
    ok = planar & np.isfinite(dsm)
    assert ok.sum() / planar.sum() > 0.999
    err = dsm[ok] - z[ok]
    assert np.abs(err).max() < TOL_M
    assert np.median(np.abs(err)) < 0.012
    # roofs are covered too, not only ground
    assert (cls[ok] == 6).sum() > 40_000


def test_dsm_is_high_over_tree_crown_centres(dsm_cells):
    dsm, grid, *_ = dsm_cells
    for t in sample.campus_trees():
        r, c = grid.rowcol(t["x"], t["y"])
        # within 0.5 m of the trunk the crown top is within a few cm of top_z
        assert abs(dsm[int(r), int(c)] - t["top_z"]) < 0.25, t["id"]


def test_dtm_matches_the_analytic_ground_on_open_ground(committed, dsm_cells):
    _, _, X, Y, planar = dsm_cells
    dtm, grid = read_raster(committed["dtm"])
    _, z_g, cls = sample.campus_surface(X, Y)
    ok = planar & (cls == 2)
    assert np.isfinite(dtm[ok]).all()
    assert np.abs(dtm[ok] - z_g[ok]).max() < TOL_M
    # under roofs the TIN bridges footprints (<= 60 m) over gently curved ground
    under = (cls == 6) & np.isfinite(dtm)
    assert under.sum() > 40_000
    assert np.abs(dtm[under] - z_g[under]).max() < 0.15


def test_sample_dem_folder_under_5_mb(sample_dir):
    total = sum(p.stat().st_size for p in sample_dir.rglob("*") if p.is_file())
    assert total < 5_000_000, f"sample_dem/ is {total / 1e6:.2f} MB"


# ------------------------------------------------------------------------ API errors

def test_sample_paths_point_at_the_committed_files(committed):
    paths = sample.sample_paths()
    assert paths == committed


def test_sample_paths_missing_files_say_how_to_regenerate(tmp_path, monkeypatch):
    monkeypatch.setattr(sample, "_SAMPLE_DIR", tmp_path)
    with pytest.raises(InputFormatError, match="make_sample.py"):
        sample.sample_paths()


def test_make_sample_scene_refuses_to_overwrite(tmp_path):
    ox, oy = sample.CAMPUS_ORIGIN
    bbox = (ox, oy, ox + 10, oy + 10)
    make_sample.make_sample_scene(tmp_path, bbox=bbox, dsm=False, dtm=False)
    with pytest.raises(OutputExistsError):
        make_sample.make_sample_scene(tmp_path, bbox=bbox, dsm=False, dtm=False)
    make_sample.make_sample_scene(tmp_path, bbox=bbox, dsm=False, dtm=False, overwrite=True)


@pytest.mark.parametrize("kwargs", [
    {"bbox": (1, 2, 3)},
    {"bbox": (0, 0, 10, 10)},  # outside the campus
    {"density_per_m2": 0},
    {"noise_m": -0.01},
    {"dsm_source": "lidar"},
])
def test_make_sample_scene_rejects_bad_parameters(tmp_path, kwargs):
    with pytest.raises(ParameterError):
        make_sample.make_sample_scene(tmp_path, dsm=False, dtm=False, **kwargs)
    assert not any(tmp_path.iterdir())


def test_make_sample_scene_needs_an_existing_folder(tmp_path):
    with pytest.raises(ParameterError, match="does not exist"):
        make_sample.make_sample_scene(tmp_path / "nope")


def test_point_density_parameter():
    ox, oy = sample.CAMPUS_ORIGIN
    pts = sample.campus_point_cloud(density_per_m2=2.0, bbox=(ox, oy, ox + 20, oy + 20))
    first = pts["return_number"] == 1
    n = round(10 * math.sqrt(2.0))
    assert first.sum() == 4 * n * n


def test_subarea_dsm_equals_committed_dsm_inside(tmp_path, committed):
    ox, oy = sample.CAMPUS_ORIGIN
    bbox = (ox + 190, oy + 180, ox + 250, oy + 230)  # canyon end, courtyard wall, trees
    paths = make_sample.make_sample_scene(tmp_path, bbox=bbox, dtm=False)
    sub, g_sub = read_raster(paths["dsm"])
    full, g_full = read_raster(committed["dsm"])
    r0, c0 = (int(round(v)) for v in g_full.rowcol(g_sub.x0, g_sub.y_top))
    ref = full[r0:r0 + g_sub.height, c0:c0 + g_sub.width]
    m = 10  # 5 m margin: the hull of the sub-area differs from the full cloud's
    np.testing.assert_allclose(sub[m:-m, m:-m], ref[m:-m, m:-m], atol=1e-5)


def test_analytic_rasters_sample_the_surface_at_cell_centres(tmp_path):
    ox, oy = sample.CAMPUS_ORIGIN
    bbox = (ox + 160, oy + 50, ox + 200, oy + 80)  # the gable-roofed LR-B
    paths = make_sample.make_sample_scene(tmp_path, bbox=bbox, dsm_source="analytic")
    dsm, grid = read_raster(paths["dsm"])
    dtm, _ = read_raster(paths["dtm"])
    assert grid.bounds == pytest.approx(bbox)
    xs, ys = grid.cell_centers()
    z, z_g, cls = sample.campus_surface(xs[None, :], ys[:, None])
    np.testing.assert_allclose(dsm, z, atol=1e-4)
    np.testing.assert_allclose(dtm, z_g, atol=1e-4)
    lrb = next(b for b in sample.campus_buildings() if b["id"] == "LR-B")
    # the ridge (v = 65 m) lies between cell centres 0.25 m off it: 3 m rise over 7 m
    assert dsm[cls == 6].max() == pytest.approx(lrb["ridge_z"] - 0.25 * 3 / 7, abs=1e-4)


def test_sample_sessions_are_the_shipped_sessions_at_their_stations(sample_dir):
    import json

    import pandas as pd

    sessions = sample.sample_sessions()
    assert set(sessions) == {"open_field", "low_rise", "high_rise", "tall_buildings"}
    stations = {s["station_id"]: s for s in sample.campus_stations()}
    for env, s in sessions.items():
        assert s["dir"] == sample_dir / "sessions" / env
        assert all(s[k].is_file() for k in sample.SESSION_FILES)
        # the simulator's own truth file puts the antenna at the station
        truth = pd.read_csv(s["truth"])
        st = stations[s["station_id"]]
        assert (truth["x_m"] == st["x_m"]).all() and (truth["y_m"] == st["y_m"]).all()
        assert (s["x_m"], s["y_m"]) == (st["x_m"], st["y_m"])
        assert json.loads(s["json"].read_text())["files"]["log"] == s["log"].name
