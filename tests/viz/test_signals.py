"""Signal figures: every observation is plotted, split by the classification."""

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import ParameterError
from gisvis.viz.signals import INVISIBLE_COLOR, VISIBLE_COLOR, invisible_satellites, \
    signal_figures


def _obs(n_ep=20):
    rng = np.random.default_rng(1)
    rows = []
    for k, (sv, el, noise) in enumerate((("G1", 60.0, 0.05), ("G2", 40.0, 0.05),
                                         ("E3", 20.0, 0.8))):
        for t in range(n_ep):
            rows.append({"gps_time_ns": 10**18 + t * 10**9, "sv": sv, "el_deg": el + 0.01 * t,
                         "cn0_dbhz": 45 - k * 5 + rng.normal(0, 1 + 4 * (sv == "E3")),
                         "prc_mps": rng.normal(0, noise)})
    return pd.DataFrame(rows)


def test_figures_with_classification():
    obs = _obs()
    chars = pd.DataFrame({"sv": ["G1", "G2", "E3"], "signal_visible": [True, True, False]})
    figs = signal_figures(obs, chars)
    assert set(figs) == {"cn0_elevation", "prc_std", "visible_series", "invisible_series"}
    ax = figs["cn0_elevation"].axes[0]
    counts = {tuple(np.round(c.get_facecolor()[0][:3], 3)): len(c.get_offsets())
              for c in ax.collections}
    from matplotlib.colors import to_rgb
    assert counts[tuple(np.round(to_rgb(VISIBLE_COLOR), 3))] == 40
    assert counts[tuple(np.round(to_rgb(INVISIBLE_COLOR), 3))] == 20
    # bar heights are the sample std of each satellite's Prc
    bars = figs["prc_std"].axes[0].patches
    want = obs.groupby("sv")["prc_mps"].std(ddof=1)
    got = {lab.get_text(): b.get_height() for lab, b in
           zip(figs["prc_std"].axes[0].get_xticklabels(), bars)}
    for sv in want.index:
        assert got[sv] == pytest.approx(want[sv])
    # the invisible figure holds exactly E3 (Prc + C/N0 panels)
    inv = figs["invisible_series"]
    assert [len(a.lines) for a in inv.axes] == [1, 1]
    assert [len(a.lines) for a in figs["visible_series"].axes] == [2, 2]


def test_without_classification_one_series_figure():
    figs = signal_figures(_obs().drop(columns="prc_mps"))
    assert set(figs) == {"cn0_elevation", "series"}  # no Prc: no std figure
    assert len(figs["series"].axes) == 1 and len(figs["series"].axes[0].lines) == 3


def test_invisible_from_combined_table():
    comb = pd.DataFrame({"sv": ["G1", "G2"], "final": ["selected", "excluded"]})
    assert invisible_satellites(comb) == {"G2"}
    assert invisible_satellites(["R7"]) == {"R7"}


def test_missing_columns():
    with pytest.raises(ParameterError, match="lacks"):
        signal_figures(pd.DataFrame({"sv": ["G1"]}))
