"""The paper's method, once (layer 5).

* :mod:`.predict` -- sky-mask visibility of each satellite (paper section 2.4).
* :mod:`.classify` -- signal characteristics (EA, C/N0 spread, Prc) and the
  signal classification (sections 2.2.2, 2.2.3, 2.5.4).
* :mod:`.combine` -- Table 1: sky mask x signal classification, with the
  candidate correlation (sections 2.5, 3.2).
* :mod:`.uncertainty` -- the uncertainty-aware variant: masks over the initial
  position's error region.
* :mod:`.select` -- which satellites the second WLS uses (and the fallback when
  too few remain), and that WLS with the inter-system biases held.
* :mod:`.run` -- :func:`run_method`, the one function that chains the steps over a
  session's observations (``gisvis position``, the hybrid shadow matcher and
  ``benchmarks/bench_methods.py`` all call it).
"""

from gisvis._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "predict_visibility": "predict", "write_visibility": "predict",
    "predict_from_skymask": "predict",
    "prc_series": "classify", "signal_characteristics": "classify",
    "classify_signals": "classify", "classify_windows": "classify",
    "candidate_correlation": "combine", "combine_with_skymask": "combine",
    "final_table": "combine",
    "UncertainSkyMask": "uncertainty", "uncertain_skymask": "uncertainty",
    "predict_with_uncertainty": "uncertainty", "combine_with_uncertainty": "uncertainty",
    "selected_satellites": "select", "ensure_enough": "select", "session_gdop": "select",
    "solve_selected": "select",
    "run_method": "run", "MethodResult": "run", "check_options": "run",
}, submodules=("predict", "classify", "combine", "uncertainty", "select", "run"))
