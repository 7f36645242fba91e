"""Map figure: hillshade against the analytic plane value, marker pixel positions, saving."""

import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest
from matplotlib.colors import to_rgb

from gisvis.errors import OutputExistsError, ParameterError
from gisvis.grid import Grid
from gisvis.viz.figure import figure_rgba, save_figure
from gisvis.viz.mapfig import STATION_COLOR, hillshade, map_figure


def _scene(n=80, res=1.0):
    g = Grid(1000.0, 2100.0, res, n, n, "EPSG:5186")
    x, y = np.meshgrid(*g.cell_centers())
    z = 50.0 + 5.0 * np.exp(-((x - 1040.0) ** 2 + (y - 2060.0) ** 2) / 200.0)
    return z, g


def test_hillshade_of_a_plane_is_the_lambert_value():
    # plane z = 0.5 x: normal (-0.5, 0, 1)/|.|; light from azimuth 270 (west), altitude 45
    n = 40
    z = np.tile(0.5 * np.arange(n, dtype=float), (n, 1))
    hs = hillshade(z, 1.0, azdeg=270.0, altdeg=45.0)
    normal = np.array([-0.5, 0.0, 1.0]) / np.sqrt(1.25)
    light = np.array([-np.cos(np.radians(45)), 0.0, np.sin(np.radians(45))])
    want = float(normal @ light)
    inner = hs[2:-2, 2:-2]
    assert np.allclose(inner, want, atol=1e-6)


def test_hillshade_keeps_nodata():
    z = np.ones((10, 10))
    z[3, 4] = np.nan
    hs = hillshade(z, 1.0)
    assert np.isnan(hs[3, 4]) and np.isfinite(hs).sum() == 99


def test_map_shows_relief_and_station_at_its_pixel():
    z, g = _scene()
    fig = map_figure((z, g), stations=[("ST", 1030.0, 2050.0)], legend=False)
    ax = fig.axes[0]
    shade = np.asarray(ax.images[0].get_array(), dtype=float)
    assert np.nanstd(shade) > 0.02  # the hill shows
    img = figure_rgba(fig)[..., :3].astype(float)
    h = img.shape[0]
    px, py = ax.transData.transform((1030.0, 2050.0))
    patch = img[int(h - py) - 1:int(h - py) + 2, int(px) - 1:int(px) + 2].reshape(-1, 3)
    want = np.array(to_rgb(STATION_COLOR)) * 255
    assert np.min(np.abs(patch - want).max(axis=1)) < 25
    # north arrow and scale bar present
    texts = [t.get_text() for t in ax.texts]
    assert "N" in texts and any(t.endswith(" m") for t in texts)


def test_fixes_means_truth_error_vectors():
    z, g = _scene()
    fixes = {"wls_all": pd.DataFrame({"x_m": [1020.0, 1022.0], "y_m": [2040.0, 2042.0]}),
             "selected": pd.DataFrame({"x_m": [1030.0, 1031.0], "y_m": [2050.0, 2051.0]})}
    fig = map_figure((z, g), fixes=fixes, truth=(1030.5, 2050.5))
    ax = fig.axes[0]
    arrows = [a for a in ax.texts if getattr(a, "arrow_patch", None) is not None
              and a.get_text() == ""]
    assert len(arrows) == 2  # one error vector per solution
    starts = sorted(tuple(np.round(a.xyann, 3)) for a in arrows)
    ends = sorted(tuple(np.round(a.xy, 3)) for a in arrows)
    assert starts == [(1030.5, 2050.5)] * 2
    assert ends == [(1021.0, 2041.0), (1030.5, 2050.5)]  # means of the fixes
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert {"wls_all fixes", "selected mean", "truth"} <= set(labels)


def test_score_surface_overlay():
    z, g = _scene()
    score = (np.linspace(0, 1, g.width * g.height).reshape(g.height, g.width), g)
    fig = map_figure((z, g), score=score)
    assert len(fig.axes[0].images) == 3 and len(fig.axes) == 2  # + colour bar


def test_bad_inputs():
    z, g = _scene()
    with pytest.raises(ParameterError):
        map_figure((z[:10], g))
    with pytest.raises(ParameterError):
        map_figure((z, g), fixes={"a": pd.DataFrame({"q": [1]})})


def test_save_figure_png_svg(tmp_path):
    z, g = _scene(20)
    fig = map_figure((z, g))
    png, svg = save_figure(fig, tmp_path / "map")
    import matplotlib.image as mpimg
    im = mpimg.imread(png)
    assert im.ndim == 3 and im.shape[0] > 100 and im[..., :3].std() > 0.01
    root = ET.parse(svg).getroot()
    assert root.tag.endswith("svg")
    with pytest.raises(OutputExistsError):
        save_figure(fig, tmp_path / "map")
    assert len(list(tmp_path.iterdir())) == 2  # no partial files left
