"""The paper's method in one function: :func:`run_method` (layer 5, the method).

One static session's observation table in, the two solutions out, in the order of
the paper (sections 2.4, 2.5 and 3.2, Table 1; Tables 17-22 are its results):

1. **All-satellite WLS** (the paper's "WLS"): :func:`gisvis.gnss.wls.solve_wls`,
   and the inter-system biases of its fixes (:func:`gisvis.gnss.wls.estimate_isb`).
2. **Signal characteristics and classification** (EA, C/N0 std, Prc std;
   section 2.5.4): :func:`gisvis.method.classify.signal_characteristics` with the
   lines of sight of step 1's fixes, then
   :func:`~gisvis.method.classify.classify_signals`.
3. **Sky mask** at the initial position (section 2.4):
   :func:`gisvis.horizon.sweep.compute_horizon`, ``mode="sector"`` by default
   (the highest obstruction within each azimuth step, so a satellite between
   two rays is not called visible through a wall corner the rays miss), and
   the per-satellite prediction :func:`gisvis.method.predict.predict_visibility`
   (class ``"visible"`` -> predicted visible).
4. **Table 1** with the candidate correlation (section 3.2):
   :func:`gisvis.method.combine.combine_with_skymask`; or, with
   ``uncertainty_radius_m``, the uncertainty-aware variant
   (:func:`gisvis.method.uncertainty.combine_with_uncertainty` with its
   re-admission / single-mask fallback, :func:`gisvis.method.select.ensure_enough`).
5. **Selected WLS** (the paper's "SM technique"):
   :func:`gisvis.method.select.solve_selected` with the satellites whose final
   class is ``"selected"``, inter-system biases held from step 1 by default.

``gisvis position`` (:func:`gisvis.pipelines.position.run_position_table`), the
hybrid shadow matcher (:func:`gisvis.shadow.match.hybrid_match`) and
``benchmarks/bench_methods.py`` (through the pipeline) all run this function;
none of them re-assembles the steps.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from gisvis._validate import finite, one_of
from gisvis.errors import InsufficientSatellitesError, ParameterError

__all__ = ["MethodResult", "run_method", "check_options"]


@dataclass
class MethodResult:
    """What :func:`run_method` computes.

    Attributes
    ----------
    fixes_all : pandas.DataFrame
        All-satellite per-epoch fixes (:func:`gisvis.gnss.wls.solve_wls`).
    isb_m : gisvis.gnss.wls.IsbEstimate or None
        Inter-system biases of ``fixes_all`` (None with ``clocks="single"`` or
        when no epoch converged).
    classes : pandas.DataFrame
        :func:`gisvis.method.classify.classify_signals` (one row per observed satellite).
    prc : pandas.DataFrame
        :func:`gisvis.method.classify.prc_series`.
    skymask : gisvis.skymask.SkyMask or None
        The sky mask at the initial position (None without a DSM or mask).
    prediction : pandas.DataFrame or None
        Per-epoch prediction (:func:`gisvis.method.predict.predict_visibility`).
    prediction_sv : pandas.DataFrame or None
        Its per-satellite summary.
    predicted : pandas.DataFrame or None
        Table 1's sky input: ``sv, sky_visible, sky_visible_frac, sky_margin_med_deg``.
    uncertain_skymask : gisvis.method.uncertainty.UncertainSkyMask or None
        Only with ``uncertainty_radius_m``.
    combined : pandas.DataFrame or None
        Table 1 (:func:`gisvis.method.combine.combine_with_skymask`, or
        :func:`~gisvis.method.uncertainty.combine_with_uncertainty`).
    selected : list of str
        Satellites of the second WLS (empty without a sky mask).
    fixes_selected : pandas.DataFrame or None
        Their per-epoch fixes; None without a sky mask, or when the selection
        gives no fix (a :class:`~gisvis.errors.GisvisWarning` says why).
    timings, cpu_timings : dict
        Step -> wall / process CPU seconds (``wls_all`` only when solved here,
        ``classify``, ``skymask``, ``selected``).
    """

    fixes_all: pd.DataFrame
    isb_m: object
    classes: pd.DataFrame
    prc: pd.DataFrame
    skymask: object = None
    prediction: pd.DataFrame | None = None
    prediction_sv: pd.DataFrame | None = None
    predicted: pd.DataFrame | None = None
    uncertain_skymask: object = None
    combined: pd.DataFrame | None = None
    selected: list = field(default_factory=list)
    fixes_selected: pd.DataFrame | None = None
    timings: dict = field(default_factory=dict)
    cpu_timings: dict = field(default_factory=dict)


class _Clock:
    def __init__(self):
        self.t, self.cpu = {}, {}

    def run(self, name, fn, *a, **kw):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            return fn(*a, **kw)
        finally:
            self.t[name] = self.t.get(name, 0.0) + time.perf_counter() - t0
            self.cpu[name] = self.cpu.get(name, 0.0) + time.process_time() - c0


def check_options(*, mask_deg=15.0, corr_min=0.4, observer_height_m=1.5, selected_clocks="held-isb",
                  mode="sector", obs_north="true", uncertainty_radius_m=None, dsm=None) -> None:
    """The option checks of :func:`run_method` (same names and defaults), written once.

    :func:`run_method` runs them first; a caller with work of its own before the method
    (:func:`gisvis.pipelines.position.run_position_table`: the all-satellite WLS) runs them
    before that work, so a bad option fails at once.

    Raises
    ------
    ParameterError
        A non-finite ``mask_deg`` / ``corr_min`` / ``observer_height_m``, an unknown
        ``selected_clocks`` / ``mode`` / ``obs_north``, an ``uncertainty_radius_m`` that is
        not a positive number or comes without a ``dsm``.
    """
    from gisvis.horizon.sweep import MODES
    from gisvis.method.select import SELECTED_CLOCKS

    for name, v in (("mask_deg", mask_deg), ("corr_min", corr_min), ("observer_height_m", observer_height_m)):
        finite(name, v)
    one_of("selected_clocks", selected_clocks, SELECTED_CLOCKS)
    one_of("mode", mode, MODES)
    one_of("obs_north", obs_north, ("true", "grid"))
    if uncertainty_radius_m is not None:
        finite("uncertainty_radius_m", uncertainty_radius_m, positive=True)
        if dsm is None:
            raise ParameterError("uncertainty_radius_m needs a dsm")


def run_method(obs: pd.DataFrame, *, dsm=None, initial_xy=None, skymask=None, initial_ecef=None,
               fixes_all=None, classes=None, prc=None, mask_deg: float = 15.0, corr_min: float = 0.4,
               drift: str = "median", weights: str = "sigma", clocks: str = "constellation",
               selected_clocks: str = "held-isb", observer_height_m: float = 1.5, step_deg: float = 1.0,
               max_distance_m: float = 300.0, mode: str = "sector",
               uncertainty_radius_m: float | None = None, obs_north: str = "true",
               station_id: str = "station") -> MethodResult:
    """Run the paper's method on one static session (module docstring, steps 1-5).

    Parameters
    ----------
    obs : pandas.DataFrame
        Measurement table with satellite states, one row per epoch x satellite
        x signal (the columns of :func:`gisvis.gnss.wls.solve_wls` and
        :func:`gisvis.method.classify.signal_characteristics`: ``el_deg,
        az_deg, cn0_dbhz, prr_mps`` and satellite velocities).  Rows are used
        as given (:func:`gisvis.pipelines.position.run_position_table` drops
        the ones without valid states first).
    dsm : path-like or (ndarray, Grid), optional
        Surface model for the sky mask at ``initial_xy``.
    initial_xy : (float, float), optional
        Initial position in the DSM's CRS (needed with ``dsm``).
    skymask : gisvis.skymask.SkyMask, optional
        A sky mask to use instead of computing one (then ``dsm`` is only
        needed for ``uncertainty_radius_m``).  Without ``dsm`` and
        ``skymask`` only steps 1-2 run.
    initial_ecef : array_like (3,), optional
        The initial position in ECEF: start and 1 km outlier reference of the
        selected WLS (default: the sky-mask observer), and start of the
        all-satellite WLS when solved here.
    fixes_all : pandas.DataFrame, optional
        Step 1's fixes when the caller already has them (the pipeline solves
        them first: its initial position and report CRS come from them); they
        must be ``solve_wls(obs, weights=weights, clocks=clocks, ...)``.
    classes, prc : pandas.DataFrame, optional
        Step 2's :func:`~gisvis.method.classify.classify_signals` and
        :func:`~gisvis.method.classify.prc_series` tables when already
        computed for this session (the hybrid reuses them); both or neither.
    mask_deg : float, default 15
        Elevation mask of the signal classification (section 2.5.4).
    corr_min : float, default 0.4
        Candidate correlation threshold (section 3.2).
    drift : {"median", "velocity", "none"}, default "median"
        Clock-drift removal of the Prc series.
    weights : {"sigma", "cn0_el", "equal"}, default "sigma"
    clocks : {"constellation", "signal", "single"}, default "constellation"
        WLS options of both solutions.
    selected_clocks : {"held-isb", "constellation"}, default "held-isb"
        Clock model of the selected WLS (:mod:`gisvis.method.select`).
    observer_height_m, step_deg, max_distance_m, mode
        Sky-mask options (:func:`gisvis.horizon.sweep.compute_horizon`);
        ``mode`` default ``"sector"`` (module docstring).
    uncertainty_radius_m : float, optional
        Use the uncertainty-aware masks over this radius around
        ``initial_xy`` (needs ``dsm``): ``min_selected=4`` and the GDOP test
        with the clock model of ``selected_clocks``.
    obs_north : {"true", "grid"}, default "true"
        North reference of ``obs["az_deg"]``.
    station_id : str, default "station"

    Returns
    -------
    MethodResult

    Raises
    ------
    ParameterError
        Bad options, a single-epoch session, missing columns.
    InsufficientSatellitesError
        ``fixes_all`` not given and no epoch can be solved.
    CoverageError, NodataError
        The initial position lies outside the DSM / on nodata.
    """
    from gisvis.gnss import wls as W
    from gisvis.method import classify as CL
    from gisvis.method.select import selected_satellites, solve_selected

    if not isinstance(obs, pd.DataFrame):
        raise ParameterError(f"obs must be a pandas DataFrame, got {type(obs).__name__}")
    check_options(mask_deg=mask_deg, corr_min=corr_min, observer_height_m=observer_height_m,
                  selected_clocks=selected_clocks, mode=mode, obs_north=obs_north,
                  uncertainty_radius_m=uncertainty_radius_m, dsm=dsm)
    if (classes is None) != (prc is None):
        raise ParameterError("give both classes and prc (or neither)")
    if initial_xy is None and ((dsm is not None and skymask is None) or uncertainty_radius_m is not None):
        raise ParameterError("a sky mask from dsm (or uncertainty_radius_m) needs initial_xy")
    if initial_xy is not None:
        try:
            xy = tuple(initial_xy)
        except TypeError:  # not a sequence
            xy = ()
        if len(xy) != 2:
            raise ParameterError(f"initial_xy must be (x, y), got {initial_xy!r}")
        initial_xy = tuple(finite("initial_xy", v) for v in xy)
    ck = _Clock()

    # 1. all-satellite WLS and its inter-system biases
    if fixes_all is None:
        fixes_all = ck.run("wls_all", W.solve_wls, obs, weights=weights, clocks=clocks,
                           initial_ecef=initial_ecef)
    isb = None
    if clocks != "single":
        try:
            isb = W.estimate_isb(fixes_all)
        except InsufficientSatellitesError:  # no converged epoch: nothing to hold
            isb = None

    # 2. signal characteristics + classification
    def classify():
        chars, ser = CL.signal_characteristics(obs, mask_deg=mask_deg, drift=drift, receiver=fixes_all,
                                               return_series=True)
        return CL.classify_signals(chars), ser

    if classes is None:
        classes, prc = ck.run("classify", classify)
    res = MethodResult(fixes_all=fixes_all, isb_m=isb, classes=classes, prc=prc)
    if dsm is None and skymask is None:
        res.timings, res.cpu_timings = ck.t, ck.cpu
        return res

    # 3-4. sky mask, prediction, Table 1 (or the uncertainty-aware variant)
    def sky():
        from gisvis.horizon.sweep import compute_horizon
        from gisvis.method.combine import combine_with_skymask
        from gisvis.method.predict import predict_visibility

        m = skymask
        if m is None:
            m = compute_horizon(dsm, initial_xy[0], initial_xy[1], observer_height_m=observer_height_m,
                                step_deg=step_deg, max_distance_m=max_distance_m, mode=mode,
                                station_id=station_id)
        pe, ps = predict_visibility(obs, m, correct_north=obs_north == "true")
        predicted = pd.DataFrame({"sv": ps["sv"].astype(str),
                                  "sky_visible": (ps["pred_class"] == "visible").to_numpy(bool),
                                  "sky_visible_frac": ps["visible_fraction"].to_numpy(float),
                                  "sky_margin_med_deg": ps["margin_median_deg"].to_numpy(float)})
        if uncertainty_radius_m is None:
            return m, pe, ps, predicted, None, combine_with_skymask(classes, predicted, corr_min=corr_min,
                                                                    prc_series=prc)
        from gisvis.method.uncertainty import (combine_with_uncertainty, predict_with_uncertainty,
                                               uncertain_skymask)

        um = uncertain_skymask(dsm, initial_xy[0], initial_xy[1], radius_m=float(uncertainty_radius_m),
                               observer_height_m=observer_height_m, step_deg=step_deg,
                               max_distance_m=max_distance_m, station_id=station_id)
        comb = combine_with_uncertainty(
            classes, predict_with_uncertainty(obs, um, obs_north=obs_north), corr_min=corr_min,
            prc_series=prc, min_selected=4, single_predicted=predicted, geometry=obs,
            clocks="held" if selected_clocks == "held-isb" else "constellation")
        return m, pe, ps, predicted, um, comb

    (res.skymask, res.prediction, res.prediction_sv, res.predicted, res.uncertain_skymask,
     res.combined) = ck.run("skymask", sky)

    # 5. the selected WLS, started at (and its outliers judged against) the initial position:
    # without an ECEF from the caller, the sky-mask observer (DSM height + eye height)
    if initial_ecef is None and res.skymask.crs is not None:
        from gisvis.geo import crs_to_ecef

        ox, oy, oz = res.skymask.observer[:3]
        initial_ecef = np.array([float(np.asarray(v)) for v in crs_to_ecef(ox, oy, oz, res.skymask.crs)])
    res.selected = selected_satellites(res.combined)
    res.fixes_selected = ck.run("selected", solve_selected, obs, res.selected, isb_m=isb, weights=weights,
                                clocks=clocks, selected_clocks=selected_clocks, initial_ecef=initial_ecef)
    res.timings, res.cpu_timings = ck.t, ck.cpu
    return res
