"""Grid shadow matching and the hybrid mode (layer 6): the classic alternative to the method.

* :mod:`.match` -- candidate scoring (Wang, Groves & Ziebart 2015), ``shadow_match``,
  ``hybrid_match``.
"""

from gisvis._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "ShadowMatchResult": "match", "HybridResult": "match", "p_los_from_cn0": "match",
    "measurement_arrays": "match", "score_grid": "match", "score_reference": "match",
    "shadow_match": "match", "hybrid_match": "match",
    "ESTIMATORS": "match",
}, submodules=("match",))
