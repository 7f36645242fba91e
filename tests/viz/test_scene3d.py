"""3D scene: block contents against the inputs, .vtm round trip, off-screen screenshot."""

import numpy as np
import pandas as pd
import pytest
import pyvista as pv

from gisvis.errors import OutputExistsError, ParameterError
from gisvis.grid import Grid
from gisvis.viz.scene3d import rendering_available, scene3d, sv_unit_vectors
from viz_helpers import make_mask


def _dsm(n=60):
    g = Grid(970.0, 2030.0, 1.0, n, n, "EPSG:5186")
    z = np.full((n, n), 50.0)
    z[5:15, 5:25] = 70.0  # a block north-west of the observer
    return z, g


@pytest.fixture
def sats():
    return pd.DataFrame({"sv": ["G1", "G1", "R2", "E3"], "gps_time_ns": [1, 2, 1, 1],
                         "az_deg": [10.0, 20.0, 200.0, 90.0], "el_deg": [70.0, 75.0, 20.0, 45.0]})


def test_blocks_and_counts(sats):
    mask = make_mask(np.r_[np.full(180, 40.0), np.full(180, 10.0)])
    scene = scene3d(_dsm(), mask, sv_dirs=sats, radius_m=25.0)
    assert list(scene.keys()) == ["surface", "observer", "fan", "rays"]
    surf = scene["surface"]
    # window 1000 +- 25 m on a 1 m grid: 50 x 50 cell centres
    assert surf.n_points == 50 * 50
    assert surf.bounds[0] == pytest.approx(975.5) and surf.bounds[1] == pytest.approx(1024.5)
    assert scene["fan"].n_points == 1 + 360
    rays = scene["rays"]
    assert rays.n_cells == 3 and rays.n_points == 6
    assert list(rays.field_data["sv"]) == ["E3", "G1", "R2"]
    # G1 uses its last epoch (az 20, el 75); LOS from the mask: E3 45>40, G1 75>40, R2 20>10
    np.testing.assert_array_equal(rays.cell_data["el_deg"], [45.0, 75.0, 20.0])
    np.testing.assert_array_equal(rays.cell_data["los"], [1, 1, 1])
    d = rays.points[1::2] - rays.points[0::2]
    np.testing.assert_allclose(d / 25.0, sv_unit_vectors([90, 20, 200], [45, 75, 20]),
                               atol=1e-12)


def test_los_override_and_errors(sats):
    mask = make_mask(np.full(360, 50.0))
    scene = scene3d(_dsm(), mask, sv_dirs=sats, los={"G1": True}, radius_m=20.0)
    np.testing.assert_array_equal(scene["rays"].cell_data["los"], [0, 1, 0])
    with pytest.raises(ParameterError):
        scene3d(_dsm(), mask, sv_dirs=sats, los=[True], radius_m=20.0)
    with pytest.raises(ParameterError):
        scene3d(_dsm(), "not a mask")


def test_vtm_round_trip(tmp_path, sats):
    mask = make_mask(np.full(360, 30.0))
    vtm = tmp_path / "scene.vtm"
    scene = scene3d(_dsm(), mask, sv_dirs=sats, scene_file=vtm, radius_m=20.0)
    back = pv.read(vtm)
    assert list(back.keys()) == ["surface", "observer", "fan", "rays"]
    for name in back.keys():
        assert back[name].n_points == scene[name].n_points
    np.testing.assert_allclose(back["surface"].point_data["z_m"],
                               scene["surface"].point_data["z_m"])
    assert back["surface"].point_data["z_m"].max() == 70.0
    with pytest.raises(OutputExistsError):
        scene3d(_dsm(), mask, scene_file=vtm, radius_m=20.0)
    scene3d(_dsm(), mask, scene_file=vtm, radius_m=20.0, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene", "scene.vtm"]


def test_tin_mesh_surface_used_as_is():
    tin = pv.Plane(center=(1000, 2000, 50), i_size=40, j_size=40)
    scene = scene3d(tin, make_mask(np.full(360, 5.0)))
    assert scene["surface"].n_points == tin.n_points


@pytest.fixture(scope="module")
def gl():
    if not rendering_available():
        pytest.skip("off-screen OpenGL rendering is not available here")


def test_screenshot_is_not_blank(gl, tmp_path, sats):
    mask = make_mask(np.full(360, 30.0))
    png = tmp_path / "scene.png"
    scene3d(_dsm(), mask, sv_dirs=sats, screenshot=png, radius_m=25.0, window_size=(400, 300))
    import matplotlib.image as mpimg
    img = mpimg.imread(png)[..., :3]
    assert img.shape[:2] == (300, 400)
    assert img.std() > 0.05
    # the rays' LOS green shows
    green = np.all(np.abs(img - np.array([0, 158, 115]) / 255) < 0.1, axis=-1)
    assert green.sum() > 20
