"""SkyMask: analytic masks (uniform horizon, a 45 deg wall) against closed-form truth."""

import json
import math
import sqlite3

import numpy as np
import pytest
from pyproj import CRS, Transformer

from gisvis.errors import (CRSError, InputFormatError, OutputExistsError, ParameterError)
from gisvis.skymask import (LAYERS, SkyMask, read_gpkg_provenance, read_skymask, read_skymasks,
                            write_skymasks_gpkg)

X0, Y0, Z0 = 85000.0, 447500.0, 1.5
RD = "EPSG:28992"
PARAMS = {"step_deg": 1.0, "max_distance_m": 300.0, "mode": "ray", "edge_policy": "horizon",
          "north": "grid", "observer_height_m": 1.5, "curvature": False, "refraction_coeff": 0.13}


def make_mask(el, dist=20.0, *, step=1.0, x0=X0, y0=Y0, z0=Z0, crs=RD, station_id="s1",
              params=None, az=None, flat=False):
    """Mask whose obstruction points lie on the rays at ``dist`` and height from ``el``."""
    az = np.arange(0.0, 360.0, step) if az is None else np.asarray(az, float)
    el = np.broadcast_to(np.asarray(el, float), az.shape).copy()
    d = np.broadcast_to(np.asarray(dist, float), az.shape).copy()
    a = np.radians(az)
    z = np.full_like(d, z0) if flat else z0 + d * np.tan(np.radians(el))
    return SkyMask(az, el, d, x0 + d * np.sin(a), y0 + d * np.cos(a), z,
                   np.zeros(az.shape, bool), (x0, y0, z0), crs,
                   dict(PARAMS, step_deg=step) if params is None else params, station_id)


def wall_mask(**kw):
    """A wall at 45 deg covering azimuths [0, 90); 10 deg elsewhere."""
    az = np.arange(360.0)
    return make_mask(np.where(az < 90, 45.0, 10.0), **kw)


def ngon_area(n, r):
    return 0.5 * n * r * r * math.sin(2 * math.pi / n)


# -- construction ----------------------------------------------------------------------------
def test_mismatched_lengths_raise_parameter_error():
    with pytest.raises(ParameterError, match="length"):
        SkyMask(np.arange(4.0), np.zeros(3), np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4),
                np.zeros(4, bool), (0, 0, 0), RD)


@pytest.mark.parametrize("az", [[0, 2, 1], [0, 90, 360], [-1, 0, 1], [0, np.nan, 2]])
def test_bad_azimuths_raise(az):
    n = len(az)
    with pytest.raises(ParameterError):
        SkyMask(az, np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n),
                np.zeros(n, bool), (0, 0, 0), RD)


def test_bad_observer_raises():
    with pytest.raises(ParameterError):
        make_mask(10.0, x0=np.nan)


def test_inputs_not_aliased():
    az = np.arange(0.0, 360.0, 90.0)
    el = np.full(4, 5.0)
    m = SkyMask(az, el, el, el, el, el, np.zeros(4, bool), (0, 0, 0), RD)
    el[:] = 99
    assert np.all(m.el_deg == 5.0)


# -- sky view factor ----------------------------------------------------------------------------
@pytest.mark.parametrize("e", [0.0, 10.0, 30.0, 60.0, 89.0])
def test_svf_uniform_horizon(e):
    m = make_mask(e)
    assert m.sky_view_factor() == pytest.approx(1 - math.sin(math.radians(e)), abs=1e-12)
    assert m.sky_view_factor(weighting="cosine") == pytest.approx(math.cos(math.radians(e)) ** 2)


def test_svf_wall_quarter_at_45():
    az = np.arange(360.0)
    m = make_mask(np.where(az < 90, 45.0, 0.0))
    assert m.sky_view_factor() == pytest.approx(1 - 0.25 * math.sin(math.radians(45)), abs=1e-12)


def test_svf_negative_elevation_counts_as_zero():
    assert make_mask(-5.0).sky_view_factor() == 1.0


def test_svf_skips_nan_and_weights_uneven_azimuths():
    az = [0.0, 90.0, 100.0, 270.0]
    el = np.array([30.0, 0.0, 60.0, 10.0])
    m = make_mask(el, az=az)
    w = np.array([90.0, 50.0, 90.0, 130.0])  # half the gap to each neighbour, circularly
    f = 1 - np.sin(np.radians(el))
    assert m.sky_view_factor() == pytest.approx(np.sum(w * f) / 360.0)
    el2 = el.copy()
    el2[1] = np.nan
    m2 = make_mask(el2, az=az)
    ok = np.isfinite(el2)
    assert m2.sky_view_factor() == pytest.approx(np.sum(w[ok] * f[ok]) / np.sum(w[ok]))


# -- visibility --------------------------------------------------------------------------------
@pytest.mark.parametrize("az, lin, near, mx", [
    (89.5, 27.5, 45.0, 45.0),      # midpoint between 45 and 10
    (89.25, 36.25, 45.0, 45.0),
    (359.5, 27.5, 45.0, 45.0),     # wrap-around between 359 (10) and 0 (45)
    (-0.5, 27.5, 45.0, 45.0),
    (720.25, 45.0, 45.0, 45.0),
    (89.0, 45.0, 45.0, 45.0),      # exactly on a sample
    (90.0, 10.0, 10.0, 10.0),
    (200.7, 10.0, 10.0, 10.0),
])
def test_elevation_at_hand_values(az, lin, near, mx):
    m = wall_mask()
    assert m.elevation_at(az) == pytest.approx(lin)
    assert m.elevation_at(az, interp="nearest") == pytest.approx(near)
    assert m.elevation_at(az, interp="max") == pytest.approx(mx)


def test_linear_matches_numpy_periodic_interp():
    rng = np.random.default_rng(1)
    az = np.sort(rng.choice(np.arange(0.0, 360.0, 0.5), 50, replace=False))
    el = rng.uniform(-5, 80, az.size)
    m = make_mask(el, az=az)
    q = rng.uniform(-720, 720, 2000)
    assert np.allclose(m.elevation_at(q), np.interp(q, az, el, period=360.0), atol=1e-9)


def test_is_visible_margin_and_broadcast():
    m = wall_mask()
    vis, margin = m.is_visible(359.5, 30.0)
    assert vis and margin == pytest.approx(2.5)
    vis, margin = m.is_visible(359.5, 30.0, interp="max")
    assert not vis and margin == pytest.approx(-15.0)
    az = np.array([[10.0], [180.0], [359.5]])
    el = np.array([[5.0, 20.0, 44.0, 50.0]])
    vis, margin = m.is_visible(az, el)
    assert vis.shape == margin.shape == (3, 4)
    expected = el - np.array([[45.0], [10.0], [27.5]])
    assert np.allclose(margin, expected)
    assert np.array_equal(vis, expected > 0)


def test_is_visible_unknown_mask_is_not_visible():
    el = np.full(360, 10.0)
    el[100] = np.nan
    m = make_mask(el)
    vis, margin = m.is_visible([99.5, 100.0, 100.5, 101.0, 50.0], 80.0)
    assert list(vis) == [False, False, False, True, True]
    assert np.isnan(margin[:3]).all() and margin[3] == pytest.approx(70.0)
    vis, margin = m.is_visible(50.0, np.nan)
    assert not vis and np.isnan(margin)


def test_bad_interp_raises():
    with pytest.raises(ParameterError):
        wall_mask().is_visible(1, 2, interp="cubic")


# -- geometry ----------------------------------------------------------------------------------
@pytest.mark.parametrize("e", [0.0, 30.0, 60.0])
def test_glyph_area_uniform(e):
    m = make_mask(e)
    g = m.glyph(scale_m=10.0)
    r = 10.0 * (90 - e) / 90
    assert g.area == pytest.approx(ngon_area(360, r), rel=1e-9)
    assert g.area == pytest.approx(math.pi * r * r, rel=1e-4)
    assert g.exterior.is_ccw


def test_glyph_vertices_on_polar_plot():
    m = wall_mask()
    coords = {(round(x, 9), round(y, 9)) for x, y in m.glyph(scale_m=9.0).exterior.coords}
    # az 0, el 45 -> r = 4.5 north; az 90, el 10 -> r = 8 east; az 180 -> r = 8 south.
    assert (round(X0, 9), round(Y0 + 4.5, 9)) in coords
    assert (round(X0 + 8.0, 9), round(Y0, 9)) in coords
    assert (round(X0, 9), round(Y0 - 8.0, 9)) in coords
    with pytest.raises(ParameterError):
        m.glyph(scale_m=0)


def test_glyph_true_north_rotated_by_convergence():
    # UTM 32N at 12 E is 3 deg off the central meridian: convergence ~2.3 deg.
    utm = CRS.from_epsg(32632)
    to_xy = Transformer.from_crs(4326, utm, always_xy=True)
    to_ll = Transformer.from_crs(utm, 4326, always_xy=True)
    x0, y0 = to_xy.transform(12.0, 50.0)
    m = make_mask(0.0, x0=x0, y0=y0, crs=utm, params=dict(PARAMS, north="true"))
    ring = np.asarray(m.glyph(scale_m=100.0).exterior.coords)[:-1]
    # the az-0 vertex is the one whose longitude equals the station's (true north)
    lon, lat = to_ll.transform(ring[:, 0], ring[:, 1])
    k = np.argmax(lat)
    assert lon[k] == pytest.approx(12.0, abs=1e-7)
    off = math.degrees(math.atan2(ring[k, 0] - x0, ring[k, 1] - y0))
    gamma = math.degrees(math.atan(math.tan(math.radians(3)) * math.sin(math.radians(50))))
    assert abs(off) == pytest.approx(gamma, abs=0.05)
    # a grid-north mask's az-0 vertex is due grid north, hence not on the meridian
    g = make_mask(0.0, x0=x0, y0=y0, crs=utm).glyph(scale_m=100.0)
    lon_g, _ = to_ll.transform(x0, y0 + 100.0)
    assert abs(lon_g - 12.0) > 1e-5
    assert np.min(np.hypot(*(np.asarray(g.exterior.coords) - [x0, y0 + 100.0]).T)) < 1e-9


@pytest.mark.parametrize("d", [5.0, 50.0])
def test_footprint_of_circular_horizon(d):
    f = make_mask(20.0, dist=d).footprint()
    assert f.area == pytest.approx(ngon_area(360, d), rel=1e-9)
    assert f.area == pytest.approx(math.pi * d * d, rel=1e-4)
    assert f.exterior.is_ccw and f.is_valid


def test_footprint_vertices_are_obstruction_points():
    m = make_mask(np.linspace(0, 40, 360), dist=np.linspace(5, 30, 360))
    ring = np.asarray(m.footprint().exterior.coords)[:-1]
    got = {tuple(np.round(p, 9)) for p in ring}
    want = {tuple(np.round(p, 9)) for p in np.column_stack([m.x_m, m.y_m])}
    assert got == want


def test_skyline_closed_3d_through_points():
    m = wall_mask()
    line = m.skyline()
    c = np.asarray(line.coords)
    assert line.has_z and line.is_closed and len(c) == 361
    assert np.allclose(c[:-1], np.column_stack([m.x_m, m.y_m, m.z_m]))


def test_barrier_mesh_flat_fan_area_equals_footprint():
    m = make_mask(0.0, dist=30.0, flat=True)
    mesh = m.barrier_mesh()
    assert mesh.n_points == 361 and mesh.n_cells == 360
    assert mesh.area == pytest.approx(m.footprint().area, rel=1e-9)
    assert np.allclose(mesh.points[0], m.observer)


def test_barrier_mesh_skips_unknown_azimuths():
    m = make_mask(10.0)
    x = m.x_m.copy()
    x[5] = np.nan
    m2 = SkyMask(m.az_deg, m.el_deg, m.dist_m, x, m.y_m, m.z_m, m.edge, m.observer, m.crs)
    mesh = m2.barrier_mesh()
    assert mesh.n_points == 360 and mesh.n_cells == 358


def test_write_mesh_roundtrip(tmp_path):
    import pyvista as pv
    m = wall_mask()
    for ext in (".ply", ".vtp"):
        p = m.write(tmp_path / f"m{ext}")
        back = pv.read(p)
        assert np.allclose(back.points, m.barrier_mesh().points)
        assert back.n_cells == 360
    with pytest.raises(OutputExistsError):
        m.write(tmp_path / "m.ply")


# -- files --------------------------------------------------------------------------------------
def odd_mask():
    el = np.where(np.arange(360) < 90, 45.0, 10.0) + np.linspace(0, 1e-7, 360)
    m = make_mask(el, params=dict(PARAMS, extra=[1, 2], note="x"), station_id="AB-7")
    m.el_deg[7] = np.nan
    m.x_m[8] = np.nan
    m.edge[100:110] = True
    return SkyMask(m.az_deg, m.el_deg, m.dist_m, m.x_m, m.y_m, m.z_m, m.edge, m.observer,
                   m.crs, m.params, m.station_id)


@pytest.mark.parametrize("ext", [".csv", ".gpkg"])
def test_roundtrip_equal(tmp_path, ext):
    m = odd_mask()
    p = m.write(tmp_path / f"mask{ext}")
    back = read_skymask(p)
    assert back == m
    assert back.crs == CRS.from_epsg(28992)
    assert back.params["extra"] == [1, 2]
    assert not back == make_mask(10.0)


def test_csv_columns_and_sidecar(tmp_path):
    import pandas as pd
    m = wall_mask()
    m.write_csv(tmp_path / "w.csv")
    df = pd.read_csv(tmp_path / "w.csv")
    assert list(df.columns) == ["az_deg", "el_deg", "dist_m", "x_m", "y_m", "z_m", "edge"]
    assert len(df) == 360
    assert not (tmp_path / "w.json").exists()  # that name is gisvis position's summary
    meta = json.loads((tmp_path / "w.skymask.json").read_text())
    assert meta["observer"] == [X0, Y0, Z0] and CRS(meta["crs_wkt"]) == CRS(RD)
    assert meta["provenance"]["software"].startswith("gisvis")


def test_csv_bytes_equal_pandas_to_csv(tmp_path):
    """The pandas-free CSV writer gives pandas' own bytes: NaN, tiny, huge, edges."""
    rng = np.random.default_rng(7)
    el = rng.uniform(-89.0, 89.0, 360) * 10.0 ** rng.integers(-17, 1, 360)
    dist = rng.uniform(1.0, 9.0, 360) * 10.0 ** rng.integers(-9, 17, 360)
    el[::37] = dist[::37] = np.nan
    m = make_mask(el, dist)
    m.edge[::3] = True
    m.write_csv(tmp_path / "w.csv")
    expected = m.to_frame().to_csv(None, index=False, lineterminator="\n")
    assert (tmp_path / "w.csv").read_bytes() == expected.encode()
    back = read_skymask(tmp_path / "w.csv")
    for k in ("az_deg", "el_deg", "dist_m", "x_m", "y_m", "z_m", "edge"):
        np.testing.assert_array_equal(getattr(back, k), getattr(m, k))


def test_gpkg_layers_crs_counts_attributes(tmp_path):
    import pyogrio
    m = wall_mask()
    p = m.write_gpkg(tmp_path / "w.gpkg")
    layers = dict(pyogrio.list_layers(p))
    assert layers == {"skymask_footprint": "Polygon", "skymask_glyph": "Polygon",
                      "skyline": "LineString Z", "barrier_points": "Point Z",
                      "station": "Point Z", "layer_styles": None}  # + QGIS styles
    for name in LAYERS:
        assert CRS(pyogrio.read_info(p, layer=name)["crs"]) == CRS(RD)
    bp = pyogrio.read_dataframe(p, layer="barrier_points")
    assert len(bp) == 360 and set(bp.columns) >= {"az_deg", "el_deg", "dist_m", "edge"}
    assert np.allclose(np.array([g.z for g in bp.geometry]), m.z_m)
    for name in ("skymask_footprint", "skymask_glyph"):
        g = pyogrio.read_dataframe(p, layer=name)
        assert len(g) == 1
        row = g.iloc[0]
        assert row.station_id == "s1"
        assert (row.obs_x_m, row.obs_y_m, row.obs_z_m) == (X0, Y0, Z0)
        assert row.svf == pytest.approx(m.sky_view_factor())
        assert (row.step_deg, row.max_dist_m, row["mode"], row.edge_pol, row.north,
                row.obs_h_m, row.refr_coef) == (1.0, 300.0, "ray", "horizon", "grid", 1.5, 0.13)
    g = pyogrio.read_dataframe(p, layer="skymask_footprint")
    assert g.geometry.iloc[0].area == pytest.approx(m.footprint().area)


def test_gpkg_provenance_in_metadata_tables(tmp_path):
    p = wall_mask().write_gpkg(tmp_path / "w.gpkg")
    con = sqlite3.connect(p)
    refs = {r[0] for r in con.execute(
        "SELECT table_name FROM gpkg_metadata_reference r JOIN gpkg_metadata m "
        "ON m.id = r.md_file_id WHERE m.mime_type = 'application/json'")}
    ext = {r[0] for r in con.execute("SELECT table_name FROM gpkg_extensions "
                                     "WHERE extension_name = 'gpkg_metadata'")}
    con.close()
    assert refs == set(LAYERS)
    assert ext == {"gpkg_metadata", "gpkg_metadata_reference"}
    rec = read_gpkg_provenance(p, "station")
    assert rec[0]["params"]["step_deg"] == 1.0 and rec[0]["software"].startswith("gisvis")


def test_gpkg_append_many_stations(tmp_path):
    p = tmp_path / "many.gpkg"
    a, b = wall_mask(station_id="a"), make_mask(20.0, station_id="b")
    a.write_gpkg(p)
    with pytest.raises(OutputExistsError):
        b.write_gpkg(p)
    b.write_gpkg(p, append=True)
    with pytest.raises(OutputExistsError, match="already present"):
        b.write_gpkg(p, append=True)
    assert read_skymasks(p) == [a, b]
    assert read_skymask(p, "b") == b
    with pytest.raises(ParameterError, match="station_id"):
        read_skymask(p)
    with pytest.raises(ParameterError):
        read_skymask(p, "zzz")


def test_layer_prefix(tmp_path):
    import pyogrio
    m = wall_mask()
    p = write_skymasks_gpkg([m], tmp_path / "p.gpkg", layer_prefix="run1_")
    assert {n for n, _ in pyogrio.list_layers(p)} == {"run1_" + n for n in LAYERS} | {"layer_styles"}
    assert read_skymask(p, layer_prefix="run1_") == m


def test_geojson_wgs84_coordinates(tmp_path):
    m = wall_mask()
    p = m.write(tmp_path / "w.geojson")
    fc = json.loads(p.read_text())
    assert fc["type"] == "FeatureCollection" and "crs" not in fc
    feats = {f["properties"]["layer"]: f for f in fc["features"]}
    assert set(feats) == {"skymask_footprint", "skymask_glyph", "station"}
    t = Transformer.from_crs(RD, 4326, always_xy=True)
    for name, geom in (("skymask_footprint", m.footprint()), ("skymask_glyph", m.glyph())):
        native = np.asarray(geom.exterior.coords)
        lon, lat = t.transform(native[:, 0], native[:, 1])
        got = np.asarray(feats[name]["geometry"]["coordinates"][0])
        assert np.allclose(got[:, 0], lon, atol=1e-12) and np.allclose(got[:, 1], lat, atol=1e-12)
        assert feats[name]["properties"]["station_id"] == "s1"
    lon, lat, _ = t.transform(X0, Y0, Z0)  # a Point Z goes through the 3-D pipeline
    assert feats["station"]["geometry"]["coordinates"][:2] == pytest.approx([lon, lat], abs=1e-12)
    assert 4.0 < lon < 5.0 and 51.9 < lat < 52.1  # Delft


def test_writing_without_crs_raises(tmp_path):
    m = make_mask(10.0, crs=None)
    for ext in (".csv", ".gpkg", ".geojson", ".ply"):
        with pytest.raises(CRSError):
            m.write(tmp_path / f"x{ext}")
    assert list(tmp_path.iterdir()) == []


def test_existing_output_not_overwritten(tmp_path):
    m, other = wall_mask(), make_mask(3.0)
    for ext in (".csv", ".gpkg", ".geojson"):
        p = m.write(tmp_path / f"x{ext}")
        before = p.read_bytes()
        with pytest.raises(OutputExistsError):
            other.write(p)
        assert p.read_bytes() == before
        other.write(p, overwrite=True)
    assert read_skymask(tmp_path / "x.csv") == other
    assert read_skymask(tmp_path / "x.gpkg") == other


def test_failed_write_leaves_nothing(tmp_path, monkeypatch):
    import gisvis.io.vector as vector

    def boom(*a, **k):
        raise RuntimeError("disk full")
    monkeypatch.setattr(vector, "add_gpkg_metadata", boom)
    with pytest.raises(RuntimeError):
        wall_mask().write_gpkg(tmp_path / "x.gpkg")
    assert list(tmp_path.iterdir()) == []


def test_unknown_extension_raises(tmp_path):
    with pytest.raises(ParameterError):
        wall_mask().write(tmp_path / "x.shp")


def test_read_errors(tmp_path):
    with pytest.raises(InputFormatError):
        read_skymask(tmp_path / "nope.csv")
    m = wall_mask()
    m.write_csv(tmp_path / "a.csv")
    (tmp_path / "a.skymask.json").unlink()
    with pytest.raises(InputFormatError, match="sidecar"):
        read_skymask(tmp_path / "a.csv")
    m.write_csv(tmp_path / "b.csv")
    (tmp_path / "b.csv").write_text("az_deg,el_deg\n1,2\n")
    with pytest.raises(InputFormatError):
        read_skymask(tmp_path / "b.csv")
    (tmp_path / "c.gpkg").write_bytes(b"not a geopackage at all" * 10)
    with pytest.raises(InputFormatError):
        read_skymask(tmp_path / "c.gpkg")
    m.write_geojson(tmp_path / "d.geojson")
    with pytest.raises(InputFormatError):
        read_skymask(tmp_path / "d.geojson")


def test_footprint_repairs_self_intersection():
    # obstruction points not star-shaped around the observer: a bow tie
    az = np.array([0.0, 90.0, 180.0, 270.0])
    x = X0 + np.array([1.0, -1.0, 1.0, -1.0])
    y = Y0 + np.array([1.0, -1.0, -1.0, 1.0])
    m = SkyMask(az, np.zeros(4), np.ones(4), x, y, np.zeros(4), np.zeros(4, bool),
                (X0, Y0, Z0), RD)
    f = m.footprint()
    assert f.is_valid and f.area == pytest.approx(2.0)  # two triangles of area 1


def test_barrier_mesh_keeps_a_non_ascii_crs():
    """EPSG:5186's WKT holds a degree sign; the mesh's CRS must still parse back."""
    n = 36
    az = np.arange(n) * 10.0
    x0, y0 = 358770.0, 177665.0
    m = SkyMask(az, np.full(n, 10.0), np.full(n, 5.0), x0 + 5 * np.sin(np.radians(az)),
                y0 + 5 * np.cos(np.radians(az)), np.full(n, 70.0), np.zeros(n, bool),
                (x0, y0, 61.5), crs="EPSG:5186")
    mesh = m.barrier_mesh()
    assert mesh.n_cells == n
    assert CRS.from_wkt(str(mesh.field_data["crs_wkt"][0])) == CRS("EPSG:5186")


def test_layer_subset_equals_full_build():
    from gisvis.skymask import skymasks_to_geodataframes

    masks = [wall_mask(station_id="a"), make_mask(20.0, station_id="b", x0=X0 + 50)]
    full = skymasks_to_geodataframes(masks)
    assert list(full) == list(LAYERS)
    part = skymasks_to_geodataframes(masks, layers=["station", "barrier_points"])
    assert list(part) == ["station", "barrier_points"]
    for name in part:
        assert part[name].equals(full[name])
    with pytest.raises(ParameterError, match="unknown layer"):
        skymasks_to_geodataframes(masks, layers=["skyline", "roofs"])
