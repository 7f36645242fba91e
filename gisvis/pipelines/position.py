"""End-to-end positioning of a static phone session: all-satellite WLS vs shadow-matching selection.

:func:`run_position` is the ``gisvis position`` tool (paper sections 2.5 and
3.2, Tables 17-22).  From a raw log to the two solutions, the accuracy report
and the map layers:

1. **Observables** -- :func:`gisvis.gnss.observables.compute_observables`
   (satellite states, clock, iono/tropo, el/az).  The el/az are computed from
   its ``receiver="auto"`` position (the phone's Fix mean, else a coarse WLS):
   a few tens of metres change an elevation by < 0.001 deg.  Only rows with a
   valid ephemeris are used.
2. **All-satellite WLS** per epoch (``"wls_all"``, the paper's "WLS"):
   :func:`gisvis.gnss.wls.solve_wls` with ``weights`` (default ``"sigma"``, the
   paper's pseudorange standard deviations), one signal per satellite, one
   receiver clock per constellation (``clocks``); a GSDC table, whose
   ``IsrbMeters`` removed the inter-signal biases, defaults to one clock and,
   where it has C/N0, elevation + C/N0 weights
   (:func:`gisvis.gnss.gsdc.gsdc_wls_defaults`); plus the velocity / clock drift
   (:func:`~gisvis.gnss.wls.solve_velocity`) when the table has rates.  An
   epoch with too few satellites is flagged and skipped (counted in the
   summary); :class:`~gisvis.errors.InsufficientSatellitesError` when none
   can be solved.
Steps 3, 5 and 6 are the paper's method, run by one call of
:func:`gisvis.method.run.run_method` (the same function the hybrid shadow matcher
and ``benchmarks/bench_methods.py`` run); this module does the pipeline work
around it: inputs, the initial position, the report CRS, accuracy, writing.

3. **Signal characteristics and classification** (EA, Prc std, C/N0 std):
   :func:`~gisvis.method.classify.signal_characteristics` (lines of sight from
   the per-epoch WLS fixes, clock drift removed by ``drift``) and
   :func:`~gisvis.method.classify.classify_signals`.  A single-epoch log raises
   :class:`~gisvis.errors.ParameterError` (no standard deviation exists).
4. **Initial position** (``initial=``): ``"fix"`` -- the mean of the phone's
   own Fix records (GPS provider preferred, as
   :func:`~gisvis.gnss.observables.compute_observables` does; the paper used
   the phone's initial coordinates); when the log has no usable Fix record it
   falls back to ``"wls"`` with a :class:`~gisvis.errors.GisvisWarning`;
   ``"wls"`` -- the session mean of the all-satellite WLS; ``(x, y)`` -- a
   point in ``initial_crs`` (default the DSM's CRS; required without a DSM).
5. **Sky mask** (with ``dsm``): :func:`gisvis.horizon.sweep.compute_horizon`
   at the initial position's map ``(x, y)``, eye height = DSM surface +
   ``observer_height_m`` (as in the paper); per-satellite prediction by
   :func:`gisvis.method.predict.predict_visibility` (class ``"visible"`` ->
   predicted visible; ``"unknown"`` -> not); Table 1 combination with the
   candidate correlation (:func:`~gisvis.method.combine.combine_with_skymask`,
   ``corr_min``); with ``uncertainty_radius_m`` the uncertainty-aware variant
   (:mod:`gisvis.method.uncertainty`, :func:`gisvis.method.select.ensure_enough`).  A station outside the DSM raises
   :class:`~gisvis.errors.CoverageError`.
6. **Selected WLS** (``"selected"``, the paper's "SM technique",
   :func:`gisvis.method.select.solve_selected`) with the
   satellites whose final class is ``"selected"``.  With
   ``selected_clocks="held-isb"`` (default) the inter-system biases are
   estimated from the all-satellite fixes
   (:func:`gisvis.gnss.wls.estimate_isb`: median over the converged epochs
   of ``clock_<g> - clock_<ref>``, ref GPS) and held fixed, so the selected
   solution has 4 unknowns (position + one clock) instead of 3 + number of
   constellations: in a canyon 5 selected satellites of 4 constellations
   still give a fix.  Selected satellites of a group without an ISB
   estimate (never solved in ``wls_all``) are dropped and counted
   (``counts["selected_sats_no_isb"]``).  ``"constellation"`` estimates one
   clock per constellation from the selected satellites alone (the paper's
   literal method).  Epochs with < 4 usable satellites are skipped and
   counted.  Without ``dsm`` there is
   no sky mask, hence no shadow-matching selection: only ``"wls_all"`` and
   the signal classification are reported (``selected`` is None).  When the
   selected satellites cannot give any fix, ``selected`` is None as well
   (warning).
   Both solutions flag nonsense epochs (``outlier``: not converged, GDOP >
   50, or > 1 km from the reference -- the all-satellite median fix for
   ``wls_all``, the initial position for ``selected``; see
   :func:`gisvis.gnss.wls.solve_wls`); they are left out of the session
   means and counted (``counts["<solution>_outliers"]``).
7. **Accuracy** against ``truth`` (optional): session means, per-epoch
   horizontal errors and :func:`gisvis.gnss.accuracy.accuracy_report`
   (ΔX, ΔY, ΔD, ΔH, Eq. 7 rate of improvement) in the report CRS: the DSM's
   projected CRS, or ``output_crs=``
   when given, else (no DSM) the WGS 84 / UTM
   zone of the initial position.

:func:`run_position_table` runs steps 2-7 on a measurement table that
already holds the satellite states (e.g. Google's GSDC ``device_gnss.csv``
states); :func:`run_position` uses it.  Outputs (``output=``) are written by
:mod:`gisvis.pipelines.position_layers`.  Many sessions at once are
:func:`gisvis.batch.positions.position_batch` (layer 9).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from gisvis.errors import (CoverageError, CRSError, GisvisWarning, InsufficientSatellitesError,
                           MeasurementsDroppedWarning, MeasurementsFilteredError, ParameterError)
from gisvis.geo import transform_xy

__all__ = ["PositionResult", "run_position", "run_position_table", "SOLUTIONS",
           "STAGES", "report_crs"]

#: Solution names (the paper's "WLS" and "SM technique").
SOLUTIONS = ("wls_all", "selected")
#: Stages timed in :attr:`PositionResult.timings` (and shown by the progress bar).
STAGES = ("observables", "wls_all", "classify", "initial", "skymask", "selected", "accuracy", "write")
_TABLE_STAGES = STAGES[1:7]
_INITIAL = ("fix", "wls")


@dataclass
class PositionResult:
    """Everything :func:`run_position` computes.

    Attributes
    ----------
    obs : pandas.DataFrame
        The measurement table used (rows with satellite states).
    fixes : dict
        ``"wls_all"`` and ``"selected"`` -> per-epoch fixes
        (:func:`gisvis.gnss.wls.solve_wls`); ``"selected"`` is None without
        a DSM or when the selection gives no fix.
    means : dict
        Same keys -> :func:`gisvis.gnss.wls.session_mean` dicts (or None),
        plus ``x_m, y_m`` in :attr:`crs`.
    errors : dict
        Same keys -> per-epoch errors (:func:`gisvis.gnss.accuracy.fix_errors`)
        or None (no truth / no solution).
    velocity : pandas.DataFrame or None
        :func:`gisvis.gnss.wls.solve_velocity` of the all-satellite fixes
        (None when the table has no rates).
    characteristics : pandas.DataFrame
        :func:`gisvis.method.classify.classify_signals` output (one row per
        observed satellite).
    prc : pandas.DataFrame
        :func:`gisvis.method.classify.prc_series`.
    skymask : gisvis.skymask.SkyMask or None
    prediction : pandas.DataFrame or None
        Per-epoch sky-mask prediction (:func:`gisvis.method.predict.predict_visibility`).
    prediction_sv : pandas.DataFrame or None
        Its per-satellite summary.
    combined : pandas.DataFrame or None
        :func:`gisvis.method.combine.combine_with_skymask` (Table 1).
    sv_table : pandas.DataFrame
        One row per satellite: ``sv, constellation, el_deg, prc_std_mps,
        cn0_std_dbhz, sky_class, sig_class, sig_reason, corr, category,
        final_class, final_reason`` (the sky / final fields are ``""``
        without a DSM).
    final_table : pandas.DataFrame
        Selected satellites in the Tables 17/19/21 layout
        (``GPS, GLO, QZS, BDS, GAL``); without a DSM, the signal-visible ones.
    accuracy : pandas.DataFrame or None
        :func:`gisvis.gnss.accuracy.accuracy_report` (None without truth).
    initial : dict
        ``source, x_m, y_m, h_m, lat_deg, lon_deg, x_ecef_m, y_ecef_m, z_ecef_m``.
    station : dict
        ``station_id, x_m, y_m, z_m`` (sky-mask observer, or the initial
        position without a DSM).
    truth : tuple or None
        ``(x_m, y_m, h_m)`` in :attr:`crs` (``h_m`` NaN for a 2D truth).
    crs : pyproj.CRS
        Projected CRS of the report and of the GeoPackage.
    counts : dict
        ``n_epochs`` and, per solution, solved / skipped / outlier epochs
        (``<solution>_solved``, ``_skipped``, ``_outliers``), plus
        ``selected_sats_no_isb`` (selected satellites dropped for want of an
        ISB estimate).
    params : dict
        Parameters of the run (JSON-ready), for provenance.
    inputs : list of str
        Input files (hashed into the provenance).
    timings : dict
        Stage -> seconds (see :data:`STAGES`).
    cpu_timings : dict
        Stage -> process CPU seconds (all threads; tells contention on a
        shared machine apart from work).
    isb_m : dict or None
        Inter-system biases estimated from ``wls_all``
        (:meth:`gisvis.gnss.wls.IsbEstimate.to_json`: ``ref, isb_m,
        n_epochs, mad_m``); None with ``clocks="single"``.
    uncertain_skymask : gisvis.method.uncertainty.UncertainSkyMask or None
        Inner/outer masks over the initial position's error circle (only with
        ``uncertainty_radius_m``).
    drop_report : dict or None
        Rows and epochs each measurement filter removed, per constellation, down
        to the epochs the all-satellite WLS could not solve
        (:mod:`gisvis.gnss.filters`); in ``OUT.json``.
    outputs : dict
        Written files (``gpkg``, ``geojson``, ``json``), empty when none.
    """

    obs: pd.DataFrame
    fixes: dict
    means: dict
    errors: dict
    velocity: pd.DataFrame | None
    characteristics: pd.DataFrame
    prc: pd.DataFrame
    skymask: object
    prediction: pd.DataFrame | None
    prediction_sv: pd.DataFrame | None
    combined: pd.DataFrame | None
    sv_table: pd.DataFrame
    final_table: pd.DataFrame
    accuracy: pd.DataFrame | None
    initial: dict
    station: dict
    truth: tuple | None
    crs: object
    counts: dict
    params: dict = field(default_factory=dict)
    inputs: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    outputs: dict = field(default_factory=dict)
    cpu_timings: dict = field(default_factory=dict)
    isb_m: dict | None = None
    uncertain_skymask: object = None
    drop_report: dict | None = None

    def summary(self) -> dict:
        """The ``OUT.json`` summary (see :func:`gisvis.pipelines.position_layers.summary_dict`)."""
        from gisvis.pipelines.position_layers import summary_dict

        return summary_dict(self)


# --------------------------------------------------------------------------- helpers

class _Stages:
    """Times stages and drives an optional tqdm bar."""

    def __init__(self, names, quiet):
        self.t = {}
        self.cpu = {}
        self.bar = None
        if not quiet:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=len(names), desc="position", unit="stage", leave=False)

    def run(self, name, fn, *a, **kw):
        if self.bar is not None:
            self.bar.set_postfix_str(name)
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            return fn(*a, **kw)
        finally:
            self.t[name] = self.t.get(name, 0.0) + time.perf_counter() - t0
            self.cpu[name] = self.cpu.get(name, 0.0) + time.process_time() - c0
            if self.bar is not None:
                self.bar.update(1)

    def add(self, timings, cpu_timings, names):
        """Record stages timed elsewhere (by :func:`gisvis.method.run.run_method`); 0 s if not run."""
        for name in names:
            self.t[name] = self.t.get(name, 0.0) + timings.get(name, 0.0)
            self.cpu[name] = self.cpu.get(name, 0.0) + cpu_timings.get(name, 0.0)
            if self.bar is not None:
                self.bar.update(1)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def report_crs(dsm_crs=None, crs=None, lon_deg=None, lat_deg=None):
    """The projected CRS of a report: ``crs``, else the DSM's, else the UTM zone at (lon, lat).

    Raises
    ------
    CRSError
        The chosen CRS is not projected, or ``crs`` is not the DSM's CRS (the sky mask, its
        layers and the station are computed on the DSM, in its CRS).
    """
    from gisvis.grid import to_crs

    if crs is not None:
        c = to_crs(crs)
        if dsm_crs is not None and not c.equals(to_crs(dsm_crs), ignore_axis_order=True):
            raise CRSError(f"output_crs {c.to_string()} is not the DSM's CRS "
                           f"({to_crs(dsm_crs).to_string()}): with a DSM the outputs are in the "
                           "DSM's CRS; leave --output-crs out, or reproject the DSM")
    elif dsm_crs is not None:
        c = to_crs(dsm_crs)
    else:
        from pyproj.aoi import AreaOfInterest
        from pyproj.database import query_utm_crs_info

        info = query_utm_crs_info(datum_name="WGS 84", area_of_interest=AreaOfInterest(
            lon_deg, lat_deg, lon_deg, lat_deg))
        if not info:
            raise CRSError(f"no UTM zone for lon {lon_deg}, lat {lat_deg}; pass output_crs=")
        c = to_crs(f"{info[0].auth_name}:{info[0].code}")
    if not c.is_projected:
        raise CRSError(f"the report needs a projected CRS (metres), got {c.name!r}")
    return c


def _usable_rows(obs):
    """Rows with satellite states (and a valid measurement)."""
    from gisvis.gnss import wls as W

    W.require_columns(obs, ["gps_time_ns", "sv", "pseudorange_m", *W.SV_POS_COLS], "run_position_table")
    keep = np.isfinite(obs[list(W.SV_POS_COLS)].to_numpy(np.float64)).all(axis=1)
    keep &= np.isfinite(obs["pseudorange_m"].to_numpy(np.float64))
    for c in ("eph_ok", "valid"):
        if c in obs.columns:
            keep &= obs[c].fillna(False).to_numpy(bool)
    return obs.loc[keep].reset_index(drop=True)


_TABLE_FILTERS = ("max_bias_sigma_ns", "max_sv_time_sigma_ns", "max_time_offset_ns",
                  "min_pseudorange_m", "max_pseudorange_m", "min_cn0_dbhz", "drop_multipath")


def _check_point(xy, crs, what, grid=None):
    """A given point checked against its CRS's area of use (:func:`gisvis.geo.check_in_area_of_use`).

    A point on ``grid`` (the DSM, in ``crs``) is taken as it is: the data itself
    places it (a synthetic scene may lie outside its CRS's nominal area).
    """
    from gisvis.geo import check_in_area_of_use

    if xy is not None and not isinstance(xy, str) and crs is not None:
        v = [float(t) for t in xy]
        if grid is not None and bool(grid.contains(v[0], v[1])):
            return
        check_in_area_of_use(v[0], v[1], crs, what=what)


def _no_epoch(rep, exc):
    """The error of a run that solves no epoch: the filters' message when they removed rows."""
    from gisvis.gnss.filters import filtered_out_message

    if rep is not None and rep.get("filters"):
        return MeasurementsFilteredError(f"{filtered_out_message(rep)} ({exc})")
    return exc


def _parse_initial(initial):
    if isinstance(initial, str):
        if initial not in _INITIAL:
            raise ParameterError(f"initial must be 'fix', 'wls' or (x, y), got {initial!r}")
        return initial
    try:
        xy = tuple(float(v) for v in initial)
    except (TypeError, ValueError):
        raise ParameterError(f"initial must be 'fix', 'wls' or (x, y), got {initial!r}") from None
    if len(xy) not in (2, 3) or not all(math.isfinite(v) for v in xy):
        raise ParameterError(f"initial point must be 2 finite numbers (x, y), got {initial!r}")
    return xy[:2]


def _phone_fix_ecef(phone_fix):
    """ECEF of the phone's Fix records (table) or an ECEF point; None when unusable."""
    if phone_fix is None:
        return None, ""
    if isinstance(phone_fix, pd.DataFrame):
        from gisvis.gnss.observables import fix_mean_ecef

        return fix_mean_ecef(phone_fix)
    r = np.asarray(phone_fix, dtype=np.float64).reshape(-1)
    if r.shape != (3,) or not np.isfinite(r).all():
        raise ParameterError(f"phone_fix must be a Fix table or ECEF (x, y, z), got {phone_fix!r}")
    return r, "fix mean"


def _to_ecef_from_map(x, y, h, crs):
    from gisvis.geo import crs_to_ecef

    e = crs_to_ecef(x, y, h, crs)
    return np.array([float(np.asarray(v)) for v in e])


def _map_xy(lat_deg, lon_deg, crs):
    """WGS 84 -> map (x, y) floats (:func:`gisvis.geo.transform_xy`, its transformer cached)."""
    x, y = transform_xy(lon_deg, lat_deg, "EPSG:4326", crs)
    return float(x), float(y)


def _sv_table(classes, combined, pred_sv):
    """One row per satellite with the short field names of the layers."""
    if combined is not None:
        d = combined.copy()
        sky = dict(zip(pred_sv["sv"].astype(str), pred_sv["pred_class"].astype(str))) \
            if pred_sv is not None else {}
        d["sky_class"] = [sky.get(s, "unknown") for s in d["sv"].astype(str)]
        d["sig_class"] = np.where(~d["observed"].to_numpy(bool), "not observed",
                                  np.where(d["signal_visible"].to_numpy(bool), "visible", "invisible"))
        d["sig_reason"] = d["signal_reason"].fillna("").astype(str)
        d["corr"] = d["candidate_corr"].astype(float)
        d["final_class"] = d["final"].astype(str)
        d["final_reason"] = d["final_reason"].astype(str)
        d["category"] = d["category"].astype(str)
    else:
        d = classes.copy()
        d["sky_class"] = ""
        d["sig_class"] = np.where(d["signal_visible"].to_numpy(bool), "visible", "invisible")
        d["sig_reason"] = d["signal_reason"].astype(str)
        d["corr"] = np.nan
        d["category"] = ""
        d["final_class"] = ""
        d["final_reason"] = ""
    cols = ["sv", "constellation", "el_deg", "prc_std_mps", "cn0_std_dbhz", "sky_class", "sig_class",
            "sig_reason", "corr", "category", "final_class", "final_reason"]
    out = d[cols].copy()
    out["sv"] = out["sv"].astype(str)
    out["constellation"] = out["constellation"].astype(str)
    return out.reset_index(drop=True)


def _filtered_rows(obs_table, tfilters, wls_mask_deg, drop_report):
    """Usable rows after the table filters, and the drop report down to them.

    ``drop_report`` (from the observables) already counts the reader's filters and
    the rows without ephemeris; without one, the rows without satellite states
    are its first stage.  The WLS elevation mask is counted, not applied here
    (``solve_wls`` applies it; the classification keeps those rows).
    """
    import copy

    from gisvis.gnss import filters as FL

    obs = _usable_rows(obs_table)
    if drop_report:
        drops = copy.deepcopy(drop_report)
    else:
        t = obs_table
        key = t["epoch"].to_numpy() if "epoch" in t else t["gps_time_ns"].to_numpy()
        const = t["constellation"].astype(str).to_numpy() if "constellation" in t else \
            np.full(len(t), "?")
        bad = ~_usable_mask(t)
        drops = FL.stage_report(np.where(bad, 0, -1), ["no satellite state"], key, const)
    stages = FL.table_stages(obs, **tfilters)
    keep = np.ones(len(obs), bool)
    for name, par, value, removed in stages:
        rm = removed[keep]
        if rm.any():
            sub = obs.loc[keep]
            FL.add_stage(drops, name, rm, _epoch_of(sub), _const_of(sub), parameter=par, value=value)
            keep[np.flatnonzero(keep)[rm]] = False
    if not keep.all():
        obs = obs.loc[keep].reset_index(drop=True)
    if "el_deg" in obs:
        low = obs["el_deg"].to_numpy(np.float64) < wls_mask_deg
        FL.add_stage(drops, "elevation below the WLS mask", low, _epoch_of(obs), _const_of(obs),
                     parameter="wls_mask_deg", value=wls_mask_deg)
    return obs, drops


def _epoch_of(t):
    return t["epoch"].to_numpy() if "epoch" in t else t["gps_time_ns"].to_numpy()


def _const_of(t):
    return t["constellation"].astype(str).to_numpy() if "constellation" in t else np.full(len(t), "?")


def _usable_mask(obs):
    from gisvis.gnss import wls as W

    keep = np.ones(len(obs), bool)
    cols = [c for c in W.SV_POS_COLS if c in obs]
    if len(cols) == len(W.SV_POS_COLS):
        keep &= np.isfinite(obs[cols].to_numpy(np.float64)).all(axis=1)
    else:
        keep[:] = False
    if "pseudorange_m" in obs:
        keep &= np.isfinite(obs["pseudorange_m"].to_numpy(np.float64))
    for c in ("eph_ok", "valid"):
        if c in obs.columns:
            keep &= obs[c].fillna(False).to_numpy(bool)
    return keep


def _unsolved_stage(drops, obs, fixes, wls_mask_deg):
    """The rows of the epochs the all-satellite WLS left unsolved, as the last stage."""
    from gisvis.gnss import filters as FL

    ok = np.isfinite(fixes["x_ecef_m"].to_numpy(np.float64))
    solved_t = set(fixes["gps_time_ns"].to_numpy()[ok].tolist())
    t = obs["gps_time_ns"].to_numpy()
    live = np.ones(len(obs), bool)
    if "el_deg" in obs:
        live &= ~(obs["el_deg"].to_numpy(np.float64) < wls_mask_deg)
    unsolved = ~np.isin(t, np.fromiter(solved_t, dtype=t.dtype, count=len(solved_t)))
    sub = obs.loc[live]
    FL.add_stage(drops, "epoch not solved (too few satellites)", unsolved[live], _epoch_of(sub),
                 _const_of(sub))


def _check_truth_near(txyh, truth, m_all, rcrs, limit_m=100e3):
    """A truth 100 km or more from the all-satellite solution is in the wrong order or CRS."""
    x, y = _map_xy(m_all["lat_deg"], m_all["lon_deg"], rcrs)
    d = math.hypot(txyh[0] - x, txyh[1] - y)
    if math.isfinite(d) and d <= limit_m:
        return
    raise CoverageError(
        f"truth {', '.join(f'{float(v):g}' for v in truth)} is {d / 1e3:.0f} km from the "
        f"all-satellite solution (lat {m_all['lat_deg']:.5f}, lon {m_all['lon_deg']:.5f}): give it as "
        "X,Y in --truth-crs (for a geographic CRS X,Y = lon,lat), or check --truth-crs")


# --------------------------------------------------------------------------- table driver

def run_position_table(obs_table, *, dsm=None, initial="fix", initial_crs=None, phone_fix=None,
                       truth=None, truth_crs=None, output_crs=None, mask_deg: float = 15.0, corr_min: float = 0.4,
                       observer_height_m: float = 1.5, step_deg: float = 1.0, max_distance_m: float = 300.0,
                       mode: str = "sector", weights: str = "sigma", drift: str = "median",
                       clocks: str = "constellation", station_id: str = "station", output=None,
                       overwrite: bool = False, quiet: bool = True, track_step_s: float | None = 10.0,
                       selected_clocks: str = "held-isb", uncertainty_radius_m: float | None = None,
                       wls_mask_deg: float = 0.0, max_bias_sigma_ns: float = 1e7,
                       max_sv_time_sigma_ns: float = 500.0, max_time_offset_ns: float = 1e9,
                       min_pseudorange_m: float = 1.0e7, max_pseudorange_m: float = 4.5e7,
                       min_cn0_dbhz: float = 0.0, drop_multipath: bool = False,
                       _stages=None, _params=None, _inputs=(), _drop_report=None) -> PositionResult:
    """Steps 2-7 of :func:`run_position` on a measurement table with satellite states.

    Parameters
    ----------
    obs_table : pandas.DataFrame
        One row per epoch x satellite x signal with ``gps_time_ns, sv,
        pseudorange_m, sv_x_m, sv_y_m, sv_z_m`` and, for the classification,
        ``el_deg, az_deg, cn0_dbhz, prr_mps, sv_vx_mps, sv_vy_mps, sv_vz_mps``
        (``sv_clock_m, iono_m, tropo_m, sv_clock_drift_mps,
        pseudorange_sigma_m, prr_sigma_mps, constellation, signal,
        carrier_hz`` as available; rows with ``eph_ok``/``valid`` False or NaN
        states are dropped).
    dsm : path-like or (ndarray, Grid), optional
        Surface model; enables the sky mask and the ``"selected"`` solution.
    initial : {"fix", "wls"} or (x, y), default "fix"
        Initial position (module docstring).  ``"fix"`` needs ``phone_fix``
        (else falls back to ``"wls"`` with a warning).
    initial_crs : CRS-like, optional
        CRS of an ``(x, y)`` initial point (default the DSM's).
    phone_fix : pandas.DataFrame or array_like (3,), optional
        The phone's Fix records (:attr:`gisvis.gnss.observables.Observables.fix`,
        :attr:`gisvis.gnss.readers.android.AndroidLog.fix`) or their mean ECEF.
    truth : (x, y) or (x, y, h), optional
        Truth point in ``truth_crs`` (``h`` ellipsoidal for a meaningful ΔH).
    truth_crs : CRS-like, optional
        Default the report CRS.
    output_crs : CRS-like, optional
        Report CRS (default the DSM's, else the UTM zone of the initial position).  With a
        DSM it must be the DSM's CRS: the sky mask and its layers are in the DSM's CRS.
    mask_deg, corr_min : float
        Elevation mask of the signal classification (15 deg) and candidate
        correlation threshold (0.4), paper sections 2.5.4 and 3.2.
    observer_height_m, step_deg, max_distance_m, mode
        Sky-mask options (:func:`gisvis.horizon.sweep.compute_horizon`).
    weights : {"sigma", "cn0_el", "equal"}, default "sigma"
    drift : {"median", "velocity", "none"}, default "median"
        Clock-drift removal of the Prc series.
    clocks : {"constellation", "signal", "single"}, default "constellation"
        Receiver clock groups of the WLS.
    selected_clocks : {"held-isb", "constellation"}, default "held-isb"
        Clock model of the selected solution (module docstring, step 6).
    uncertainty_radius_m : float, optional
        Label satellites with the uncertainty-aware masks over this error
        radius around the initial position instead of the single mask at it
        (:func:`gisvis.method.uncertainty.uncertain_skymask`,
        :func:`~gisvis.method.uncertainty.combine_with_uncertainty` with its
        re-admission fallback: at least 4 satellites and a GDOP <= 10, else the
        single-mask selection).  Needs ``dsm``.
    station_id : str, default "station"
    output : path-like, optional
        ``OUT.gpkg``: also write the GeoPackage, its ``.geojson`` copy and the
        ``.json`` summary (:func:`gisvis.pipelines.position_layers.write_position_outputs`).
    overwrite : bool, default False
    quiet : bool, default True
        No progress bar.
    track_step_s : float or None, default 10
        Seconds between the points of a satellite track in the ``satellites``
        layer (:func:`gisvis.pipelines.position_layers.position_layers`); None: every epoch.
    wls_mask_deg : float, default 0
        Elevation mask of the all-satellite WLS (:func:`gisvis.gnss.wls.solve_wls`
        ``mask_deg``; 0: only rows below the horizon are left out, as Google's WLS).
    max_bias_sigma_ns, max_sv_time_sigma_ns, max_time_offset_ns, min_pseudorange_m, max_pseudorange_m, min_cn0_dbhz, drop_multipath
        The measurement filters of :func:`gisvis.gnss.readers.android.read_android`,
        applied to the table's columns where it has them (``bias_sigma_ns``,
        ``received_sv_time_sigma_ns``, ``time_offset_ns``, ``pseudorange_m``,
        ``cn0_dbhz``, ``multipath``); each removal is in :attr:`PositionResult.drop_report`.

    Returns
    -------
    PositionResult

    Raises
    ------
    ParameterError
        Bad options, missing columns, a single-epoch session.
    InsufficientSatellitesError
        No epoch can be solved with all satellites.
    MeasurementsFilteredError
        No epoch is left once the filters ran (the message names the filter that
        removed the most and the flag that relaxes it).
    CoverageError
        ``truth`` or an ``(x, y)`` initial point outside the area of use of its
        CRS (coordinates in the wrong order), or a truth far from the solution.
    CoverageError, NodataError
        The station lies outside the DSM / on nodata.
    CRSError
        A non-projected report CRS.
    """
    from gisvis.gnss import wls as W
    from gisvis.method.combine import final_table
    from gisvis.method.run import check_options, run_method
    from gisvis.gnss.accuracy import accuracy_report, fix_errors, truth_point

    from gisvis._validate import finite
    from gisvis.gnss import filters as FL

    if not isinstance(obs_table, pd.DataFrame):
        raise ParameterError(f"obs_table must be a pandas DataFrame, got {type(obs_table).__name__}")
    init = _parse_initial(initial)
    wls_mask_deg = finite("wls_mask_deg", wls_mask_deg)
    # coordinates at the door: a given CRS is known now (the default ones once the report CRS is)
    _check_point(truth, truth_crs, "truth (--truth in --truth-crs)")
    _check_point(init, initial_crs, "initial point (--initial in --initial-crs)")
    tfilters = {"max_bias_sigma_ns": max_bias_sigma_ns, "max_sv_time_sigma_ns": max_sv_time_sigma_ns,
                "max_time_offset_ns": max_time_offset_ns, "min_pseudorange_m": min_pseudorange_m,
                "max_pseudorange_m": max_pseudorange_m, "min_cn0_dbhz": min_cn0_dbhz,
                "drop_multipath": drop_multipath}
    # run_method's option checks, before the all-satellite WLS
    check_options(mask_deg=mask_deg, corr_min=corr_min, observer_height_m=observer_height_m,
                  selected_clocks=selected_clocks, mode=mode, uncertainty_radius_m=uncertainty_radius_m,
                  dsm=dsm)
    from gisvis.pipelines.position_layers import _check_track_step

    _check_track_step(track_step_s)
    if output is not None:
        from gisvis.pipelines.position_layers import check_position_outputs

        check_position_outputs(output, overwrite)  # fail before any work
    dsm_name = str(dsm) if isinstance(dsm, (str, Path)) else (None if dsm is None else "<array>")
    inputs = list(_inputs)
    if isinstance(dsm, (str, Path)) and str(dsm) not in inputs:
        inputs.append(str(dsm))
    own = _stages is None
    st = _Stages(_TABLE_STAGES, quiet) if own else _stages
    try:
        obs, drops = _filtered_rows(obs_table, tfilters, wls_mask_deg, _drop_report)
        if obs.empty:
            raise _no_epoch(drops, InsufficientSatellitesError(
                "no measurement with satellite states: nothing to solve"))
        n_sv = obs["sv"].nunique()
        if n_sv < 4:
            raise InsufficientSatellitesError(
                f"only {n_sv} satellite(s) with states in the whole session; a fix needs >= 4")
        n_epochs = int(obs["gps_time_ns"].nunique())
        if n_epochs < 2:
            raise ParameterError(
                f"the session has {n_epochs} epoch; the signal classification needs >= 2 epochs "
                "(standard deviations over time)")
        fx_ecef, fx_source = _phone_fix_ecef(phone_fix)

        # 2. all-satellite WLS + velocity
        def wls_all():
            try:
                f = W.solve_wls(obs, weights=weights, clocks=clocks, initial_ecef=fx_ecef,
                                mask_deg=wls_mask_deg)
            except InsufficientSatellitesError as exc:
                raise _no_epoch(drops, exc) from None
            vel = None
            if {"prr_mps", *W.SV_VEL_COLS} <= set(obs.columns):
                try:
                    vel = W.solve_velocity(obs, f, weights="sigma" if "prr_sigma_mps" in obs else "equal")
                except InsufficientSatellitesError:
                    vel = None
            return f, vel

        f_all, vel = st.run("wls_all", wls_all)
        _unsolved_stage(drops, obs, f_all, wls_mask_deg)
        for msg in FL.drop_warnings(drops, int(f_all.attrs.get("n_solved", 0))):
            warnings.warn(msg, MeasurementsDroppedWarning, stacklevel=2)
        m_all = W.session_mean(f_all)

        # report CRS (needs the DSM grid or the position)
        dsm_crs = None
        if dsm is not None:
            from gisvis.horizon.sweep import load_dsm

            dsm_arr, dsm_grid = load_dsm(dsm)
            dsm = (dsm_arr, dsm_grid)
            dsm_crs = dsm_grid.crs
            if dsm_crs is None:
                raise CRSError("the DSM has no CRS; the sky mask and the report need a projected CRS")
        rcrs = report_crs(dsm_crs, output_crs, m_all["lon_deg"], m_all["lat_deg"])
        if truth_crs is None:
            _check_point(truth, rcrs, "truth (--truth, in the report CRS: give --truth-crs)")
        if initial_crs is None and dsm_crs is not None:
            _check_point(init, dsm_crs, "initial point (--initial, in the DSM's CRS)", dsm_grid)

        # 4. initial position
        def initial_position():
            source = init
            if init == "fix":
                if fx_ecef is None:
                    warnings.warn("initial='fix' but the log has no usable Fix record; using the "
                                  "all-satellite WLS session mean", GisvisWarning, stacklevel=3)
                    source = "wls"
                else:
                    from gisvis.geo import ecef_to_geodetic

                    lat, lon, h = (float(np.asarray(v)) for v in ecef_to_geodetic(*fx_ecef))
                    x, y = _map_xy(lat, lon, rcrs)
                    return {"source": fx_source or "fix", "x_m": x, "y_m": y, "h_m": h, "lat_deg": lat,
                            "lon_deg": lon}
            if source == "wls":
                x, y = _map_xy(m_all["lat_deg"], m_all["lon_deg"], rcrs)
                return {"source": f"wls mean (n={m_all['n_epochs']})", "x_m": x, "y_m": y,
                        "h_m": m_all["h_m"], "lat_deg": m_all["lat_deg"], "lon_deg": m_all["lon_deg"]}
            from gisvis.grid import to_crs

            icrs = to_crs(initial_crs) if initial_crs is not None else dsm_crs
            if icrs is None:
                raise ParameterError("an (x, y) initial point without a DSM needs initial_crs")
            lon, lat = transform_xy(*init, icrs, "EPSG:4326")
            # In the report CRS already (the usual case): the point as given, not a round trip.
            x, y = (float(v) for v in init) if icrs.equals(rcrs) else \
                (float(v) for v in transform_xy(*init, icrs, rcrs))
            return {"source": "given", "x_m": x, "y_m": y, "h_m": m_all["h_m"], "lat_deg": float(lat),
                    "lon_deg": float(lon)}

        ini = st.run("initial", initial_position)
        # A given point takes its height from the DSM (the sky-mask observer), so run_method
        # derives its ECEF from the mask; the others carry their own height.
        ecef = None if ini["source"] == "given" and dsm is not None else \
            _to_ecef_from_map(ini["x_m"], ini["y_m"], ini["h_m"], rcrs)

        # 3, 5, 6. the method: classification, sky mask + Table 1, selected WLS
        try:
            meth = run_method(obs, dsm=dsm, initial_xy=(ini["x_m"], ini["y_m"]), initial_ecef=ecef,
                              fixes_all=f_all, mask_deg=mask_deg, corr_min=corr_min, drift=drift,
                              weights=weights, clocks=clocks, selected_clocks=selected_clocks,
                              observer_height_m=observer_height_m, step_deg=step_deg,
                              max_distance_m=max_distance_m, mode=mode,
                              uncertainty_radius_m=uncertainty_radius_m, station_id=station_id)
        except CoverageError as exc:
            raise type(exc)(f"initial position ({ini['source']}) at x={ini['x_m']:.2f}, "
                            f"y={ini['y_m']:.2f} cannot carry a sky mask: {exc}") from None
        st.add(meth.timings, meth.cpu_timings, ("classify", "skymask", "selected"))
        classes, series, isb = meth.classes, meth.prc, meth.isb_m
        mask, pred, pred_sv, combined, umask = (meth.skymask, meth.prediction, meth.prediction_sv,
                                                meth.combined, meth.uncertain_skymask)
        if mask is not None:
            # The station: the sky-mask observer (its height from the DSM + eye height).
            station = {"station_id": station_id, "x_m": float(mask.observer[0]),
                       "y_m": float(mask.observer[1]), "z_m": float(mask.observer[2])}
            if ini["source"] == "given":
                ini["h_m"] = float(mask.observer[2])  # DSM heights taken as ellipsoidal
        else:
            station = {"station_id": station_id, "x_m": ini["x_m"], "y_m": ini["y_m"], "z_m": ini["h_m"]}
        if ecef is None:  # the given point, now with its DSM height
            ecef = _to_ecef_from_map(ini["x_m"], ini["y_m"], ini["h_m"], rcrs)
        ini.update(x_ecef_m=float(ecef[0]), y_ecef_m=float(ecef[1]), z_ecef_m=float(ecef[2]))
        f_sel = meth.fixes_selected

        # 7. means, errors, accuracy
        def accuracy():
            fixes = {"wls_all": f_all, "selected": f_sel}
            means, errs = {}, {}
            txyh = None
            if truth is not None:
                txyh = truth_point(truth, truth_crs if truth_crs is not None else rcrs, rcrs)
                _check_truth_near(txyh, truth, m_all, rcrs)
            for k, f in fixes.items():
                if f is None:
                    means[k] = errs[k] = None
                    continue
                mm = dict(W.session_mean(f))
                mm["x_m"], mm["y_m"] = _map_xy(mm["lat_deg"], mm["lon_deg"], rcrs)
                ok = np.isfinite(f["x_ecef_m"].to_numpy(float))
                mm["n_sats_median"] = float(np.median(f["n_sats"].to_numpy()[ok])) if ok.any() else np.nan
                means[k] = mm
                errs[k] = fix_errors(f, txyh, rcrs) if txyh is not None else None
            rep = None
            if truth is not None:
                rep = accuracy_report(fixes, truth, truth_crs=truth_crs if truth_crs is not None else rcrs,
                                      crs=rcrs)
            return fixes, means, errs, txyh, rep

        fixes, means, errs, txyh, rep = st.run("accuracy", accuracy)
    except BaseException:
        if own:
            st.close()
        raise

    sv_tab = _sv_table(classes, combined, pred_sv)
    if combined is not None:
        ftab = final_table(combined)
    else:
        ftab = final_table(pd.DataFrame({"sv": classes["sv"], "final": np.where(
            classes["signal_visible"].to_numpy(bool), "selected", "excluded")}))
    counts = {"n_epochs": n_epochs}
    for k, f in fixes.items():
        counts[f"{k}_solved"] = int(f.attrs.get("n_solved", 0)) if f is not None else 0
        counts[f"{k}_skipped"] = int(f.attrs.get("n_skipped", 0)) if f is not None else n_epochs
        counts[f"{k}_outliers"] = int(f.attrs.get("n_outliers", 0)) if f is not None else 0
    f_sel_ = fixes.get("selected")
    counts["selected_sats_no_isb"] = int(f_sel_.attrs.get("n_sats_no_isb", 0)) if f_sel_ is not None else 0
    params = dict(_params or {})
    params.update({
        "dsm": params.get("dsm", dsm_name),
        "initial": init if isinstance(init, str) else list(init),
        "initial_crs": None if initial_crs is None else str(initial_crs),
        "truth": None if truth is None else [float(v) for v in truth],
        "truth_crs": None if truth_crs is None else str(truth_crs), "crs": rcrs.to_string(),
        "mask_deg": float(mask_deg), "corr_min": float(corr_min), "observer_height_m": float(observer_height_m),
        "uncertainty_radius_m": None if uncertainty_radius_m is None else float(uncertainty_radius_m),
        "step_deg": float(step_deg), "max_distance_m": float(max_distance_m), "mode": mode,
        "weights": weights, "drift": drift, "clocks": clocks, "selected_clocks": selected_clocks,
        "station_id": station_id,
        "track_step_s": None if track_step_s is None else float(track_step_s),
        "wls_mask_deg": float(wls_mask_deg),
    })
    for k, v in tfilters.items():
        params.setdefault(k, FL.json_value(v))
    res = PositionResult(obs=obs, fixes=fixes, means=means, errors=errs, velocity=vel, characteristics=classes,
                         prc=series, skymask=mask, prediction=pred, prediction_sv=pred_sv, combined=combined,
                         sv_table=sv_tab, final_table=ftab, accuracy=rep, initial=ini, station=station,
                         truth=txyh, crs=rcrs, counts=counts, params=params, inputs=inputs, timings=st.t,
                         cpu_timings=st.cpu, isb_m=None if isb is None else isb.to_json(),
                         uncertain_skymask=umask, drop_report=drops)
    try:
        if output is not None:
            from gisvis.pipelines.position_layers import write_position_outputs

            res.outputs = st.run("write", write_position_outputs, res, output, overwrite=overwrite,
                                 track_step_s=track_step_s)
    finally:
        if own:
            st.close()
    return res


# --------------------------------------------------------------------------- log driver

def run_position(log, *, nav=None, sp3=None, clk=None, dsm=None, initial="fix", initial_crs=None, truth=None,
                 truth_crs=None, mask_deg: float = 15.0, corr_min: float = 0.4, observer_height_m: float = 1.5,
                 step_deg: float = 1.0, max_distance_m: float = 300.0, mode: str = "sector",
                 weights: str | None = None, drift: str = "median", output=None, overwrite: bool = False,
                 quiet: bool = False, output_crs=None, clocks: str | None = None,
                 station_id: str | None = None, track_step_s: float | None = 10.0,
                 selected_clocks: str = "held-isb", uncertainty_radius_m: float | None = None,
                 wls_mask_deg: float = 0.0, max_bias_sigma_ns: float = 1e7,
                 max_sv_time_sigma_ns: float = 500.0, max_time_offset_ns: float = 1e9,
                 min_pseudorange_m: float = 1.0e7, max_pseudorange_m: float = 4.5e7,
                 min_cn0_dbhz: float = 0.0, drop_multipath: bool = False, check_state: bool = True,
                 on_bad_lines: str = "error") -> PositionResult:
    """Position a static phone session: all-satellite WLS and the shadow-matching selection.

    Parameters
    ----------
    log : path-like, AndroidLog or pandas.DataFrame
        GnssLogger raw log (plain or gzip), RINEX 3 observation file, or a GSDC
        ``device_gnss.csv`` (2022 / 2023; 2021 ``*_derived.csv`` too), whose satellite
        states are used instead of navigation files
        (:func:`gisvis.gnss.gsdc.gsdc_observables`).
    nav, sp3, clk : path-like or list of them, optional
        Broadcast navigation / precise orbit / clock files
        (:func:`gisvis.gnss.observables.compute_observables`; ``nav`` or
        ``sp3`` is needed).
    dsm : path-like or (ndarray, Grid), optional
        Surface model (projected CRS); without it only ``"wls_all"`` and the
        signal classification are computed.
    initial : {"fix", "wls"} or (x, y), default "fix"
    initial_crs : CRS-like, optional
        CRS of an ``(x, y)`` initial point; default the DSM's.
    truth : (x, y) or (x, y, h), optional
        Truth point (e.g. VRS / total station) in ``truth_crs``.
    truth_crs : CRS-like, optional
        Default the report CRS (the DSM's).
    mask_deg : float, default 15
    corr_min : float, default 0.4
    observer_height_m : float, default 1.5
    step_deg : float, default 1
    max_distance_m : float, default 300
    mode : {"ray", "sector"}, default "sector"
    weights : {"sigma", "cn0_el", "equal"}, optional
        WLS weights.  Default (None): ``"sigma"`` for a GnssLogger log or RINEX
        file; for a GSDC table ``"cn0_el"`` where it has C/N0 and elevations
        (2022 / 2023), else ``"sigma"`` (:func:`gisvis.gnss.gsdc.gsdc_wls_defaults`
        says why).  The choice is in ``params["weights"]``.
    drift : {"median", "velocity", "none"}, default "median"
    output : path-like, optional
        ``OUT.gpkg`` (layers in the report CRS) plus ``OUT.geojson`` (WGS 84)
        and ``OUT.json`` (summary), written atomically by
        :func:`gisvis.pipelines.position_layers.write_position_outputs`.
    overwrite : bool, default False
    quiet : bool, default False
        No progress bar.
    output_crs : CRS-like, optional
        CRS of the report and the map layers (default the DSM's, else the
        UTM zone; module docstring).  Not ``crs``: elsewhere that names the
        CRS of an input.
    clocks : {"constellation", "signal", "single"}, optional
        Receiver clocks of the WLS.  Default (None): ``"constellation"`` for a
        GnssLogger log or RINEX file, ``"single"`` for a GSDC table (its
        ``IsrbMeters`` already removed the inter-signal biases).
    selected_clocks : {"held-isb", "constellation"}, default "held-isb"
        Clock model of the selected solution: inter-system biases from the
        all-satellite WLS held fixed, or one clock per constellation
        estimated from the selected satellites alone (module docstring).
    uncertainty_radius_m : float, optional
        Uncertainty-aware labelling over this error radius (m); see
        :func:`run_position_table`.
    station_id : str, optional
        Default: the log file's stem (``"station"`` for tables).
    track_step_s : float or None, default 10
        Thinning of the satellite tracks in the outputs (see
        :func:`run_position_table`); None keeps a point per epoch.
    wls_mask_deg : float, default 0
        Elevation mask of the all-satellite WLS, deg.
    max_bias_sigma_ns, max_sv_time_sigma_ns, max_time_offset_ns, min_pseudorange_m, max_pseudorange_m, min_cn0_dbhz, drop_multipath, check_state
        The measurement filters (:func:`gisvis.gnss.readers.android.read_android`,
        defaults :data:`gisvis.gnss.filters.FILTER_DEFAULTS`).  What each removed
        is in :attr:`PositionResult.drop_report` and ``OUT.json``; a loss of
        more than 20 % of the log's epochs, or of a whole constellation, warns
        (:class:`~gisvis.errors.MeasurementsDroppedWarning`) with the filter and
        its flag.
    on_bad_lines : {"error", "skip"}, default "error"
        A truncated or corrupt log line: an error naming file and line, or
        skipped and counted (``drop_report["bad_lines_skipped"]``).

    Returns
    -------
    PositionResult

    Raises
    ------
    InputNotFoundError, InputFormatError, EmptyInputError, EphemerisError
        Unreadable log / products, no usable ephemeris.
    ParameterError, InsufficientSatellitesError, CoverageError, CRSError
        See :func:`run_position_table`.
    OutputExistsError, OutputWriteError
        An output exists without ``overwrite``, or cannot be written
        (checked before any work).
    """
    from gisvis.gnss.observables import compute_observables
    from gisvis.method.run import check_options

    from gisvis.pipelines.position_layers import _check_track_step

    from gisvis._validate import finite

    init = _parse_initial(initial)
    finite("wls_mask_deg", wls_mask_deg)
    _check_point(truth, truth_crs, "truth (--truth in --truth-crs)")
    _check_point(init, initial_crs, "initial point (--initial in --initial-crs)")
    # before reading the log: run_method's option checks (run_position_table repeats them)
    check_options(mask_deg=mask_deg, corr_min=corr_min, observer_height_m=observer_height_m,
                  selected_clocks=selected_clocks, mode=mode, uncertainty_radius_m=uncertainty_radius_m,
                  dsm=dsm)
    _check_track_step(track_step_s)
    if output is not None:
        from gisvis.pipelines.position_layers import check_position_outputs

        check_position_outputs(output, overwrite)
    if station_id is None:
        station_id = Path(str(log)).name.split(".")[0] if isinstance(log, (str, Path)) else "station"
        if station_id in ("gnss_log", "device_gnss", "") and isinstance(log, (str, Path)):
            station_id = Path(str(log)).resolve().parent.name or "station"
    st = _Stages(STAGES, quiet)
    filters = {"max_bias_sigma_ns": max_bias_sigma_ns, "max_sv_time_sigma_ns": max_sv_time_sigma_ns,
               "max_time_offset_ns": max_time_offset_ns, "min_pseudorange_m": min_pseudorange_m,
               "max_pseudorange_m": max_pseudorange_m, "min_cn0_dbhz": min_cn0_dbhz,
               "drop_multipath": drop_multipath}
    try:
        from gisvis.gnss.gsdc import gsdc_observables, gsdc_wls_defaults, is_gsdc_table

        if is_gsdc_table(log):  # a GSDC device_gnss.csv carries Google's satellite states
            if nav or sp3 or clk:
                warnings.warn(f"{log}: a GSDC table carries its own satellite states; the "
                              "nav/sp3/clk files are not used", GisvisWarning, stacklevel=2)
            obs = st.run("observables", gsdc_observables, log)
            auto = gsdc_wls_defaults(obs.table)  # weights / clocks when the caller names none
        else:
            auto = {"weights": "sigma", "clocks": "constellation"}  # the paper's model
            # compute_observables reads plain and gzip logs itself (by content).
            obs = st.run("observables", compute_observables, log, nav=nav, sp3=sp3, clk=clk,
                         receiver="auto", check_state=check_state, on_bad_lines=on_bad_lines,
                         **filters)
        # initial="fix": the mean of the log's own Fix records (None without any), the same
        # mean compute_observables took as its receiver.
        phone_fix = _phone_fix_ecef(obs.fix)[0] if obs.fix is not None else None
        inputs = [p for p in obs.inputs if Path(p).is_file()]
        source = obs.source
        if isinstance(log, (str, Path)) and Path(log).is_file() and str(Path(log)) not in inputs:
            inputs.insert(0, str(log))
            source = str(log)
        params = {"log": source, "nav": obs.params.get("nav"), "sp3": obs.params.get("sp3"),
                  "clk": obs.params.get("clk"), "dsm": str(dsm) if isinstance(dsm, (str, Path)) else
                  (None if dsm is None else "<array>"), "receiver_source": obs.receiver_source,
                  "ephemeris_summary": obs.ephemeris_summary(),
                  "check_state": bool(check_state), "on_bad_lines": on_bad_lines}
        return run_position_table(obs.table, dsm=dsm, initial=init, initial_crs=initial_crs, phone_fix=phone_fix,
                                  truth=truth, truth_crs=truth_crs, output_crs=output_crs, mask_deg=mask_deg,
                                  corr_min=corr_min, observer_height_m=observer_height_m, step_deg=step_deg,
                                  max_distance_m=max_distance_m, mode=mode,
                                  weights=auto["weights"] if weights is None else weights, drift=drift,
                                  clocks=auto["clocks"] if clocks is None else clocks, station_id=station_id, output=output, overwrite=overwrite,
                                  quiet=True, track_step_s=track_step_s, selected_clocks=selected_clocks,
                                  uncertainty_radius_m=uncertainty_radius_m, wls_mask_deg=wls_mask_deg,
                                  **filters, _stages=st, _params=params, _inputs=inputs,
                                  _drop_report=obs.drop_report)
    finally:
        st.close()
