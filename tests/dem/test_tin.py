"""TIN construction and TIN -> raster on analytic surfaces."""

import numpy as np
import pytest

from gisvis.dem import TIN, build_tin, points_to_dem, tin_to_raster
from gisvis.errors import (DegenerateGeometryError, EmptyInputError, InputFormatError,
                           OutputExistsError, ParameterError)
from gisvis.grid import Grid, aligned_grid

from dem_reference import X0, Y0


def _centres(grid):
    xs, ys = grid.cell_centers()
    return np.meshgrid(xs, ys)


def test_plane_reproduced_exactly_at_cell_centres(rng):
    a, b, c = 0.37, -1.25, 12.0
    n = 2000
    x = X0 + rng.random(n) * 40
    y = Y0 + rng.random(n) * 30
    # plus lattice points sitting exactly on cell centres and corners (ties)
    g = np.mgrid[0:40:0.25, 0:30:0.25].reshape(2, -1)
    x = np.concatenate((x, X0 + g[0]))
    y = np.concatenate((y, Y0 + g[1]))
    z = a * (x - X0) + b * (y - Y0) + c
    dem, grid = points_to_dem((x, y, z), res_m=0.5)
    cx, cy = _centres(grid)
    truth = a * (cx - X0) + b * (cy - Y0) + c
    inside = (cx >= X0) & (cx <= X0 + 39.75) & (cy >= Y0) & (cy <= Y0 + 29.75)
    assert np.isfinite(dem[inside]).all()
    np.testing.assert_allclose(dem[inside], truth[inside], atol=1e-9, rtol=0)


def _pyramid_points(rng, half=10.0, h=8.0):
    """Points on a square pyramid; the ridges are sampled densely (0.05 m) and other
    points keep >= 0.06 m away from them, so every ridge piece is a Gabriel edge and
    hence an edge of the Delaunay TIN: no triangle crosses a ridge."""
    t = np.arange(-half, half + 1e-9, 0.05)
    ridge = np.concatenate([np.column_stack((t, t)), np.column_stack((t, -t))])
    p = rng.uniform(-half, half, (6000, 2))
    d = np.minimum(np.abs(p[:, 0] - p[:, 1]), np.abs(p[:, 0] + p[:, 1])) / np.sqrt(2)
    p = p[d > 0.06]
    edge = np.arange(-half, half + 1e-9, 0.5)
    border = np.concatenate([np.column_stack((edge, np.full_like(edge, s))) for s in (-half, half)]
                            + [np.column_stack((np.full_like(edge, s), edge)) for s in (-half, half)])
    pts = np.unique(np.concatenate((ridge, p, border)), axis=0)
    z = h * (1 - np.maximum(np.abs(pts[:, 0]), np.abs(pts[:, 1])) / half)
    return pts[:, 0], pts[:, 1], z


def test_pyramid_reproduced_exactly(rng):
    half, h = 10.0, 8.0
    px, py, z = _pyramid_points(rng, half, h)
    x, y = X0 + 50 + px, Y0 + 50 + py
    grid = aligned_grid(x.min(), y.min(), x.max(), y.max(), 0.5)
    dem, _ = points_to_dem((x, y, z), grid=grid)
    cx, cy = _centres(grid)
    u, v = cx - (X0 + 50), cy - (Y0 + 50)
    truth = h * (1 - np.maximum(np.abs(u), np.abs(v)) / half)
    inside = (np.abs(u) < half) & (np.abs(v) < half)
    assert np.isfinite(dem[inside]).all()
    np.testing.assert_allclose(dem[inside], truth[inside], atol=1e-9, rtol=0)
    assert np.isnan(dem[~inside & ((np.abs(u) > half) | (np.abs(v) > half))]).all()


def test_max_edge_turns_a_hole_into_nodata(rng):
    x = X0 + rng.random(8000) * 40
    y = Y0 + rng.random(8000) * 40
    hole = (x - X0 - 20) ** 2 + (y - Y0 - 20) ** 2 < 6 ** 2  # a 12 m wide "courtyard"
    x, y = x[~hole], y[~hole]
    z = np.full(x.size, 3.0)
    full, grid = points_to_dem((x, y, z))
    gap, _ = points_to_dem((x, y, z), max_edge_m=2.0, grid=grid)
    cx, cy = _centres(grid)
    r = np.hypot(cx - X0 - 20, cy - Y0 - 20)
    assert np.isfinite(full[r < 5]).all()  # without max_edge the hole is bridged
    assert np.isnan(gap[r < 5]).all()
    # away from the hole and the outer hull the surface stays
    ring = (r > 8) & (r < 12)
    assert np.isfinite(gap[ring]).all()
    np.testing.assert_array_equal(gap[ring], 3.0)


def test_tin_keeps_the_highest_duplicate_by_default():
    x = np.array([0, 1, 0, 1, 0.5, 0.5]) + X0
    y = np.array([0, 0, 1, 1, 0.5, 0.5]) + Y0
    z = np.array([0, 0, 0, 0, 2.0, 6.0])
    for how, want in [("max", 6.0), ("min", 2.0), ("mean", 4.0)]:
        tin = build_tin(x, y, z, dedup=how)
        assert tin.vertices.shape == (5, 3)
        grid = Grid(X0 + 0.25, Y0 + 0.75, 0.5, 1, 1)  # one cell centred on (0.5, 0.5)
        assert tin_to_raster(tin, grid)[0, 0] == want


def test_tin_dataclass_and_pyvista_roundtrip(tmp_path, rng):
    x, y, z = X0 + rng.random(50), Y0 + rng.random(50), rng.random(50)
    tin = build_tin(x, y, z, crs="EPSG:28992")
    assert tin.triangles.dtype == np.int32 and tin.vertices.dtype == np.float64
    assert tin.crs.to_epsg() == 28992
    mesh = tin.to_pyvista()
    assert mesh.n_cells == len(tin) and mesh.n_points == 50
    import pyvista as pv
    for ext in (".ply", ".vtk", ".vtp"):
        p = tin.save(tmp_path / f"mesh{ext}")
        back = pv.read(p)
        assert back.n_cells == len(tin)
        np.testing.assert_allclose(np.asarray(back.points), tin.vertices, atol=0.01)
    with pytest.raises(OutputExistsError):
        tin.save(tmp_path / "mesh.ply")
    with pytest.raises(ParameterError):
        tin.save(tmp_path / "mesh.obj")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mesh.ply", "mesh.vtk", "mesh.vtp"]


def test_tin_triangles_are_delaunay(rng):
    # empty-circumcircle property, checked by brute force on a small set
    x, y, z = rng.random(120), rng.random(120), rng.random(120)
    tin = build_tin(x, y, z)
    p = tin.vertices[:, :2]
    for a, b, c in tin.triangles:
        A, B, C = p[a], p[b], p[c]
        d = 2 * (A[0] * (B[1] - C[1]) + B[0] * (C[1] - A[1]) + C[0] * (A[1] - B[1]))
        ux = ((A @ A) * (B[1] - C[1]) + (B @ B) * (C[1] - A[1]) + (C @ C) * (A[1] - B[1])) / d
        uy = ((A @ A) * (C[0] - B[0]) + (B @ B) * (A[0] - C[0]) + (C @ C) * (B[0] - A[0])) / d
        r2 = (A[0] - ux) ** 2 + (A[1] - uy) ** 2
        inside = ((p[:, 0] - ux) ** 2 + (p[:, 1] - uy) ** 2) < r2 * (1 - 1e-9)
        assert not inside.any()
    # the TIN covers the convex hull: triangle areas sum to the hull area
    from scipy.spatial import ConvexHull
    a, b, c = (p[tin.triangles[:, i]] for i in range(3))
    area = 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                        - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])).sum()
    assert area == pytest.approx(ConvexHull(p).volume, rel=1e-12)


@pytest.mark.parametrize("pts, err", [
    (np.column_stack((np.arange(10.0), 2 * np.arange(10.0), np.ones(10))), DegenerateGeometryError),
    (np.array([[0.0, 0, 1], [1, 1, 2], [0, 0, 3]]), DegenerateGeometryError),   # 2 distinct
    (np.array([[5.0, 5, 1]] * 4), DegenerateGeometryError),
    (np.zeros((0, 3)), EmptyInputError),
    (np.array([[0.0, 0, 1], [1, np.nan, 2], [0, 1, 3]]), InputFormatError),
])
def test_bad_point_sets_raise_specific_errors(pts, err):
    with pytest.raises(err):
        build_tin(pts)
    with pytest.raises(err):
        points_to_dem(pts)


def test_parameter_validation():
    pts = np.array([[0.0, 0, 1], [1, 0, 2], [0, 1, 3]])
    for kw in [dict(res_m=0), dict(res_m=-1), dict(res_m=float("nan")), dict(method="idw"),
               dict(dedup="median"), dict(max_edge_m=0), dict(tile_size_m=-5), dict(workers=0)]:
        with pytest.raises(ParameterError):
            points_to_dem(pts, **kw)
    with pytest.raises(ParameterError):
        build_tin(pts, max_edge_m=-1)
    with pytest.raises(DegenerateGeometryError):
        build_tin(pts, max_edge_m=0.5)  # no triangle survives
