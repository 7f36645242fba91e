"""Ray casting vs a brute-force numpy reference; image-method reflections vs the analytic formula."""

import numpy as np
import pytest

from gisvis.grid import Grid
from gisvis.horizon.sweep import load_dsm, observer_z
from gisvis.simulate import propagation as P


def brute_blocked(dsm, grid, x, y, z, el_deg, azg_deg, step=0.01, margin_m=0.0):
    """Dense sampling along the ray: any sampled cell top above the ray (minus a margin)."""
    el, az = np.radians(el_deg), np.radians(azg_deg)
    s_max = np.hypot(grid.width, grid.height) * grid.res
    s = np.arange(0.0, s_max, step)
    px, py = x + s * np.sin(az), y + s * np.cos(az)
    col = np.floor((px - grid.x0) / grid.res).astype(int)
    row = np.floor((grid.y_top - py) / grid.res).astype(int)
    inside = (row >= 0) & (row < grid.height) & (col >= 0) & (col < grid.width)
    own = (row == row[0]) & (col == col[0])
    keep = inside & ~own
    top = dsm[row[keep], col[keep]]
    ray = z + s[keep] * np.tan(el) - margin_m * np.tan(el)
    return bool(np.any(np.nan_to_num(top, nan=-1e9) > ray))


@pytest.fixture(scope="module")
def campus(sample_dir):
    return load_dsm(sample_dir / "campus_dsm.tif")


@pytest.mark.parametrize("sid", ["HR1", "TB1", "LR1"])
def test_los_matches_brute_force(campus, sid):
    from gisvis.sample import campus_stations

    arr, grid = campus
    st = {s["station_id"]: s for s in campus_stations()}[sid]
    x, y = st["x_m"], st["y_m"]
    z = float(observer_z(arr, grid, x, y)[0]) + 1.5
    rng = np.random.default_rng(1)
    el = rng.uniform(3, 85, 150)
    az = rng.uniform(0, 360, 150)
    out = P.trace_paths(arr, grid, np.full(150, x), np.full(150, y), np.full(150, z), el, az, reflections=False)
    n_vis = 0
    for k in range(150):
        if out["los"][k]:
            n_vis += 1
            assert not brute_blocked(arr, grid, x, y, z, el[k], az[k])
        else:  # blocked: a cell within one diagonal of the sample rises above the ray
            assert brute_blocked(arr, grid, x, y, z, el[k], az[k], margin_m=0.75)
    assert 0 < n_vis < 150


def _wall_scene(wall_height=100.0):
    res = 0.5
    grid = Grid(0.0, 100.0, res, 200, 200, "EPSG:5186")
    dsm = np.zeros((200, 200))
    dsm[:, 100:] = wall_height  # wall face on x = 50 m, facing west (normal azimuth 270)
    return dsm, grid


@pytest.mark.parametrize("el_deg,daz_deg", [(10, 0), (30, 20), (45, -35), (60, 60), (20, -60)])
def test_single_wall_extra_delay_is_analytic(el_deg, daz_deg):
    dsm, grid = _wall_scene()
    d = 10.0
    x, y, z = 50.0 - d, 50.0, 1.5
    az = 270.0 + daz_deg
    out = P.trace_paths(dsm, grid, [x], [y], [z], [el_deg], [az], reflections=True)
    expect = 2 * d * np.cos(np.radians(el_deg)) * np.cos(np.radians(daz_deg))
    assert out["los"][0]
    assert out["extra_m"][0] == pytest.approx(expect, abs=1e-3)
    # reflection point: on the wall, along the mirrored ray
    s = d / (np.cos(np.radians(el_deg)) * np.cos(np.radians(daz_deg)))
    assert out["refl_x"][0] == pytest.approx(50.0, abs=1e-9)
    assert out["refl_y"][0] == pytest.approx(y + s * np.cos(np.radians(el_deg)) * np.cos(np.radians(az)), abs=1e-6)
    assert out["refl_z"][0] == pytest.approx(z + s * np.sin(np.radians(el_deg)), abs=1e-6)


def test_no_reflection_from_behind_or_above_the_wall():
    dsm, grid = _wall_scene(wall_height=5.0)
    x, y, z = 40.0, 50.0, 1.5
    out = P.trace_paths(dsm, grid, [x, x, x], [y, y, y], [z, z, z], [15.0, 70.0, 15.0], [90.0, 270.0, 270.0])
    assert not out["los"][0] and np.isnan(out["extra_m"][0])  # satellite behind the wall: blocked, no path
    assert np.isnan(out["extra_m"][1])  # the mirrored ray passes above the 5 m wall top
    # el 15: hits the wall at 4.27 m, below its top
    assert out["extra_m"][2] == pytest.approx(2 * 10 * np.cos(np.radians(15)), abs=1e-3)
