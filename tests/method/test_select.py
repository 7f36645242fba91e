"""select: the too-few-satellites fallback, by the rule of its docstring."""

import numpy as np
import pandas as pd

from gisvis.method.select import ensure_enough, selected_satellites


def _table():
    return pd.DataFrame({
        "sv": ["G1", "G2", "G3", "G4", "G5"],
        "category": ["common", "candidate", "candidate", "candidate", "signal-invisible"],
        "sky_class": ["visible", "uncertain", "uncertain", "uncertain", "uncertain"],
        "final": ["selected", "excluded", "excluded", "excluded", "excluded"],
        "final_reason": ["common", "candidate corr 0.1 < 0.4", "candidate: no correlation",
                         "candidate corr 0.2 < 0.4", "signal invisible (Prc+C/N0)"],
        "candidate_corr": [np.nan, 0.1, np.nan, 0.2, np.nan],
        "sky_los_frac": [1.0, 0.9, 0.5, 0.7, 0.95],
        "cn0_mean_dbhz": [40.0, 30.0, 35.0, 30.0, 44.0],
    })


def test_readmits_uncertain_candidates_by_los_fraction_until_enough_and_leaves_the_input():
    t = _table()
    before = t.copy()
    out = ensure_enough(t, pd.DataFrame({"sv": t["sv"]}), min_selected=3)
    pd.testing.assert_frame_equal(t, before)
    # G2 (LOS fraction 0.9), then G4 (0.7); G3 (0.5) is not needed, and G5 is signal-invisible
    assert selected_satellites(out) == ["G1", "G2", "G4"]
    assert out.attrs["fallback"] == "readmit" and out.attrs["readmitted"] == ["G2", "G4"]
    assert out.attrs["n_selected_raw"] == 1 and out.attrs["n_readmissible"] == 3
    assert out.set_index("sv").loc[["G2", "G4", "G3"], "readmit_rank"].tolist() == [1.0, 2.0, 3.0]


def test_no_fallback_when_enough():
    out = ensure_enough(_table(), pd.DataFrame({"sv": []}), min_selected=1)
    assert out.attrs["fallback"] == "none" and selected_satellites(out) == ["G1"]
