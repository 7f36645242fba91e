"""The paper's method, once (layer 5).

* :mod:`.predict` -- sky-mask visibility of each satellite (paper section 2.4).
* :mod:`.classify` -- EA / C/N0 spread / Prc classification, Table 1 combination with the
  candidate correlation (section 2.5).
* :mod:`.uncertainty` -- the uncertainty-aware variant: masks over the initial position's
  error region.
"""

from gisvis._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "predict_visibility": "predict", "write_visibility": "predict",
    "prc_series": "classify", "signal_characteristics": "classify",
    "classify_signals": "classify", "predict_from_skymask": "classify",
    "candidate_correlation": "classify", "combine_with_skymask": "classify",
    "final_table": "classify", "classify_windows": "classify",
    "UncertainSkyMask": "uncertainty", "uncertain_skymask": "uncertainty",
    "predict_with_uncertainty": "uncertainty", "combine_with_uncertainty": "uncertainty",
    "session_gdop": "uncertainty",
}, submodules=("predict", "classify", "uncertainty"))
