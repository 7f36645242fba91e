"""Sky plot: shaded area against the analytic polar-disc fraction, track colours, classes."""

import numpy as np
import pandas as pd
import pytest
from matplotlib.colors import to_rgb

from gisvis.errors import ParameterError
from gisvis.viz.figure import CLASS_COLORS, figure_rgba, new_figure
from gisvis.viz.skyplot import MASK_ALPHA, MASK_COLOR, final_classes, skyplot

from viz_helpers import make_mask

SHADE = MASK_ALPHA * np.array(to_rgb(MASK_COLOR)) * 255 + (1 - MASK_ALPHA) * 255


def _disc_pixels(fig):
    """Rendered pixels (H, W, 3) and the mask of pixels inside the polar disc."""
    ax = fig.axes[0]
    img = figure_rgba(fig)[..., :3].astype(float)
    h, w = img.shape[:2]
    cx, cy = ax.transData.transform((0.0, 0.0))
    ex, ey = ax.transData.transform((0.0, 90.0))
    r = np.hypot(ex - cx, ey - cy)
    yy, xx = np.mgrid[0:h, 0:w]
    d = np.hypot(xx + 0.5 - cx, (h - (yy + 0.5)) - cy)
    return img, d < r - 1.5, (cx, cy, r)


def _shaded_fraction(fig):
    img, disc, _ = _disc_pixels(fig)
    shaded = np.all(np.abs(img - SHADE) < 12, axis=-1)
    return (shaded & disc).sum() / disc.sum()


def test_uniform_mask_covers_annulus(uniform_mask):
    # el = 30 deg everywhere: obstructed annulus r in [60, 90] of the r <= 90 disc
    fig = skyplot(uniform_mask, legend=False, title="")
    assert _shaded_fraction(fig) == pytest.approx(1 - (60 / 90) ** 2, abs=0.03)


def test_half_mask_fraction():
    # 60 deg on the east half (az in [0, 180)), open to the west: half of the r in [30, 90] annulus
    el = np.where(np.arange(720) * 0.5 < 180, 60.0, 0.0)
    fig = skyplot(make_mask(el), legend=False, title="")
    assert _shaded_fraction(fig) == pytest.approx(0.5 * (1 - (30 / 90) ** 2), abs=0.03)
    # and the shade is on the east side: north up, azimuth clockwise
    img, disc, (cx, cy, r) = _disc_pixels(fig)
    h = img.shape[0]
    s, c = np.sin(np.radians(70.0)), np.cos(np.radians(70.0))  # off the grid spokes
    east = img[int(h - (cy + 0.8 * r * c)), int(cx + 0.8 * r * s)]
    west = img[int(h - (cy + 0.8 * r * c)), int(cx - 0.8 * r * s)]
    assert np.all(np.abs(east - SHADE) < 12)
    assert not np.all(np.abs(west - SHADE) < 12)


def test_open_sky_has_no_shade():
    fig = skyplot(make_mask(np.zeros(360)), legend=False, title="")
    assert _shaded_fraction(fig) < 0.005


def test_track_drawn_at_polar_position_in_class_colour(uniform_mask):
    tracks = pd.DataFrame({"sv": ["G10"] * 3 + ["R7"] * 3,
                           "gps_time_ns": [1, 2, 3] * 2,
                           "az_deg": [80.0, 85.0, 90.0, 260.0, 265.0, 270.0],
                           "el_deg": [50.0, 50.0, 50.0, 10.0, 10.0, 10.0]})
    classes = {"G10": "selected", "R7": "candidate rejected"}
    fig = skyplot(uniform_mask, tracks, classes=classes, legend=False, title="",
                  label_tracks=False)
    img, _, (cx, cy, r) = _disc_pixels(fig)
    h = img.shape[0]
    for az, el, cls in ((90.0, 50.0, "selected"), (270.0, 10.0, "candidate rejected")):
        # last epoch's marker: az 90 is due east (right), 270 due west (left)
        rr = r * (90 - el) / 90
        px = cx + rr * np.sin(np.radians(az))
        py = cy + rr * np.cos(np.radians(az))
        patch = img[int(h - py) - 1:int(h - py) + 2, int(px) - 1:int(px) + 2].reshape(-1, 3)
        want = np.array(to_rgb(CLASS_COLORS[cls])) * 255
        assert np.min(np.abs(patch - want).max(axis=1)) < 30, cls


def test_final_classes_from_combined_table():
    combined = pd.DataFrame({
        "sv": ["G1", "G2", "G3", "G4", "G5"],
        "category": ["common", "candidate", "candidate", "signal-invisible", "signal-invisible"],
        "final": ["selected", "selected", "excluded", "excluded", "excluded"],
        "sky_visible": [True, False, False, True, False]})
    assert final_classes(combined) == {"G1": "selected", "G2": "candidate accepted",
                                       "G3": "candidate rejected", "G4": "excluded by signal",
                                       "G5": "below the mask"}


def test_final_classes_from_real_combination():
    from gisvis.method.combine import combine_with_skymask

    classes = pd.DataFrame({"sv": ["G1", "G2", "G3"], "signal_visible": [True, True, False],
                            "signal_reason": ["", "", "EA"]})
    comb = combine_with_skymask(classes, ["G1"], candidate_corr={"G2": 0.9})
    assert final_classes(comb) == {"G1": "selected", "G2": "candidate accepted",
                                   "G3": "below the mask"}


def test_tracks_without_classes_use_the_mask(uniform_mask):
    tracks = pd.DataFrame({"sv": ["G1", "G2"], "az_deg": [0.0, 180.0], "el_deg": [70.0, 5.0]})
    fig = skyplot(uniform_mask, tracks)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "visible" in labels and "below the mask" in labels


def test_bad_inputs(uniform_mask):
    fig, ax = new_figure()
    with pytest.raises(ParameterError, match="polar"):
        skyplot(uniform_mask, ax=ax)
    with pytest.raises(ParameterError, match="lack"):
        skyplot(uniform_mask, pd.DataFrame({"sv": ["G1"]}))
    with pytest.raises(ParameterError, match="unknown satellite class"):
        final_classes({"G1": "maybe"})


def test_bands_are_hatched_between_curves(uniform_mask):
    class Bands:
        inner = make_mask(np.full(360, 20.0))
        outer = make_mask(np.full(360, 40.0))
    fig = skyplot(uniform_mask, bands=Bands(), legend=True)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["obstructed sky", "mask uncertainty"]
