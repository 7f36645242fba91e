"""Sky-mask visibility prediction: satellite elevation/azimuth per epoch vs a station's horizon.

Layer 5 (the method), paper section 2.4.  :func:`predict_visibility` is the one implementation of the paper's "visible
satellite by sky mask method" (Tables 6, 10, 14): per epoch, a satellite is
predicted visible when its elevation is above the mask elevation at its
azimuth (:meth:`gisvis.skymask.SkyMask.is_visible`, margin ``el - mask``,
wrap-around interpolation); per satellite, the session is summarised and
classed ``"visible"`` / ``"invisible"``.

* One prediction per (epoch, satellite): the rows of a measurement table hold
  one row per signal, whose directions agree to < 1e-6 deg, so the first row
  with a finite elevation and azimuth is used.
* No guessing: an epoch whose satellite has no elevation/azimuth (no valid
  ephemeris, or no receiver position) or whose azimuth falls where the mask is
  unknown (NaN) gets ``pred_visible`` = NA and ``margin_deg`` NaN; it is counted
  (``n_no_geometry``, ``n_mask_unknown``) and left out of the session class.
* North: satellite azimuths are clockwise from **true** north.  A mask computed
  with ``params["north"] == "grid"`` (the horizon default) in a projected CRS
  has grid azimuths, so the satellite azimuth is turned into a grid azimuth by
  adding the grid bearing of true north at the station (the meridian
  convergence; about +0.8 deg at Delft in RD New).  ``correct_north=False``
  skips this.
* Session class (``rule=``): ``"majority"`` (default) -- visible when at least
  ``min_fraction`` (0.5; a tie counts as visible) of the predicted epochs are
  visible; ``"mean"`` -- visible when the mean margin over the predicted epochs
  is > 0.  A satellite without any predicted epoch is ``"unknown"``.

:func:`predict_from_skymask` gives the per-satellite table in the columns that
:func:`gisvis.method.combine.combine_with_skymask` (Table 1) takes.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from gisvis._validate import in_range, one_of
from gisvis.errors import ParameterError
from gisvis.gnss.signals import sort_by_sv

__all__ = ["predict_visibility", "predict_from_skymask", "write_visibility", "true_north_grid_bearing_deg",
           "RULES"]

RULES = ("majority", "mean")


def true_north_grid_bearing_deg(skymask) -> float:
    """Azimuth to add to a true-north azimuth to get the mask's azimuth (degrees).

    0 for true-north masks, masks without CRS or with a geographic CRS; else
    the grid bearing of true north at the observer, minus the meridian
    convergence (:func:`gisvis.geo.meridian_convergence`).
    """
    if skymask.params.get("north", "grid") == "true" or skymask.crs is None or skymask.crs.is_geographic:
        return 0.0
    from gisvis.geo import meridian_convergence

    x0, y0 = skymask.observer[:2]
    return -float(meridian_convergence(skymask.crs, [x0], [y0])[0])


def _circ_mean_deg(a):
    a = np.radians(np.asarray(a, float))
    return float(np.degrees(np.arctan2(np.sin(a).mean(), np.cos(a).mean())) % 360.0) if len(a) else np.nan


def predict_visibility(obs_table, skymask, *, interp="linear", rule="majority", min_fraction=0.5,
                       correct_north=True):
    """Predict satellite visibility per epoch and per satellite from a sky mask.

    Parameters
    ----------
    obs_table : pandas.DataFrame
        With ``gps_time_ns, sv, el_deg, az_deg`` (e.g.
        :attr:`gisvis.gnss.observables.Observables.table`); ``constellation``
        and ``epoch`` are carried along when present.
    skymask : gisvis.skymask.SkyMask
        The station's horizon.
    interp : {"linear", "nearest", "max"}, default "linear"
        Mask interpolation between azimuth samples (``"max"`` is conservative).
    rule : {"majority", "mean"}, default "majority"
        Session class rule (module docstring).
    min_fraction : float, default 0.5
        ``rule="majority"``: fraction of predicted epochs that must be visible.
    correct_north : bool, default True
        Turn true-north satellite azimuths into grid azimuths for grid-north
        masks (:func:`true_north_grid_bearing_deg`).

    Returns
    -------
    per_epoch : pandas.DataFrame
        One row per (epoch, satellite), ordered by time then satellite:
        ``gps_time_ns, [epoch], sv, constellation, el_deg, az_deg``
        (true north), ``mask_az_deg`` (azimuth in the mask's frame),
        ``mask_el_deg``, ``margin_deg`` (``el_deg - mask_el_deg``),
        ``pred_visible`` (nullable boolean: NA where unknown), ``station_id``.
    per_sv : pandas.DataFrame
        One row per satellite, ordered GPS, GLONASS, QZSS, BeiDou, Galileo:
        ``sv, constellation, n_epochs, n_predicted, n_no_geometry,
        n_mask_unknown, t_start_gps_ns, t_end_gps_ns, el_start_deg, el_end_deg,
        az_start_deg, az_end_deg, el_mean_deg, az_mean_deg`` (circular mean),
        ``margin_min_deg, margin_max_deg, margin_mean_deg, margin_median_deg,
        visible_fraction, pred_class`` (``"visible"``, ``"invisible"``,
        ``"unknown"``), ``station_id``.  Start/end/mean are over the epochs
        with geometry.

        Both frames' ``attrs`` hold ``interp, rule, min_fraction,
        north_offset_deg, station_id, n_no_geometry, n_mask_unknown``.

    Raises
    ------
    ParameterError
        Missing columns, bad ``rule``/``min_fraction``/``interp``, or a
        ``skymask`` without ``is_visible``.
    """
    if not isinstance(obs_table, pd.DataFrame):
        raise ParameterError(f"obs_table must be a pandas DataFrame, got {type(obs_table).__name__}")
    missing = [c for c in ("gps_time_ns", "sv", "el_deg", "az_deg") if c not in obs_table.columns]
    if missing:
        raise ParameterError(f"obs_table lacks column(s) {missing}; compute_observables adds el_deg/az_deg "
                             "(it needs a receiver position)")
    one_of("rule", rule, RULES)
    in_range("min_fraction", min_fraction, 0.0, 1.0, lo_open=True)
    if not hasattr(skymask, "is_visible"):
        raise ParameterError(f"skymask must be a SkyMask, got {type(skymask).__name__}")
    offset = true_north_grid_bearing_deg(skymask) if correct_north and hasattr(skymask, "params") else 0.0
    station = str(getattr(skymask, "station_id", "") or "")

    keep = ["gps_time_ns"] + (["epoch"] if "epoch" in obs_table.columns else []) + ["sv"]
    d = pd.DataFrame({c: obs_table[c].to_numpy() for c in keep})
    d["sv"] = d["sv"].astype(str)
    d["constellation"] = (obs_table["constellation"].astype(str).to_numpy() if "constellation" in obs_table
                          else d["sv"].str[:1].to_numpy())
    d["el_deg"] = obs_table["el_deg"].to_numpy(np.float64)
    d["az_deg"] = obs_table["az_deg"].to_numpy(np.float64)
    geo = np.isfinite(d["el_deg"].to_numpy()) & np.isfinite(d["az_deg"].to_numpy())
    d["_nogeo"] = ~geo
    # One row per (epoch, sv): prefer a row with geometry.
    d = d.sort_values(["gps_time_ns", "sv", "_nogeo"], kind="stable")
    d = d.drop_duplicates(["gps_time_ns", "sv"], keep="first").reset_index(drop=True)
    geo = ~d.pop("_nogeo").to_numpy()
    el = d["el_deg"].to_numpy()
    maz = np.mod(d["az_deg"].to_numpy() + offset, 360.0)
    vis = np.zeros(len(d), bool)
    margin = np.full(len(d), np.nan)
    if geo.any():
        v, m = skymask.is_visible(maz[geo], el[geo], interp=interp)
        vis[geo] = np.asarray(v, bool)
        margin[geo] = np.asarray(m, float)
    known = np.isfinite(margin)
    d["mask_az_deg"] = np.where(geo, maz, np.nan)
    d["mask_el_deg"] = np.where(known, el - margin, np.nan)
    d["margin_deg"] = margin
    d["pred_visible"] = pd.array(np.where(known, vis, False), dtype="boolean")
    d.loc[~known, "pred_visible"] = pd.NA
    d["station_id"] = station
    attrs = {"interp": interp, "rule": rule, "min_fraction": float(min_fraction), "north_offset_deg": offset,
             "station_id": station, "n_no_geometry": int((~geo).sum()),
             "n_mask_unknown": int((geo & ~known).sum())}
    d.attrs.update(attrs)

    per_sv = _summary(d, geo, known, vis, rule, min_fraction, station)
    per_sv.attrs.update(attrs)
    return d, per_sv


def predict_from_skymask(obs: pd.DataFrame, skymask, *, interp: str = "linear",
                         min_fraction: float = 0.5, rule: str = "majority",
                         correct_north: bool = False) -> pd.DataFrame:
    """Sky-mask prediction per satellite, in the columns :func:`gisvis.method.combine.combine_with_skymask` takes.

    A thin adapter over :func:`predict_visibility` (the one
    implementation): one prediction per (epoch, satellite), epochs whose
    direction or mask is unknown are left out (not counted as invisible), and
    a satellite without any predicted epoch is ``sky_visible`` NA (class
    ``"unknown"``; :func:`gisvis.method.combine.combine_with_skymask` treats it as not predicted
    visible, i.e. a candidate).

    Parameters
    ----------
    obs : pandas.DataFrame
        With ``sv, az_deg, el_deg`` per row; ``gps_time_ns`` groups the rows
        of one epoch (without it every row is its own epoch).
    skymask : gisvis.skymask.SkyMask
        Anything with ``is_visible(az_deg, el_deg, interp=) -> (visible, margin_deg)``.
    interp : {"linear", "nearest", "max"}, default "linear"
    min_fraction : float, default 0.5
        ``rule="majority"``: a satellite is predicted visible when at least
        this fraction of its predicted epochs is above the mask.
    rule : {"majority", "mean"}, default "majority"
        See :func:`predict_visibility`.
    correct_north : bool, default False
        False: ``az_deg`` is already in the mask's north reference (the
        callers of this function convert it, e.g. with
        :func:`gisvis.horizon.horizon_azimuth`).  True: ``az_deg`` is a true
        azimuth, turned into the mask's grid azimuth by the meridian
        convergence (:func:`true_north_grid_bearing_deg`).

    Returns
    -------
    pandas.DataFrame
        ``sv, sky_visible_frac`` (visible fraction of the predicted epochs),
        ``sky_margin_med_deg`` (median margin ``el - mask``), ``sky_visible``
        (nullable boolean), ``sky_class`` (``"visible" | "invisible" |
        "unknown"``), ``n_predicted``; satellites ordered as the paper's tables.
    """
    missing = [c for c in ("sv", "az_deg", "el_deg") if c not in obs.columns]
    if missing:
        raise ParameterError(f"predict_from_skymask: obs lacks column(s) {missing}")
    if "gps_time_ns" not in obs.columns:
        obs = obs.assign(gps_time_ns=np.arange(len(obs), dtype=np.int64))
    _, per_sv = predict_visibility(obs, skymask, interp=interp, rule=rule, min_fraction=min_fraction,
                                   correct_north=correct_north)
    cls = per_sv["pred_class"].to_numpy()
    out = pd.DataFrame({
        "sv": per_sv["sv"].astype(str).to_numpy(),
        "sky_visible_frac": per_sv["visible_fraction"].to_numpy(np.float64),
        "sky_margin_med_deg": per_sv["margin_median_deg"].to_numpy(np.float64),
        "sky_visible": pd.array(np.where(cls == "unknown", None, cls == "visible"), dtype="boolean"),
        "sky_class": cls,
        "n_predicted": per_sv["n_predicted"].to_numpy(np.int64),
    })
    out.attrs.update(per_sv.attrs)
    return sort_by_sv(out)


def _summary(d, geo, known, vis, rule, min_fraction, station):
    rows = []
    sv_all = d["sv"].to_numpy()
    codes, names = pd.factorize(sv_all)
    t = d["gps_time_ns"].to_numpy()
    el = d["el_deg"].to_numpy()
    az = d["az_deg"].to_numpy()
    mg = d["margin_deg"].to_numpy()
    cons = d["constellation"].to_numpy()
    for k, sv in enumerate(names):
        idx = np.flatnonzero(codes == k)  # time-ordered (d is sorted by time)
        g = idx[geo[idx]]
        p = idx[known[idx]]
        n_pred = len(p)
        frac = float(vis[p].mean()) if n_pred else np.nan
        mmean = float(mg[p].mean()) if n_pred else np.nan
        if not n_pred:
            cls = "unknown"
        elif rule == "majority":
            cls = "visible" if frac >= min_fraction else "invisible"
        else:
            cls = "visible" if mmean > 0 else "invisible"
        first, last = (g[0], g[-1]) if len(g) else (None, None)
        rows.append({
            "sv": sv, "constellation": cons[idx[0]], "n_epochs": len(idx), "n_predicted": n_pred,
            "n_no_geometry": int(len(idx) - len(g)), "n_mask_unknown": int(len(g) - n_pred),
            "t_start_gps_ns": int(t[idx[0]]), "t_end_gps_ns": int(t[idx[-1]]),
            "el_start_deg": el[first] if first is not None else np.nan,
            "el_end_deg": el[last] if last is not None else np.nan,
            "az_start_deg": az[first] if first is not None else np.nan,
            "az_end_deg": az[last] if last is not None else np.nan,
            "el_mean_deg": float(el[g].mean()) if len(g) else np.nan,
            "az_mean_deg": _circ_mean_deg(az[g]),
            "margin_min_deg": float(mg[p].min()) if n_pred else np.nan,
            "margin_max_deg": float(mg[p].max()) if n_pred else np.nan,
            "margin_mean_deg": mmean,
            "margin_median_deg": float(np.median(mg[p])) if n_pred else np.nan,
            "visible_fraction": frac, "pred_class": cls, "station_id": station,
        })
    cols = ["sv", "constellation", "n_epochs", "n_predicted", "n_no_geometry", "n_mask_unknown",
            "t_start_gps_ns", "t_end_gps_ns", "el_start_deg", "el_end_deg", "az_start_deg", "az_end_deg",
            "el_mean_deg", "az_mean_deg", "margin_min_deg", "margin_max_deg", "margin_mean_deg",
            "margin_median_deg", "visible_fraction", "pred_class", "station_id"]
    out = pd.DataFrame(rows, columns=cols)
    for c in ("n_epochs", "n_predicted", "n_no_geometry", "n_mask_unknown", "t_start_gps_ns", "t_end_gps_ns"):
        out[c] = out[c].astype(np.int64)
    return sort_by_sv(out)


def write_visibility(per_epoch, path, *, per_sv=None, summary_path=None, overwrite=False, params=None,
                     inputs=()):
    """Write :func:`predict_visibility` results as CSV with JSON provenance sidecars.

    Parameters
    ----------
    per_epoch : pandas.DataFrame
        Written to ``path`` (``pred_visible`` NA as an empty cell).
    path : path-like
        ``.csv``; the sidecar is ``<path>.json``.
    per_sv : pandas.DataFrame, optional
        Written to ``summary_path`` (default ``<stem>_sv.csv`` beside ``path``).
    summary_path : path-like, optional
    overwrite : bool, default False
    params : dict, optional
        Recorded in the provenance (with the frames' ``attrs``).
    inputs : iterable of path-like
        Input files recorded by name and SHA-256.

    Returns
    -------
    list of pathlib.Path
        The tables written.
    """
    import json
    from pathlib import Path

    from gisvis.io.table import write_csv
    from gisvis.provenance import atomic_output, check_output, provenance

    path = Path(path)
    if path.suffix.lower() != ".csv":
        raise ParameterError(f"{path}: visibility predictions are written as .csv")
    targets = [(per_epoch, path)]
    if per_sv is not None:
        sp = Path(summary_path) if summary_path is not None else path.with_name(path.stem + "_sv.csv")
        if sp.suffix.lower() != ".csv":
            raise ParameterError(f"{sp}: the per-satellite summary is written as .csv")
        targets.append((per_sv, sp))
    for _, p in targets:  # fail before writing anything
        check_output(p, overwrite)
        check_output(Path(str(p) + ".json"), overwrite)
    rec = provenance({**(params or {}), **{k: v for k, v in per_epoch.attrs.items()}}, list(inputs))
    for df, p in targets:  # the sidecar lands only once its table has
        with atomic_output(Path(str(p) + ".json"), overwrite) as stmp:
            stmp.write_text(json.dumps(rec, indent=1, sort_keys=True, default=str))
            write_csv(df, p, overwrite=overwrite)
    return [p for _, p in targets]
