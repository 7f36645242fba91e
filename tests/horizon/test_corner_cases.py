"""Exact ray mode where rays meet cell corners: analytic values and the brute force.

Geometry (``gisvis.horizon.sweep``): cells are closed flat-topped boxes; a ray
through a cell corner also touches the two side cells at the corner point,
*also where the ray leaves the DSM through that corner* (the DSM's edge is
no range limit for its own cells); the range is half-open, so a cell touched
only at (within 1e-8 cells of) ``max_distance_m`` does not count.

The regression: on the campus sample, station OF1 stands on a cell corner
and its 135-degree ray leaves the DSM through a corner of the bottom edge.
The kernels stopped at the edge and missed the in-grid side cell touched at
that corner (-0.8139 deg instead of -0.8078 deg); the brute force counted it
only by a rounding accident (its slab entry ``t_in`` came out below
``t_leave``).  Both now follow the rule above.
"""

import math

import numpy as np
import pytest

from gisvis.grid import Grid, to_crs
from gisvis.horizon import HorizonEngine, compute_horizon, compute_horizons, horizon_arrays
from gisvis.horizon import horizon_grid
from gisvis.horizon import _reference as R

CRS = to_crs("EPSG:28992")
SQ2 = math.sqrt(2.0)


def _deg(t):
    return math.degrees(math.atan(t))


def _all_paths(dsm, g, x, y, z0, step, dist):
    """el/dist/z/edge of one observer from every ray-mode path, stacked."""
    out = []
    m = compute_horizon((dsm, g), x, y, z=z0, step_deg=step, max_distance_m=dist)
    out.append((m.el_deg, m.dist_m, m.z_m, m.edge))
    e = HorizonEngine((dsm, g)).horizon(x, y, z=z0, step_deg=step, max_distance_m=dist)
    out.append((e.el_deg, e.dist_m, e.z_m, e.edge))
    for fast in (True, False):
        # 40 copies: the parallel batch kernel, not the single-station path.
        a = horizon_arrays((dsm, g), [x] * 40, [y] * 40, zs=[z0] * 40, step_deg=step,
                           max_distance_m=dist, _fast=fast)
        for k in (0, 39):
            out.append((a["el_deg"][k], a["dist_m"][k], a["z_m"][k], a["edge"][k]))
    b = compute_horizons((dsm, g), [x, x], [y, y], zs=[z0, z0], step_deg=step,
                         max_distance_m=dist)
    out.append((b[1].el_deg, b[1].dist_m, b[1].z_m, b[1].edge))
    return m.az_deg, out


def _check_paths(dsm, g, x, y, z0, step, dist):
    """Every path equals the brute force; returns (az_deg, el_deg) of the latter."""
    az, outs = _all_paths(dsm, g, x, y, z0, step, dist)
    ref = R.ray_mask(dsm, g, x, y, z0, az, dist)
    for el, d, z, edge in outs:
        np.testing.assert_allclose(el, ref["el_deg"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(d, ref["dist_m"], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(z, ref["z_m"])
        np.testing.assert_array_equal(edge, ref["edge"])
    return az, ref


# --------------------------------------------------------------------------
# Minimal synthetic cases, values by hand
# --------------------------------------------------------------------------

@pytest.mark.parametrize("res", [1.0, 0.5, 0.3])
@pytest.mark.parametrize("k", [3, 4, 12])
@pytest.mark.parametrize("z0, h_side", [(10.0, 2.0), (1.0, 5.0)])
def test_exit_through_corner_touches_side_cell(res, k, z0, h_side):
    # (k + 2) x (k + 6) cells; observer on the corner (u, v) = (2, 2).  The
    # 135-degree ray runs through the corners (3, 3), (4, 4), ... and leaves
    # the DSM through the corner (2 + k, 2 + k) of its bottom edge; the
    # in-grid side cell of that corner, (row k + 1, col k + 2), is touched only
    # at the corner point, k sqrt(2) cells away.  (Whether the old kernel
    # caught it depended on rounding: it missed k = 12 at every cell size,
    # k = 3 at 0.3 m.)
    n = k + 2
    dsm = np.zeros((n, k + 6))
    dsm[n - 1, 2 + k] = h_side
    g = Grid(0.0, n * res, res, k + 6, n, CRS)
    x, y = 2 * res, (n - 2) * res
    az, ref = _check_paths(dsm, g, x, y, z0, 45.0, 100.0)
    d = k * SQ2 * res
    # Below the eye (z0 = 10): the corner point is the farthest point of the
    # ray, so the side cell (h = 2) beats the ground (h = 0) there.  Above the
    # eye (z0 = 1, h = 5): it is the only cell above the eye.
    expect = _deg((h_side - z0) / d)
    i = list(az).index(135.0)
    assert ref["el_deg"][i] == pytest.approx(expect, abs=1e-9)
    assert ref["dist_m"][i] == pytest.approx(d, abs=1e-9)
    assert ref["z_m"][i] == h_side and ref["edge"][i]


def test_exit_through_the_grid_corner():
    # 5 x 5 cells, observer on corner (2, 2): the 135-degree ray leaves through
    # the grid's own corner (5, 5); both side cells lie outside, so only the
    # cells crossed (and the interior corners' side cells) count.
    res = 0.5
    dsm = np.zeros((5, 5))
    dsm[4, 4] = 3.0  # last cell crossed: its far corner is the exit
    dsm[3, 4] = 1.0  # side cell of the interior corner (4, 4), at 2 sqrt 2 cells
    g = Grid(100.0, 200.0, res, 5, 5, CRS)
    x, y = 100.0 + 2 * res, 200.0 - 2 * res
    az, ref = _check_paths(dsm, g, x, y, 10.0, 45.0, 50.0)
    k = list(az).index(135.0)
    assert ref["el_deg"][k] == pytest.approx(_deg((3.0 - 10.0) / (3 * SQ2 * res)), abs=1e-9)
    # Raise the interior side cell above the eye: it wins at its corner.
    dsm[3, 4] = 12.0
    az, ref = _check_paths(dsm, g, x, y, 10.0, 45.0, 50.0)
    assert ref["el_deg"][k] == pytest.approx(_deg(2.0 / (2 * SQ2 * res)), abs=1e-9)


@pytest.mark.parametrize("rel", [-1e-13, 0.0, 1e-13])
def test_range_ending_exactly_on_a_corner(rel):
    # Observer on corner (u, v) = (2, 3) of a 12 x 12 grid, ray at 135 degrees,
    # max_distance_m = 3 sqrt(2) cells: the range ends on the corner (5, 6).
    # The cells touched only there (side cells (5, 5), (6, 4) and the next
    # diagonal cell (6, 5)) are out (half-open range), however the
    # distance rounds; just past the corner they are in.
    res = 0.5
    dsm = np.zeros((12, 12))
    for r, c in ((5, 5), (6, 4), (6, 5)):
        dsm[r, c] = 20.0
    g = Grid(0.0, 6.0, res, 12, 12, CRS)
    x, y, z0 = 2 * res, 6.0 - 3 * res, 1.5
    d = 3 * SQ2 * res
    az, ref = _check_paths(dsm, g, x, y, z0, 45.0, d * (1 + rel))
    k = list(az).index(135.0)
    # The last cell crossed, (5, 4), at ground level: farthest point d.
    assert ref["el_deg"][k] == pytest.approx(_deg(-z0 / d), abs=1e-9)
    assert ref["z_m"][k] == 0.0
    az, ref = _check_paths(dsm, g, x, y, z0, 45.0, d + 1e-6)
    assert ref["el_deg"][k] == pytest.approx(_deg((20.0 - z0) / d), abs=1e-9)
    assert ref["z_m"][k] == 20.0


def test_corner_observer_on_random_dsm_equals_bruteforce():
    # Observers on cell corners of a small random DSM, 45-degree steps: every
    # diagonal ray passes through corners and leaves through a corner.
    rng = np.random.default_rng(3)
    res = 0.5
    dsm = rng.uniform(0, 2, (9, 13)) - 0.4 * np.arange(13)[None, :]  # falls eastwards
    g = Grid(500.0, 800.0, res, 13, 9, CRS)
    for cu, cv in ((3, 4), (1, 1), (6, 2), (11, 7)):
        x, y = 500.0 + cu * res, 800.0 - cv * res
        for dist in (40.0, 2 * SQ2 * res, 1.5 * SQ2 * res):
            _check_paths(dsm, g, x, y, 2.0, 45.0, dist)


# --------------------------------------------------------------------------
# The campus sample (OF1 at 135 degrees), kernels against the brute force
# --------------------------------------------------------------------------

def test_campus_of1_diagonal_exit_corner():
    sample = pytest.importorskip("gisvis.sample")
    from gisvis.io.raster import read_raster
    from gisvis.horizon import observer_z

    from gisvis.errors import InputFormatError

    try:
        path = sample.sample_paths()["dsm"]
    except InputFormatError:
        pytest.skip("sample scene not built")
    dsm, g = read_raster(path)
    st = {s["station_id"]: s for s in sample.campus_stations()}["OF1"]
    x, y = st["x_m"], st["y_m"]
    z0 = float(np.ravel(observer_z(dsm, g, x, y))[0]) + st["height_m"]
    az, outs = _all_paths(dsm, g, x, y, z0, 45.0, 300.0)
    k = list(az).index(135.0)
    ref = R.ray_horizon(dsm, g, x, y, z0, 135.0, 300.0)
    # OF1 is on a cell corner; the ray leaves through the corner (col 270,
    # bottom edge): the side cell (599, 270) is the obstruction.
    v, u = g.rowcol(x, y)
    assert (u, v) == (140.0, 470.0)
    d = 130 * SQ2 * g.res
    assert ref["z_m"] == dsm[599, 270] and ref["dist_m"] == pytest.approx(d, abs=1e-9)
    assert ref["el_deg"] == pytest.approx(_deg((dsm[599, 270] - z0) / d), abs=1e-9)
    assert ref["el_deg"] == pytest.approx(-0.8078, abs=1e-4)
    for el, dd, z, edge in outs:
        assert el[k] == pytest.approx(ref["el_deg"], abs=1e-9)
        assert z[k] == ref["z_m"] and edge[k]


# --------------------------------------------------------------------------
# Candidate grids: nodes at cell centres, whose diagonal rays pass exactly
# through corners and leave the DSM through corners
# --------------------------------------------------------------------------

def _falling_dsm(seed=1, n=24, res=0.5):
    rng = np.random.default_rng(seed)
    r, c = np.mgrid[0:n, 0:n]
    dsm = 6.0 - 0.3 * np.hypot(r - n / 2, c - n / 2) + rng.uniform(0, 0.5, (n, n))
    return dsm, Grid(1000.0, 2000.0 + n * res, res, n, n, CRS)


@pytest.mark.parametrize("dist", [30.0, 3.5 * SQ2 * 0.5])  # past the edge / on a corner
def test_grid_nodes_per_node_equal_bruteforce(dist):
    dsm, g = _falling_dsm()
    hg = horizon_grid((dsm, g), 1006.1, 2005.9, half_width_m=4, spacing_m=1.0,
                      step_deg=45.0, max_distance_m=dist)
    xx, yy = np.meshgrid(hg.xs, hg.ys)
    per = horizon_arrays((dsm, g), xx.ravel(), yy.ravel(), step_deg=45.0, max_distance_m=dist,
                         errors="mask")
    z = per["observer"][:, 2]
    for i in range(xx.size):
        ref = R.ray_mask(dsm, g, xx.ravel()[i], yy.ravel()[i], z[i], per["az_deg"], dist)
        np.testing.assert_allclose(per["el_deg"][i], ref["el_deg"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(per["dist_m"][i], ref["dist_m"], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(per["edge"][i], ref["edge"])


@pytest.mark.parametrize("dist", [30.0, 3.5 * SQ2 * 0.5])
@pytest.mark.parametrize("fast", [True, False])
def test_grid_equals_per_node_at_corners(dist, fast):
    dsm, g = _falling_dsm()
    hg = horizon_grid((dsm, g), 1006.1, 2005.9, half_width_m=4, spacing_m=1.0,
                      step_deg=45.0, max_distance_m=dist, _fast=fast)
    xx, yy = np.meshgrid(hg.xs, hg.ys)
    per = horizon_arrays((dsm, g), xx.ravel(), yy.ravel(), step_deg=45.0, max_distance_m=dist,
                         errors="mask")
    n_az = per["az_deg"].size
    np.testing.assert_allclose(hg.el_deg.reshape(-1, n_az), per["el_deg"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(hg.dist_m.reshape(-1, n_az), per["dist_m"], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(hg.edge.reshape(-1, n_az), per["edge"])


# --------------------------------------------------------------------------
# The 45-degree pyramid seen from its base, at the diagonal azimuths
# --------------------------------------------------------------------------

W_PYR, MARGIN, EYE = 20.0, 4.0, 1.5


def _pyramid(res):
    """A 45-degree square pyramid (half-width W, apex W) as flat-topped cells,
    with MARGIN m of flat ground around it; apex on a cell corner at (0, 0)."""
    half = W_PYR + MARGIN
    n = int(round(2 * half / res))
    xc = (np.arange(n) + 0.5) * res - half
    X, Y = np.meshgrid(xc, -xc)
    P = np.maximum(W_PYR - np.maximum(abs(X), abs(Y)), 0.0)
    return P, Grid(-half, half, res, n, n, CRS)


@pytest.mark.parametrize("s_m", [0.0, 2.0 * SQ2])  # at the base corner / 2 sqrt 2 m beyond it
def test_pyramid_from_base_diagonal_convergence(s_m):
    # Observer on the ground (eye EYE m up) on a diagonal, s_m beyond the
    # base corner, looking at the apex: D = s + W sqrt 2 away horizontally.
    # Continuous surface: along the diagonal edge the height rises with slope
    # 1/sqrt 2, the angle to an edge point q along it, atan((q/sqrt2 - EYE) /
    # (s + q)), grows with q, so the horizon is the apex's: atan(h_eff / D),
    # h_eff = W - EYE (-> atan(1/sqrt 2) = 35.26 deg for W >> EYE, s = 0).
    #
    # Flat-topped cells of size r (apex on a corner): the ray enters the ring
    # of cells at max-norm (k + 1/2) r, top W - (k + 1/2) r, at D - (k+1) r sqrt2
    # (the side cells at those corners have the same top), so
    #     tan_k = (W - (k + 1/2) r - EYE) / (D - (k + 1) r sqrt 2),
    # which falls with k when r < 2 EYE + sqrt2 s: the exact discrete value is
    # the top ring's, k = 0.  Its error against the limit is exactly
    #     dtan = r (sqrt2 h_eff - D / 2) / (D (D - r sqrt 2)),
    # and |d el| <= |dtan| (atan is 1-Lipschitz): linear in r.
    h_eff = W_PYR - EYE
    D = s_m + W_PYR * SQ2
    limit = _deg(h_eff / D)
    a = s_m / SQ2  # offset beyond the base corner along each axis
    looks = {45.0: (-1, -1), 135.0: (-1, 1), 225.0: (1, 1), 315.0: (1, -1)}  # az: corner signs
    errs = []
    for res in (1.0, 0.5, 0.25, 0.125):
        P, g = _pyramid(res)
        exact = _deg((h_eff - res / 2) / (D - res * SQ2))
        bound = math.degrees(res * abs(SQ2 * h_eff - D / 2) / (D * (D - res * SQ2)))
        xs = [sx * (W_PYR + a) for sx, sy in looks.values()]
        ys = [sy * (W_PYR + a) for sx, sy in looks.values()]
        out = horizon_arrays((P, g), xs, ys, zs=[EYE] * 4, step_deg=45.0, max_distance_m=60.0)
        eng = HorizonEngine((P, g))
        for i, az in enumerate(looks):
            k = list(out["az_deg"]).index(az)
            el = out["el_deg"][i, k]
            assert el == pytest.approx(exact, abs=1e-9)  # exact for flat-topped cells
            assert abs(el - limit) <= bound * (1 + 1e-9)
            one = eng.horizon(xs[i], ys[i], z=EYE, step_deg=45.0, max_distance_m=60.0)
            assert one.el_deg[k] == pytest.approx(exact, abs=1e-9)
            if res >= 0.5:
                ref = R.ray_horizon(P, g, xs[i], ys[i], EYE, az, 60.0)
                assert ref["el_deg"] == pytest.approx(el, abs=1e-9)
        errs.append(abs(out["el_deg"][0, 1] - limit))
    errs = np.array(errs)
    assert np.all(errs[1:] < errs[:-1])  # shrinking...
    np.testing.assert_allclose(errs[:-1] / errs[1:], 2.0, rtol=0.1)  # ...linearly in r
    assert errs[-1] < 0.08  # degrees at 0.125 m


def _nearest_cell_sampling(dsm, g, x, y, z0, az_deg, dist, step):
    """GRASS r.horizon-style horizon: the ray sampled every ``step`` m, each
    sample taking the height of the cell it falls in (plain numpy)."""
    th = math.radians(az_deg)
    t = np.arange(1, int(dist / step) + 1) * step
    cols = np.floor((x + t * math.sin(th) - g.x0) / g.res).astype(int)
    rows = np.floor((g.y_top - (y + t * math.cos(th))) / g.res).astype(int)
    ok = (rows >= 0) & (rows < g.height) & (cols >= 0) & (cols < g.width)
    tan = (dsm[rows[ok], cols[ok]] - z0) / t[ok]
    return np.degrees(np.arctan(tan))


def _apex_pyramid(W, res):
    n = int(round(2 * W / res))
    xc = (np.arange(n) + 0.5) * res - W
    X, Y = np.meshgrid(xc, -xc)
    return W - np.maximum(abs(X), abs(Y)), Grid(-W, W, res, n, n, CRS)


def test_pyramid_nearest_cell_sampling_contrasted():
    # Nearest-cell sampling (one sample per cell width, r.horizon style) sees
    # a subset of the points the exact traversal sees, so it can only be
    # lower; and it is scale-invariant near a corner-on apex, so its
    # artefacts do not shrink with r.
    #
    # (a) From the apex, eye exactly at apex height: the samples along the
    # diagonal fall in the rings floor(j / sqrt 2), angle
    # -atan((floor(j / sqrt 2) + 1/2) / j): -26.57, -36.87, -39.81 (j = 3:
    # the ~39.76-degree artefact GRASS r.horizon reports instead of the
    # 35.26-degree edge slope), ... at every cell size.
    W = 10.0
    true = _deg(1 / SQ2)
    for res in (0.5, 0.25, 0.125):
        P, g = _apex_pyramid(W, res)
        samp = _nearest_cell_sampling(P, g, 1e-7, 1e-7, W, 45.0, 8.0, res)
        j = np.arange(1, 4)
        np.testing.assert_allclose(samp[:3], -np.degrees(np.arctan(
            (np.floor(j / SQ2) + 0.5) / j)), atol=1e-5)
        assert samp[2] == pytest.approx(-39.81, abs=0.01) and abs(-samp[2] - true) > 4.5
    # (b) Eye 0.5 m above the apex: the exact traversal converges linearly to
    # -atan((1 + eps / W) / sqrt 2) (the existing apex test's limit); the
    # sampler never exceeds it.
    eps = 0.5
    limit = -_deg((1 + eps / W) / SQ2)
    errs = []
    for res in (0.5, 0.25, 0.125):
        P, g = _apex_pyramid(W, res)
        m = compute_horizon((P, g), 1e-7, 1e-7, z=W + eps, step_deg=45.0, max_distance_m=20.0)
        diag = m.el_deg[m.az_deg % 90 == 45]
        errs.append(np.abs(diag - limit).max())
        assert errs[-1] <= 1.5 * res  # degrees; flat tops overshoot by < r/2
        for k, az in enumerate(m.az_deg):
            samp = _nearest_cell_sampling(P, g, 1e-7, 1e-7, W + eps, az, 20.0, res)
            assert samp.max() <= m.el_deg[k] + 1e-9
    np.testing.assert_allclose(np.array(errs[:-1]) / errs[1:], 2.0, rtol=0.1)


def test_pyramid_base_sampling_never_above_exact():
    # The base setup of the convergence test: sampling is a lower bound too.
    for res in (1.0, 0.5, 0.25):
        P, g = _pyramid(res)
        x = y = -W_PYR
        m = compute_horizon((P, g), x, y, z=EYE, step_deg=45.0, max_distance_m=60.0)
        for k, az in enumerate(m.az_deg):
            samp = _nearest_cell_sampling(P, g, x, y, EYE, az, 60.0, res)
            assert samp.max() <= m.el_deg[k] + 1e-9
