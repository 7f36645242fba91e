"""Public sweep API: analytic scenes, properties, options and bad input."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gisvis.errors import CoverageError, InputFormatError, NodataError, ParameterError
from gisvis.grid import Grid, to_crs
from gisvis.horizon import (
    compute_horizon,
    compute_horizons,
    horizon_arrays,
    load_dsm,
    observer_z,
)
from gisvis.geo import meridian_convergence
from gisvis.horizon import _reference as R
from gisvis.skymask import SkyMask

CRS = to_crs("EPSG:28992")


def flat_scene(size_m=100.0, res=0.5, x0=0.0, y0=0.0):
    n = int(round(size_m / res))
    return np.zeros((n, n)), Grid(x0, y0 + size_m, res, n, n, CRS)


def put_box(dsm, grid, xmin, xmax, ymin, ymax, h):
    """Raise the cells whose centres lie inside the box (box edges on cell edges)."""
    xc, yc = grid.cell_centers()
    cols = (xc > xmin) & (xc < xmax)
    rows = (yc > ymin) & (yc < ymax)
    dsm[np.ix_(rows, cols)] = h


def ray_box_entry(x, y, az_deg, box):
    """Slab-method distance at which a horizontal ray enters a box (inf if never)."""
    xmin, xmax, ymin, ymax = box
    th = math.radians(az_deg)
    dx, dy = math.sin(th), math.cos(th)
    t0, t1 = 0.0, math.inf
    for p, d, lo, hi in ((x, dx, xmin, xmax), (y, dy, ymin, ymax)):
        if abs(d) < 1e-15:
            if not lo <= p <= hi:
                return math.inf
            continue
        a, b = (lo - p) / d, (hi - p) / d
        t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
    return t0 if t0 <= t1 else math.inf


# ---------------------------------------------------------------- analytic

def test_single_wall_subtends_exact_interval():
    dsm, g = flat_scene()
    box = (40.0, 60.0, 70.0, 71.0)  # a 20 m wall, 1 m thick, 12 m high
    put_box(dsm, g, *box, 12.0)
    x, y = 53.3, 50.2
    m = compute_horizon((dsm, g), x, y, z=0.0, step_deg=0.5, max_distance_m=300)
    # Interval subtended by the wall, from its end points (corners).
    corners = [(box[0], box[2]), (box[1], box[2]), (box[0], box[3]), (box[1], box[3])]
    azc = [math.degrees(math.atan2(cx - x, cy - y)) for cx, cy in corners]  # (-180, 180]
    lo, hi = min(azc), max(azc)
    assert lo < 0 < hi  # the wall straddles north
    az = (m.az_deg + 180) % 360 - 180
    inside = (az > lo) & (az < hi)
    assert inside.sum() > 10
    for k in np.flatnonzero(inside):
        d = ray_box_entry(x, y, m.az_deg[k], box)
        assert m.el_deg[k] == pytest.approx(math.degrees(math.atan(12.0 / d)), abs=1e-9)
        assert m.dist_m[k] == pytest.approx(d, abs=1e-9)
        assert m.z_m[k] == 12.0
    # Front face: atan(h / d) with d the perpendicular distance over cos(az).
    k0 = int(np.flatnonzero(m.az_deg == 0.0)[0])
    assert m.el_deg[k0] == pytest.approx(math.degrees(math.atan(12.0 / (70.0 - y))), abs=1e-9)
    # Open sky elsewhere: flat ground at eye height reads exactly 0.
    assert np.all(m.el_deg[(az < lo - 0.01) | (az > hi + 0.01)] == 0.0)


def test_street_canyon():
    dsm, g = flat_scene(size_m=200.0)
    w, L = 12.0, 80.0  # street width and wall half-length
    x, y = 100.0 + 0.13, 100.0 + 0.07  # off-centre by less than a cell
    put_box(dsm, g, 100 - w / 2 - 8, 100 - w / 2, 100 - L, 100 + L, 18.0)   # west block
    put_box(dsm, g, 100 + w / 2, 100 + w / 2 + 8, 100 - L, 100 + L, 24.0)   # east block
    z0 = 1.5
    m = compute_horizon((dsm, g), x, y, step_deg=1.0, max_distance_m=300)
    assert m.observer[2] == pytest.approx(z0)
    east = math.degrees(math.atan((24.0 - z0) / (100 + w / 2 - x)))
    west = math.degrees(math.atan((18.0 - z0) / (x - (100 - w / 2))))
    assert m.el_deg[90] == pytest.approx(east, abs=1e-9)
    assert m.el_deg[270] == pytest.approx(west, abs=1e-9)
    # Along the street the ray only meets ground below the eye, farthest at the DSM edge.
    d_end = 200.0 - y
    assert m.el_deg[0] == pytest.approx(-math.degrees(math.atan(z0 / d_end)), abs=1e-9)
    assert m.edge[0]
    assert m.el_deg[0] < 0 and m.el_deg[180] < 0
    # Across-street directions are high, along-street ones low.
    assert m.el_deg[60:120].min() > 45 and m.el_deg[240:300].min() > 40


def test_courtyard_enclosed_every_azimuth():
    dsm, g = flat_scene()
    put_box(dsm, g, 30, 70, 30, 70, 15.0)
    put_box(dsm, g, 40, 60, 40, 60, 0.0)  # yard 20 x 20 m
    x, y, z0 = 50.0 + 0.21, 50.0 - 0.17, 0.0
    m = compute_horizon((dsm, g), x, y, z=z0, step_deg=2.0, max_distance_m=300)
    yard = (40.0, 60.0, 40.0, 60.0)
    for k, az in enumerate(m.az_deg):
        # Distance to the yard's wall along the ray (exit of the yard box).
        th = math.radians(az)
        dx, dy = math.sin(th), math.cos(th)
        ts = []
        if abs(dx) > 1e-15:
            ts.append(((yard[1] if dx > 0 else yard[0]) - x) / dx)
        if abs(dy) > 1e-15:
            ts.append(((yard[3] if dy > 0 else yard[2]) - y) / dy)
        assert m.el_deg[k] == pytest.approx(math.degrees(math.atan(15.0 / min(ts))), abs=1e-9)
    assert m.el_deg.min() >= math.degrees(math.atan(15.0 / (10.3 * math.sqrt(2))))
    assert m.edge.all()  # the 300 m range leaves the 100 m DSM


@pytest.mark.parametrize("res", [0.04, 0.02])
def test_pyramid_from_apex_exact_limit(res):
    # A 45-degree pyramid seen from (just above) its apex: along azimuth th the
    # surface falls with slope max(|sin|, |cos|), so the horizon is
    # -atan(m (1 + eps / W)) -> -atan(1/sqrt 2) = -35.26 deg on the diagonals.
    # The exact cell traversal converges to it linearly in the cell size.
    W, eps = 20.0, 0.05
    n = int(round(2 * W / res))
    xc = (np.arange(n) + 0.5) * res - W
    X, Y = np.meshgrid(xc, -xc)
    P = W - np.maximum(abs(X), abs(Y))
    g = Grid(-W, W, res, n, n, CRS)
    m = compute_horizon((P, g), 1e-7, 1e-7, z=W + eps, step_deg=5, max_distance_m=40)
    th = np.radians(m.az_deg)
    slope = np.maximum(abs(np.sin(th)), abs(np.cos(th)))
    expect = -np.degrees(np.arctan(slope * (1 + eps / W)))
    err = np.abs(m.el_deg - expect).max()
    assert err < 0.75 * res  # degrees; 0.014 deg at 0.02 m cells
    diag = m.el_deg[m.az_deg % 90 == 45]
    assert np.all(np.abs(np.abs(diag) - math.degrees(math.atan(1 / math.sqrt(2)))) < 0.1)
    assert np.all(np.abs(np.abs(diag) - 39.76) > 4)  # not the nearest-cell artefact


def test_cell_size_independence():
    out = []
    for res in (0.25, 0.5, 1.0):
        dsm, g = flat_scene(res=res)
        put_box(dsm, g, 60, 64, 20, 80, 20.0)
        put_box(dsm, g, 10, 30, 70, 75, 9.0)
        put_box(dsm, g, 20, 22, 20, 22, 30.0)
        out.append(compute_horizon((dsm, g), 45.3, 48.9, z=2.0, step_deg=2.0,
                                   max_distance_m=300))
    for m in out[1:]:
        np.testing.assert_allclose(m.el_deg, out[0].el_deg, atol=1e-9)
        np.testing.assert_allclose(m.dist_m, out[0].dist_m, atol=1e-9)


def test_curvature_lowers_far_mast():
    dsm = np.zeros((3, 400))
    g = Grid(0.0, 30.0, 10.0, 400, 3, CRS)
    dsm[1, 300] = 100.0  # a mast ~3 km east
    m0 = compute_horizon((dsm, g), 5.0, 15.0, z=0.0, step_deg=90, max_distance_m=4000)
    m1 = compute_horizon((dsm, g), 5.0, 15.0, z=0.0, step_deg=90, max_distance_m=4000,
                         curvature=True, refraction_coeff=0.13)
    d = 3000.0 - 5.0
    assert m0.el_deg[1] == pytest.approx(math.degrees(math.atan(100 / d)), abs=1e-9)
    drop = d * d / (2 * 6371000.0) * (1 - 0.13)
    assert m1.el_deg[1] == pytest.approx(math.degrees(math.atan((100 - drop) / d)), abs=1e-9)


def test_roof_observer_negative_and_nothing_seen():
    dsm, g = flat_scene(size_m=20, res=1.0)
    dsm[8:12, 8:12] = 30.0
    m = compute_horizon((dsm, g), 10.5, 10.5, step_deg=10)  # on the roof, 31.5 m eye
    assert m.observer[2] == pytest.approx(31.5)
    assert np.all(m.el_deg < 0)
    # Range shorter than the own cell: nothing crossed.
    m = compute_horizon((dsm, g), 10.5, 10.5, step_deg=90, max_distance_m=0.2)
    assert np.all(m.el_deg == -90.0) and np.all(np.isnan(m.dist_m))


def test_observer_z_bilinear_and_nearest_at_border():
    dsm = np.array([[0.0, 10.0], [20.0, 30.0]])
    g = Grid(0.0, 2.0, 1.0, 2, 2, CRS)
    z = observer_z(dsm, g, [1.0, 0.5, 0.1, 1.75], [1.0, 1.5, 1.9, 0.25])
    np.testing.assert_allclose(z, [15.0, 0.0, 0.0, 30.0])
    m = compute_horizon((dsm, g), 1.0, 1.0, observer_height_m=2.0, step_deg=90)
    assert m.observer[2] == pytest.approx(17.0)


# ---------------------------------------------------------------- options

def test_edge_policies_and_flags():
    dsm, g = flat_scene(size_m=40, res=0.5)
    put_box(dsm, g, 30, 32, 0, 40, 10.0)
    dsm[10, :] = np.nan  # a nodata row 14.6 m to the north
    x, y = 20.3, 20.1
    kw = dict(step_deg=5, max_distance_m=15)
    ign = compute_horizon((dsm, g), x, y, **kw)
    # North: the ray leaves the DSM at 20 m > 15 m but crosses the nodata row.
    assert ign.edge[0]
    # East: the wall at 9.7 m; the 15 m ray stays inside the DSM.
    assert not ign.edge[18]
    # South: 20 m of DSM, no nodata -> no flag; with a 25 m range the edge is hit.
    assert not ign.edge[36]
    assert compute_horizon((dsm, g), x, y, step_deg=5, max_distance_m=25).edge[36]
    unk = compute_horizon((dsm, g), x, y, edge_policy="unknown", **kw)
    zero = compute_horizon((dsm, g), x, y, edge_policy="zero", **kw)
    np.testing.assert_array_equal(unk.edge, ign.edge)
    assert np.all(np.isnan(unk.el_deg[ign.edge]))
    np.testing.assert_array_equal(unk.el_deg[~ign.edge], ign.el_deg[~ign.edge])
    np.testing.assert_array_equal(zero.el_deg[ign.edge], np.maximum(ign.el_deg[ign.edge], 0))
    assert np.all(ign.el_deg[ign.edge] < 0)  # ground below the eye


def test_true_north_rotates_rays_by_convergence():
    # Göteborg-like: EPSG:3007 at a point away from its central meridian.
    crs = "EPSG:3007"
    import pyproj

    x, y = 200000.0, 6400000.0
    conv = float(meridian_convergence(crs, [x], [y])[0])
    # Numeric check of the sign: the grid azimuth of true north is -conv.
    c = pyproj.CRS(crs)
    fwd = pyproj.Transformer.from_crs(c, c.geodetic_crs, always_xy=True)
    inv = pyproj.Transformer.from_crs(c.geodetic_crs, c, always_xy=True)
    lon, lat = fwd.transform(x, y)
    x2, y2 = inv.transform(lon, lat + 1e-4)
    assert math.degrees(math.atan2(x2 - x, y2 - y)) == pytest.approx(-conv, abs=1e-4)
    assert abs(conv) > 0.5
    rng = np.random.default_rng(0)
    dsm = rng.uniform(0, 8, (60, 60))
    g = Grid(x - 15.0, y + 15.0, 0.5, 60, 60, crs)
    m = compute_horizon((dsm, g), x + 0.11, y - 0.07, z=4.0, step_deg=15, north="true",
                        max_distance_m=12)
    conv = float(meridian_convergence(crs, [x + 0.11], [y - 0.07])[0])
    assert m.params["convergence_deg"] == pytest.approx(conv, abs=1e-12)
    ref = R.ray_mask(dsm, g, x + 0.11, y - 0.07, 4.0, m.az_deg - conv, 12)
    np.testing.assert_allclose(m.el_deg, ref["el_deg"], atol=1e-9)
    np.testing.assert_array_equal(m.az_deg, np.arange(0, 360, 15.0))


def test_skymask_fields_and_params():
    dsm, g = flat_scene(size_m=30, res=0.5)
    m = compute_horizon((dsm, g), 10.2, 12.9, step_deg=10, station_id="S1")
    assert isinstance(m, SkyMask) and m.station_id == "S1"
    assert m.az_deg.shape == m.el_deg.shape == m.edge.shape == (36,)
    for key in ("step_deg", "max_distance_m", "mode", "edge_policy", "north", "curvature",
                "refraction_coeff", "observer_height_m", "x", "y", "z"):
        assert key in m.params
    assert m.params["z"] == m.observer[2] == pytest.approx(1.5)
    assert m.crs == g.crs


def test_batch_equals_single():
    rng = np.random.default_rng(4)
    dsm = rng.uniform(0, 15, (80, 80))
    g = Grid(0.0, 40.0, 0.5, 80, 80, CRS)
    xs = rng.uniform(5, 35, 12)
    ys = rng.uniform(5, 35, 12)
    heights = rng.uniform(1, 3, 12)
    masks = compute_horizons((dsm, g), xs, ys, heights=heights, step_deg=4, max_distance_m=20,
                             station_ids=[f"s{i}" for i in range(12)])
    arrs = horizon_arrays((dsm, g), xs, ys, heights=heights, step_deg=4, max_distance_m=20,
                          chunk_size=5)
    for i, m in enumerate(masks):
        one = compute_horizon((dsm, g), xs[i], ys[i], observer_height_m=heights[i], step_deg=4,
                              max_distance_m=20)
        np.testing.assert_array_equal(m.el_deg, one.el_deg)
        np.testing.assert_array_equal(arrs["el_deg"][i], one.el_deg)
        assert m.station_id == f"s{i}"


def test_errors_mask_mode():
    dsm, g = flat_scene(size_m=20, res=1.0)
    dsm[3, 3] = np.nan
    out = horizon_arrays((dsm, g), [10.0, 50.0, 3.5], [10.0, 10.0, 16.5], step_deg=90,
                         errors="mask")
    np.testing.assert_array_equal(out["valid"], [True, False, False])
    assert np.isnan(out["el_deg"][1:]).all() and np.isfinite(out["el_deg"][0]).all()


def test_load_dsm_path_reads_window(tmp_path):
    from gisvis.io.raster import write_raster

    rng = np.random.default_rng(2)
    dsm = rng.uniform(0, 20, (200, 240))
    dsm[0, 0] = np.nan
    g = Grid(1000.0, 3000.0, 0.5, 240, 200, CRS)
    p = write_raster(tmp_path / "dsm.tif", dsm, g)
    arr, wg = load_dsm(p, x=1060.0, y=2950.0, max_distance_m=10)
    assert arr.shape == (42, 42) and wg.res == 0.5
    assert wg.x0 == pytest.approx(1060.0 - 10.5) and wg.y_top == pytest.approx(2950.0 + 10.5)
    full, _ = load_dsm(p)
    assert np.isnan(full[0, 0]) and full.shape == (200, 240)
    a = compute_horizon(p, 1060.3, 2950.2, step_deg=5, max_distance_m=10)
    b = compute_horizon((full.astype(np.float32).astype(float), g), 1060.3, 2950.2, step_deg=5,
                        max_distance_m=10)
    np.testing.assert_allclose(a.el_deg, b.el_deg, atol=1e-9)
    np.testing.assert_array_equal(a.edge, b.edge)


# Bad input and its specific error (on a 20 m flat scene with nodata at (3.5, 16.5)).
BAD_INPUT = [
    (dict(x=500.0), CoverageError),
    (dict(x=float("nan")), CoverageError),
    (dict(x=3.5, y=16.5), NodataError),
    (dict(step_deg=7), ParameterError),
    (dict(step_deg=0), ParameterError),
    (dict(max_distance_m=0), ParameterError),
    (dict(max_distance_m=-5), ParameterError),
    (dict(mode="cone"), ParameterError),
    (dict(mode="sector", step_deg=120), ParameterError),
    (dict(edge_policy="hide"), ParameterError),
    (dict(north="magnetic"), ParameterError),
    (dict(refraction_coeff=1.5), ParameterError),
    (dict(observer_height_m=float("inf")), ParameterError),
]


@pytest.mark.parametrize("kw, err", BAD_INPUT)
def test_bad_input(kw, err):
    dsm, g = flat_scene(size_m=20, res=1.0)
    dsm[3, 3] = np.nan
    args = dict(x=10.0, y=10.0)
    args.update(kw)
    with pytest.raises(err):
        compute_horizon((dsm, g), args.pop("x"), args.pop("y"), **args)


def test_bad_dsm_tuple():
    with pytest.raises(ParameterError):
        compute_horizon((np.zeros((3, 3)), Grid(0, 3, 1.0, 4, 3, CRS)), 1.0, 1.0)


# ---------------------------------------------------------------- properties

dsms = st.integers(0, 2**31 - 1).map(
    lambda s: np.random.default_rng(s).integers(0, 12, (14, 14)).astype(float))
fracs = st.floats(0.2, 0.8)


@settings(max_examples=25, deadline=None)
@given(dsms, fracs, fracs, st.floats(0.0, 14.0))
def test_rot90_rotates_mask(dsm, fu, fv, z0):
    n = dsm.shape[0]
    g = Grid(0.0, float(n), 1.0, n, n, CRS)
    x, y = fu * n, n - fv * n
    m = compute_horizon((dsm, g), x, y, z=z0, step_deg=5, max_distance_m=30)
    # np.rot90 turns the map counter-clockwise: what was east is now north.
    # Old cell-unit point (u, v) -> new (v, n - u).
    rot = np.rot90(dsm)
    xr, yr = fv * n, n - (n - fu * n)
    mr = compute_horizon((rot, g), xr, yr, z=z0, step_deg=5, max_distance_m=30)
    np.testing.assert_allclose(mr.el_deg, np.roll(m.el_deg, -18), atol=1e-7)
    np.testing.assert_array_equal(mr.edge, np.roll(m.edge, -18))


@settings(max_examples=25, deadline=None)
@given(dsms, fracs, fracs, st.floats(0.0, 14.0), st.integers(0, 195), st.floats(0.1, 20))
def test_raising_a_cell_never_lowers_horizon(dsm, fu, fv, z0, cell, dh):
    n = dsm.shape[0]
    g = Grid(0.0, float(n), 1.0, n, n, CRS)
    x, y = fu * n, n - fv * n
    for mode in ("ray", "sector"):
        a = compute_horizon((dsm, g), x, y, z=z0, step_deg=10, max_distance_m=30, mode=mode)
        up = dsm.copy()
        up.flat[cell] += dh
        b = compute_horizon((up, g), x, y, z=z0, step_deg=10, max_distance_m=30, mode=mode)
        assert np.all(b.el_deg >= a.el_deg - 1e-12)


@settings(max_examples=25, deadline=None)
@given(dsms, fracs, fracs, st.floats(0.0, 14.0))
def test_sector_at_least_ray(dsm, fu, fv, z0):
    n = dsm.shape[0]
    g = Grid(0.0, float(n), 1.0, n, n, CRS)
    x, y = fu * n, n - fv * n
    r = compute_horizon((dsm, g), x, y, z=z0, step_deg=10, max_distance_m=30)
    s = compute_horizon((dsm, g), x, y, z=z0, step_deg=10, max_distance_m=30, mode="sector")
    assert np.all(s.el_deg >= r.el_deg - 1e-12)
    # Each (closed) sector also contains its two boundary rays, 5 deg either side.
    b = compute_horizon((dsm, g), x, y, z=z0, step_deg=5, max_distance_m=30).el_deg
    edges = np.maximum(np.roll(b, 1)[::2], np.roll(b, -1)[::2])  # az 10k -/+ 5
    assert np.all(s.el_deg >= edges - 1e-12)


# ---------------------------------------------------------------- fast path == plain path

def _same(a, b):
    for k in ("el_deg", "dist_m", "x_m", "y_m", "z_m"):
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-12, err_msg=k)
    np.testing.assert_array_equal(a["edge"], b["edge"])
    np.testing.assert_array_equal(a["valid"], b["valid"])


@pytest.mark.parametrize("mode", ["ray", "sector"])
def test_window_crop_and_pruning_equal_plain_kernels(mode):
    # A DSM much larger than the range: the fast path crops it around the
    # stations (whole-cell shifts) and prunes with the pyramid; stations near
    # the border, nodata, +-inf (read as nodata) and an outside station.
    rng = np.random.default_rng(12)
    n = 240
    dsm = rng.uniform(0, 3, (n, n))
    for _ in range(40):
        r, c = rng.integers(0, n - 10, 2)
        dsm[r:r + rng.integers(2, 10), c:c + rng.integers(2, 10)] = rng.uniform(5, 30)
    dsm[rng.random(dsm.shape) < 0.01] = np.nan
    dsm[100, 101] = np.inf
    dsm[5, 7] = -np.inf
    g = Grid(1000.0, 1000.0 + n * 0.5, 0.5, n, n, CRS)
    xs = np.array([1060.3, 1002.1, 1110.7, 1033.3, 900.0])
    ys = np.array([1060.1, 1003.9, 1115.2, 1118.8, 1050.0])
    kw = dict(step_deg=5.0 if mode == "ray" else 10.0, max_distance_m=12.0, mode=mode,
              errors="mask", curvature=True)
    fast = horizon_arrays((dsm, g), xs, ys, **kw)
    plain = horizon_arrays((dsm, g), xs, ys, _fast=False, **kw)
    assert not fast["valid"][-1] and fast["valid"][:-1].all()
    _same(fast, plain)
    assert fast["edge"][1].any()  # near the border


@pytest.mark.parametrize("inf", [False, True])
def test_one_shot_prep_equals_plain_kernels(inf):
    # The one-shot path finds +-inf, block maxima and nodata in one pass over
    # its window; every output equals the plain kernels (which replace +-inf
    # up front) for stations with and without nodata or +-inf in range.
    dsm, g = _engine_scene()
    if not inf:
        dsm = np.where(np.isfinite(dsm), dsm, np.nan)
    xs, ys = _engine_stations(dsm, g, k=10, seed=5)
    xs = np.append(xs, [g.x0 + 61.3, g.x0 + 5.1])  # beside the +inf and the -inf cell
    ys = np.append(ys, [g.y_top - 60.2, g.y_top - 3.2])
    for kw in (dict(step_deg=3.0, max_distance_m=20.0), dict(step_deg=8.0, max_distance_m=6.0,
                                                             curvature=True)):
        plain = horizon_arrays((dsm, g), xs, ys, _fast=False, **kw)
        for i, (x, y) in enumerate(zip(xs, ys)):
            m = compute_horizon((dsm, g), x, y, **kw)
            for key, v in (("el_deg", m.el_deg), ("dist_m", m.dist_m), ("x_m", m.x_m),
                           ("y_m", m.y_m), ("z_m", m.z_m), ("edge", m.edge)):
                np.testing.assert_array_equal(v, plain[key][i], err_msg=f"{key} {i}")
        fast = horizon_arrays((dsm, g), xs, ys, **kw)
        _arrays_equal(fast, plain)


@pytest.mark.parametrize("nan_frac", [0.0, 0.02])
def test_block_suffix_exit_changes_nothing(monkeypatch, nan_frac):
    # The per-ray block bound (SUFFIX_SHIFT) only stops rays sooner; every
    # output equals the global-maximum exit and the brute force.
    from gisvis.horizon import sweep

    rng = np.random.default_rng(77)
    shape = (120, 100)
    rr, _ = np.mgrid[0:shape[0], 0:shape[1]]
    dsm = 0.2 * rr + rng.uniform(0, 1, shape)  # sloped ground
    for _ in range(8):
        r, c = rng.integers(0, shape[0] - 3), rng.integers(0, shape[1] - 3)
        dsm[r:r + 2, c:c + 2] = rng.uniform(30, 60)  # towers
    dsm[rng.random(shape) < nan_frac] = np.nan
    dsm[50:52, 30:33] = np.nan
    grid = Grid(1000.0, 2000.0, 0.5, shape[1], shape[0], "EPSG:28992")
    xs = grid.x0 + rng.uniform(5, 45, 12)
    ys = grid.y_top - rng.uniform(5, 55, 12)
    ok = np.isfinite(dsm[((grid.y_top - ys) / 0.5).astype(int), ((xs - grid.x0) / 0.5).astype(int)])
    xs, ys = xs[ok], ys[ok]
    outs = {}
    for shift in (0, 2, 5):
        monkeypatch.setattr(sweep, "SUFFIX_SHIFT", shift)
        outs[shift] = horizon_arrays((dsm, grid), xs, ys, step_deg=2, max_distance_m=40)
    for shift in (2, 5):
        for key in ("el_deg", "dist_m", "x_m", "y_m", "z_m", "edge"):
            np.testing.assert_array_equal(outs[shift][key], outs[0][key])
    o = outs[5]
    for i in range(2):
        ref = R.ray_mask(dsm, grid, xs[i], ys[i], o["observer"][i, 2], o["az_deg"], 40)
        np.testing.assert_allclose(o["el_deg"][i], ref["el_deg"], atol=1e-9)
        np.testing.assert_array_equal(o["edge"][i], ref["edge"])


# ---------------------------------------------------------------- HorizonEngine == one-shot

def _engine_scene():
    """Towers on rough sloped ground, nodata, +-inf, a 0.5 m grid larger than the range."""
    rng = np.random.default_rng(2024)
    n = 260
    rr, _ = np.mgrid[0:n, 0:n]
    dsm = 0.05 * rr + rng.uniform(0, 2, (n, n))
    for _ in range(50):
        r, c = rng.integers(0, n - 12, 2)
        dsm[r:r + rng.integers(2, 12), c:c + rng.integers(2, 12)] = rng.uniform(5, 40)
    dsm[rng.random(dsm.shape) < 0.004] = np.nan
    dsm[100:103, 40:44] = np.nan
    dsm[120, 121] = np.inf
    dsm[7, 9] = -np.inf
    g = Grid(5000.0, 9000.0 + n * 0.5, 0.5, n, n, CRS)
    return dsm, g


def _engine_stations(dsm, g, k=40, seed=3):
    """Random stations plus ones exactly on cell edges and corners and at the border."""
    rng = np.random.default_rng(seed)
    xs = list(g.x0 + rng.uniform(1, 129, k))
    ys = list(g.y_top - rng.uniform(1, 129, k))
    xs += [g.x0 + 60.0, g.x0 + 60.25, g.x0 + 33.5, g.x0 + 0.1, g.x0 + 129.9, g.x0 + 64.0]
    ys += [g.y_top - 40.25, g.y_top - 70.0, g.y_top - 12.5, g.y_top - 0.2, g.y_top - 64.3,
           g.y_top - 64.0]
    xs, ys = np.array(xs), np.array(ys)
    ok = np.isfinite(observer_z(dsm, g, xs, ys))
    return xs[ok], ys[ok]


def _arrays_equal(a, b):
    for key in ("az_deg", "el_deg", "dist_m", "x_m", "y_m", "z_m", "edge", "observer", "valid",
                "convergence_deg", "z_given", "heights_m"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert a["params"] == b["params"] and a["crs"] == b["crs"]


ENGINE_OPTIONS = [
    dict(),
    dict(step_deg=5.0, max_distance_m=40.0, curvature=True, refraction_coeff=0.2),
    dict(step_deg=2.0, max_distance_m=25.0, north="true", edge_policy="zero"),
    dict(step_deg=4.0, max_distance_m=30.0, edge_policy="unknown", observer_height_m=0.0),
    dict(step_deg=10.0, max_distance_m=20.0, mode="sector"),
    dict(step_deg=6.0, max_distance_m=15.0, mode="sector", north="true", curvature=True),
]


@pytest.mark.parametrize("kw", ENGINE_OPTIONS)
def test_engine_equals_one_shot_exactly(kw):
    from gisvis.horizon import HorizonEngine

    dsm, g = _engine_scene()
    xs, ys = _engine_stations(dsm, g, k=12 if kw.get("mode") == "sector" else 40)
    eng = HorizonEngine((dsm, g))
    for i, (x, y) in enumerate(zip(xs, ys)):
        # the array path (horizon_arrays -> SkyMask) is the reference
        one = compute_horizons((dsm, g), [x], [y], station_ids=[f"s{i}"], **kw)[0]
        for m in (compute_horizon((dsm, g), x, y, station_id=f"s{i}", **kw),
                  eng.horizon(x, y, station_id=f"s{i}", **kw),
                  compute_horizon(eng, x, y, station_id=f"s{i}", **kw)):
            assert m == one
            assert m.params == one.params and list(m.params) == list(one.params)
            assert type(m.params["x"]) is float and m.observer == one.observer
    # an absolute eye height, and one that is NaN (falls back to the DSM)
    for z in (12.5, float("nan")):
        ref = compute_horizons((dsm, g), [xs[0]], [ys[0]], zs=[z], **kw)[0]
        ref.station_id = ""
        assert eng.horizon(xs[0], ys[0], z=z, **kw) == ref
        assert compute_horizon((dsm, g), xs[0], ys[0], z=z, **kw) == ref
    # many stations at once: arrays, masks, and stations that are masked out
    _arrays_equal(horizon_arrays(eng, xs, ys, **kw), horizon_arrays((dsm, g), xs, ys, **kw))
    bad_x = np.append(xs, [g.x0 - 50.0, g.x0 + 42.0 * 0.5 + 0.25])
    bad_y = np.append(ys, [ys[0], g.y_top - 100.0 * 0.5 - 0.25])  # outside; on nodata
    a = horizon_arrays(eng, bad_x, bad_y, errors="mask", **kw)
    assert not a["valid"][-2:].any()
    _arrays_equal(a, horizon_arrays((dsm, g), bad_x, bad_y, errors="mask", **kw))
    ids = [f"s{i}" for i in range(len(xs))]
    assert (compute_horizons(eng, xs, ys, station_ids=ids, **kw)
            == compute_horizons((dsm, g), xs, ys, station_ids=ids, **kw))


def test_engine_equals_brute_force():
    from gisvis.horizon import HorizonEngine

    dsm, g = _engine_scene()
    clean = np.where(np.isfinite(dsm), dsm, np.nan)  # +-inf read as nodata
    xs, ys = _engine_stations(dsm, g, k=4, seed=9)
    eng = HorizonEngine((dsm, g))
    for x, y in zip(xs[:4], ys[:4]):
        m = eng.horizon(x, y, step_deg=3, max_distance_m=35, curvature=True)
        ref = R.ray_mask(clean, g, x, y, m.observer[2], m.az_deg, 35, curvature=True)
        np.testing.assert_allclose(m.el_deg, ref["el_deg"], atol=1e-9)
        np.testing.assert_allclose(m.dist_m, ref["dist_m"], atol=1e-9)
        np.testing.assert_array_equal(m.z_m, ref["z_m"])
        np.testing.assert_array_equal(m.edge, ref["edge"])
    s = eng.horizon(xs[0], ys[0], step_deg=30, max_distance_m=12, mode="sector")
    for k in (0, 4, 9):
        ref = R.sector_horizon(clean, g, xs[0], ys[0], s.observer[2], s.az_deg[k], 30, 12)
        assert s.el_deg[k] == pytest.approx(ref["el_deg"], abs=1e-9)


@pytest.mark.parametrize("kw, err", BAD_INPUT)
def test_engine_errors_match_one_shot(kw, err):
    from gisvis.horizon import HorizonEngine

    dsm, g = flat_scene(size_m=20, res=1.0)
    dsm[3, 3] = np.nan
    eng = HorizonEngine((dsm, g))
    msgs = []
    for target in ((dsm, g), eng):
        for one in (True, False):
            args = dict(x=10.0, y=10.0)
            args.update(kw)
            x, y = args.pop("x"), args.pop("y")
            with pytest.raises(err) as exc:
                if one:
                    compute_horizon(target, x, y, **args)
                else:
                    horizon_arrays(target, [x], [y], **args)
            msgs.append(str(exc.value))
    assert len(set(msgs)) == 1, msgs


def test_engine_input_checks_and_isolation(tmp_path):
    from gisvis.horizon import HorizonEngine
    from gisvis.io.raster import write_raster

    with pytest.raises(ParameterError):
        HorizonEngine((np.zeros((3, 3)), Grid(0, 3, 1.0, 4, 3, CRS)))
    with pytest.raises(ParameterError):
        HorizonEngine((np.zeros((3, 3)),))
    with pytest.raises(InputFormatError):
        HorizonEngine(tmp_path / "missing.tif")
    dsm, g = _engine_scene()
    dsm = np.where(np.isfinite(dsm), dsm, np.nan)
    eng = HorizonEngine((dsm, g))
    x, y = g.x0 + 50.3, g.y_top - 60.7
    before = eng.horizon(x, y, max_distance_m=30)
    dsm[:] = 0.0  # the engine holds its own copy
    assert eng.horizon(x, y, max_distance_m=30) == before
    assert not eng.dsm.flags.writeable
    with pytest.raises(ParameterError):
        HorizonEngine(eng)
    # from a file: equal to the one-shot call on the same file
    dsm2, _ = _engine_scene()
    p = write_raster(tmp_path / "dsm.tif", np.where(np.isfinite(dsm2), dsm2, np.nan), g,
                     nodata=-9999.0)
    ref = compute_horizons(p, [x], [y], max_distance_m=30, station_ids=[""])[0]
    assert HorizonEngine(p).horizon(x, y, max_distance_m=30) == ref
    assert compute_horizon(p, x, y, max_distance_m=30) == ref


def test_many_nodata_cells_keep_edge_flags():
    # More than 200,000 nodata cells in the window used to drop the nodata
    # list, so rays stopped by the early exit missed the nodata beyond.
    from gisvis.horizon import HorizonEngine

    n = 1000
    rng = np.random.default_rng(0)
    dsm = np.zeros((n, n))
    dsm[rng.random((n, n)) < 0.3] = np.nan
    g = Grid(0.0, float(n), 1.0, n, n, CRS)
    xs, ys = np.array([300.5, 700.5]), np.array([300.5, 700.5])
    for x, y in zip(xs, ys):  # a clean yard walled in 5 m around each station
        r, c = int(g.y_top - y), int(x)
        dsm[r - 8:r + 9, c - 8:c + 9] = 0.0
        dsm[r - 5:r + 6, c - 5] = dsm[r - 5:r + 6, c + 5] = 50.0
        dsm[r - 5, c - 5:c + 6] = dsm[r + 5, c - 5:c + 6] = 50.0
    assert np.isnan(dsm).sum() > 200_000
    kw = dict(step_deg=45, max_distance_m=290)
    outs = [horizon_arrays((dsm, g), xs, ys, **kw),
            horizon_arrays((dsm, g), xs, ys, _fast=False, **kw),
            horizon_arrays(HorizonEngine((dsm, g)), xs, ys, **kw)]
    ref = R.ray_mask(dsm, g, xs[0], ys[0], outs[0]["observer"][0, 2], outs[0]["az_deg"], 290)
    assert ref["edge"].all()
    for o in outs:
        np.testing.assert_array_equal(o["edge"][0], ref["edge"])
        np.testing.assert_allclose(o["el_deg"][0], ref["el_deg"], atol=1e-9)


def test_engine_serves_load_dsm_and_candidate_grids():
    from gisvis.horizon import HorizonEngine, horizon_grid

    dsm, g = _engine_scene()
    eng = HorizonEngine((dsm, g))
    arr, grid = load_dsm(eng)
    np.testing.assert_array_equal(arr, np.where(np.isfinite(dsm), dsm, np.nan))
    assert grid == g
    x, y = g.x0 + 60.3, g.y_top - 70.1
    a = horizon_grid(eng, x, y, half_width_m=2, spacing_m=1.0, step_deg=10, max_distance_m=20)
    b = horizon_grid((dsm, g), x, y, half_width_m=2, spacing_m=1.0, step_deg=10,
                     max_distance_m=20)
    np.testing.assert_array_equal(a.el_deg, b.el_deg)
    np.testing.assert_array_equal(a.edge, b.edge)


def test_campus_fast_paths_equal_plain_kernels_exactly():
    # The bundled campus (rising ground, buildings, trees): batch (seeded,
    # suffix-skipping), one-shot (fused window prep) and engine equal the
    # plain kernels bit for bit.
    from gisvis import sample
    from gisvis.horizon import HorizonEngine

    dsm, g = load_dsm(sample.sample_paths()["dsm"])
    stations = sample.campus_stations()
    rng = np.random.default_rng(4)
    xs = np.concatenate([[s["x_m"] for s in stations], g.x0 + rng.uniform(60, 240, 30)])
    ys = np.concatenate([[s["y_m"] for s in stations], g.y_top - rng.uniform(60, 240, 30)])
    ok = np.isfinite(observer_z(dsm, g, xs, ys))
    xs, ys = xs[ok], ys[ok]
    plain = horizon_arrays((dsm, g), xs, ys, _fast=False)
    fast = horizon_arrays((dsm, g), xs, ys)
    eng = HorizonEngine((dsm, g))
    for key in ("el_deg", "dist_m", "x_m", "y_m", "z_m", "edge"):
        np.testing.assert_array_equal(fast[key], plain[key], err_msg=key)
    for i in range(len(stations)):
        for m in (compute_horizon((dsm, g), xs[i], ys[i]), eng.horizon(xs[i], ys[i])):
            for key, v in (("el_deg", m.el_deg), ("dist_m", m.dist_m), ("x_m", m.x_m),
                           ("y_m", m.y_m), ("z_m", m.z_m), ("edge", m.edge)):
                np.testing.assert_array_equal(v, plain[key][i], err_msg=key)
    # (a random station: the campus stations sit on cell corners, where rays
    # at 45 degrees leave the grid exactly through its corner)
    ref = R.ray_mask(dsm, g, xs[-1], ys[-1], plain["observer"][-1, 2], plain["az_deg"][::15],
                     300.0)
    np.testing.assert_allclose(plain["el_deg"][-1, ::15], ref["el_deg"], atol=1e-9)
    np.testing.assert_array_equal(plain["edge"][-1, ::15], ref["edge"])
