"""Map layers and files of a positioning session (``gisvis position`` outputs).

One session writes three files beside each other, all or nothing
(:func:`write_position_outputs`, through the vector writer :mod:`gisvis.io.vector`;
each file is atomic, the summary last, so a session whose ``OUT.json`` exists is
complete):

``OUT.gpkg`` -- GeoPackage in the report CRS (the DSM's projected CRS), with
provenance (software, parameters, input hashes) in its metadata tables
(:func:`gisvis.io.vector.read_gpkg_provenance` reads it) and a QGIS default
style for every layer in ``layer_styles``:

* ``station`` -- Point Z: the sky-mask observer (DSM surface + eye height;
  the sky-mask station attributes ``svf, step_deg, ...``), or the initial
  position without a DSM;
* ``truth`` -- Point (Z when given): the truth point (only with a truth);
* ``initial_position`` -- Point: ``source, x_m, y_m, h_m, lat_deg, lon_deg``;
* ``fixes`` -- Point per solved epoch and solution: ``solution``
  (``"wls_all"``/``"selected"``), ``gps_time_ns, time_utc, lat_deg,
  lon_deg, h_m, x_m, y_m, n_sats, hdop, pdop, status`` and, with a truth,
  ``err_2d_m, dh_m``, ``outlier`` (left out of the session mean);
* ``means`` -- Point per solution: the session mean, ``n_epochs,
  n_sats_median`` and, with a truth, ``dx_m, dy_m, dd_m, dh_m,
  rate_pct``;
* ``error_vectors`` -- LineString from the truth to each session mean
  (``kind="mean"``) and, with ``epoch_vectors=True``, to each epoch's fix
  (``kind="epoch"``); only with a truth;
* ``skymask_footprint, skymask_glyph, skyline, barrier_points`` -- the sky
  mask (:meth:`gisvis.skymask.SkyMask.to_geodataframes`), only with a DSM;
* ``uskymask_footprint, uskymask_glyph, uskymask_region`` -- inner, outer
  and band polygons of the uncertainty-aware masks and the error region
  (:meth:`gisvis.method.uncertainty.UncertainSkyMask.to_geodataframes`), only with
  ``uncertainty_radius_m``;
* ``satellites`` -- Point per satellite track sample on the sky glyph around
  the station (one every ``track_step_s`` = 10 s per satellite plus the last
  point of each track by default; ``track_step_s=None`` keeps every epoch),
  the projection of :meth:`gisvis.skymask.SkyMask.glyph`:
  ``r = glyph_scale_m (90 - el) / 90`` (el clipped to [0, 90]),
  ``x = x0 + r sin(a)``, ``y = y0 + r cos(a)`` with ``a = map_az_deg`` the
  satellite's azimuth turned to grid north (true azimuth + grid bearing of
  true north at the station), so the tracks plot on the glyph.  Attributes
  ``sv, gps_time_ns, time_utc, az_deg`` (true), ``map_az_deg, el_deg,
  r_m, sky_class, sig_class, sig_reason, corr, final_class,
  final_reason``;
* ``classification`` -- non-spatial, the paper's Tables 17/19/21 layout
  (``GPS, GLO, QZS, BDS, GAL`` columns of selected satellites; without a
  DSM the signal-visible ones);
* ``sv_classes`` -- non-spatial, one row per satellite (the classification
  fields of ``satellites`` plus ``el_deg, prc_std_mps, cn0_std_dbhz,
  category``);
* ``accuracy`` -- non-spatial, Tables 18/20/22: rows ``truth``,
  ``wls_all``, ``selected`` with ``x_m, y_m, h_m, dx_m, dy_m, dd_m, dh_m,
  err_2d_median_m, err_2d_rms_m, err_2d_p95_m, n_epochs, rate_pct``
  (without a truth only the means).

``OUT.geojson`` -- one RFC 7946 FeatureCollection in WGS 84 lon/lat of every
spatial layer above; each feature has a ``layer`` property naming its layer
(null attributes are left out), and the collection its ``name`` (``OUT``) and a
foreign member ``gisvis`` with the provenance.

``OUT.json`` -- the summary (:func:`summary_dict`).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pandas as pd

from gisvis._validate import positive
from gisvis.errors import ParameterError

__all__ = ["output_paths", "check_position_outputs", "position_layers", "summary_dict", "check_finite_json",
           "write_position_outputs", "SPATIAL_LAYERS", "TABLE_LAYERS", "FORMAT", "DEFAULT_TRACK_STEP_S"]

FORMAT = "gisvis-position"
SPATIAL_LAYERS = ("station", "truth", "initial_position", "fixes", "means", "error_vectors", "skymask_footprint",
                  "skymask_glyph", "skyline", "barrier_points", "uskymask_footprint", "uskymask_glyph",
                  "uskymask_region", "satellites")
_USKY_LAYERS = ("uskymask_footprint", "uskymask_glyph", "uskymask_region")
TABLE_LAYERS = ("classification", "sv_classes", "accuracy")
_SKY_LAYERS = ("skymask_footprint", "skymask_glyph", "skyline", "barrier_points")
#: Default thinning of the satellite tracks (seconds between points of a track).
DEFAULT_TRACK_STEP_S = 10.0


def _check_track_step(track_step_s):
    positive("track_step_s", track_step_s, allow_none=True)


def output_paths(output) -> dict:
    """``OUT.gpkg`` -> ``{"gpkg": OUT.gpkg, "geojson": OUT.geojson, "json": OUT.json}``."""
    p = Path(output)
    if p.suffix.lower() != ".gpkg":
        raise ParameterError(f"{p}: the position output must be a .gpkg file (a .geojson and a .json "
                             "summary are written beside it)")
    return {"gpkg": p, "geojson": p.with_suffix(".geojson"), "json": p.with_suffix(".json")}


def check_position_outputs(output, overwrite: bool = False) -> dict:
    """Fail early when an output exists (without ``overwrite``) or cannot be written."""
    from gisvis.provenance import check_output

    paths = output_paths(output)
    for p in paths.values():
        check_output(p, overwrite)
    return paths


def _utc_iso(gps_time_ns):
    """GPS ns -> ISO 8601 UTC text with milliseconds (``2023-05-01T10:00:00.000Z``)."""
    from gisvis.gnss.timesys import gps_to_utc_s

    t = np.asarray(gps_time_ns, dtype=np.int64)
    whole = t // 1_000_000_000
    utc = np.asarray(gps_to_utc_s(whole.astype(np.float64)), dtype=np.int64)
    ns = utc * 1_000_000_000 + (t - whole * 1_000_000_000)
    ts = (np.datetime64("1980-01-06", "ns") + ns.astype("timedelta64[ns]")).astype("datetime64[ms]")
    return np.char.add(np.datetime_as_string(ts, unit="ms"), "Z").astype(object)


def _grid_bearing_deg(result) -> float:
    """Grid bearing of true north at the station (what turns a true azimuth into a map one)."""
    if result.prediction is not None:
        return float(result.prediction.attrs.get("north_offset_deg", 0.0))
    from gisvis.geo import meridian_convergence

    return -float(meridian_convergence(result.crs, result.station["x_m"], result.station["y_m"])[0])


def _nan_none(v):
    if v is None:
        return None
    if isinstance(v, (np.floating, float)):
        return None if not math.isfinite(float(v)) else float(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


def _thin_tracks(t_ns, sv_code, step_s):
    """Row mask thinning satellite tracks (rows sorted by satellite, then time).

    Per satellite: the first point of each ``step_s`` window from the session start, and the
    last point of its track.  Times are shifted by half the median epoch interval first, so a
    receiver clock jitter never puts two epochs of a 1 Hz log in one 1 s window.
    """
    n = len(t_ns)
    if step_s is None or n == 0:
        return np.ones(n, bool)
    ep = np.unique(t_ns)
    dt = np.diff(ep)
    half = int(np.median(dt[dt > 0]) // 2) if (dt > 0).any() else 0
    win = (t_ns - ep[0] + half) // max(int(round(step_s * 1e9)), 1)
    new_sv = np.ones(n, bool)
    new_sv[1:] = sv_code[1:] != sv_code[:-1]
    keep = new_sv.copy()
    keep[1:] |= win[1:] != win[:-1]
    keep[:-1] |= new_sv[1:]          # the last point of each track
    keep[-1] = True
    return keep


def _satellites(result, scale_m, track_step_s=None):
    import geopandas as gpd
    import shapely

    obs = result.obs
    t = obs["gps_time_ns"].to_numpy(np.int64)
    code, names = pd.factorize(obs["sv"].astype(str), sort=True)
    names = np.append(np.asarray(names, dtype=object), np.nan)   # a missing name sorts last
    code = np.where(code < 0, len(names) - 1, code)
    az = obs["az_deg"].to_numpy(np.float64) if "az_deg" in obs else np.full(len(obs), np.nan)
    el = obs["el_deg"].to_numpy(np.float64) if "el_deg" in obs else np.full(len(obs), np.nan)
    rows = np.flatnonzero(np.isfinite(az) & np.isfinite(el))
    # First row of each (epoch, satellite), then sorted by satellite and time (stable).
    key = code[rows].astype(np.int64) * (int(t.max() - t.min()) + 1) + (t[rows] - t.min())
    _, first = np.unique(key, return_index=True)           # unique keys come out sorted
    rows = rows[np.sort(first)]
    rows = rows[np.lexsort((t[rows], code[rows]))]
    rows = rows[_thin_tracks(t[rows], code[rows], track_step_s)]
    d = pd.DataFrame({"gps_time_ns": t[rows], "sv": names[code[rows]],
                      "az_deg": az[rows], "el_deg": el[rows]})
    d["map_az_deg"] = np.mod(d["az_deg"].to_numpy() + _grid_bearing_deg(result), 360.0)
    r = scale_m * (90.0 - np.clip(d["el_deg"].to_numpy(), 0.0, 90.0)) / 90.0
    a = np.radians(d["map_az_deg"].to_numpy())
    x0, y0 = result.station["x_m"], result.station["y_m"]
    d["r_m"] = r
    d.insert(1, "time_utc", _utc_iso(d["gps_time_ns"].to_numpy()))
    cls = result.sv_table.set_index("sv")
    for c in ("sky_class", "sig_class", "sig_reason", "corr", "final_class", "final_reason"):
        d[c] = cls[c].reindex(d["sv"]).to_numpy()
    geom = shapely.points(x0 + r * np.sin(a), y0 + r * np.cos(a))
    return gpd.GeoDataFrame(d, geometry=geom, crs=result.crs)


def position_layers(result, *, glyph_scale_m: float | None = None, epoch_vectors: bool = False,
                    track_step_s: float | None = DEFAULT_TRACK_STEP_S) -> dict:
    """The layers of a :class:`gisvis.pipelines.position.PositionResult` (module docstring).

    Parameters
    ----------
    result : PositionResult
    glyph_scale_m : float, optional
        Radius of the horizon circle of the sky glyph and the satellite
        tracks (default :data:`gisvis.skymask.DEFAULT_GLYPH_SCALE_M`).
    epoch_vectors : bool, default False
        Also one error vector per epoch fix.
    track_step_s : float or None, default 10
        Thinning of the ``satellites`` layer: per satellite, one point per
        ``track_step_s`` seconds (the first of each window from the session
        start) plus the last point of its track.  ``None`` keeps a point per
        epoch (as does ``1`` for a 1 Hz log).

    Returns
    -------
    dict
        Layer name -> GeoDataFrame (spatial, in ``result.crs``) or DataFrame
        (tables); layers that do not apply (no truth, no DSM) are absent.
    """
    import geopandas as gpd
    import shapely
    from shapely import LineString, Point

    from gisvis.skymask import DEFAULT_GLYPH_SCALE_M

    scale = positive("glyph_scale_m", DEFAULT_GLYPH_SCALE_M if glyph_scale_m is None else glyph_scale_m)
    _check_track_step(track_step_s)
    crs = result.crs
    out = {}
    st = result.station
    if result.skymask is not None:
        sky = result.skymask.to_geodataframes(scale_m=scale)
        stl = sky["station"].drop(columns=["crs_wkt"], errors="ignore")
        stl.insert(1, "x_m", st["x_m"])
        stl.insert(2, "y_m", st["y_m"])
        stl.insert(3, "z_m", st["z_m"])
        out["station"] = stl
    else:
        sky = None
        out["station"] = gpd.GeoDataFrame({"station_id": [st["station_id"]], "x_m": [st["x_m"]], "y_m": [st["y_m"]],
                                           "z_m": [st["z_m"]]},
                                          geometry=[Point(st["x_m"], st["y_m"], st["z_m"])], crs=crs)
    if result.truth is not None:
        tx, ty, th = result.truth
        g = Point(tx, ty, th) if math.isfinite(th) else Point(tx, ty)
        out["truth"] = gpd.GeoDataFrame({"x_m": [tx], "y_m": [ty], "h_m": [th]}, geometry=[g], crs=crs)
    ini = result.initial
    out["initial_position"] = gpd.GeoDataFrame(
        {k: [ini[k]] for k in ("source", "x_m", "y_m", "h_m", "lat_deg", "lon_deg")},
        geometry=[Point(ini["x_m"], ini["y_m"])], crs=crs)

    from gisvis.geo import transform_xy

    frames = []
    for name in ("wls_all", "selected"):
        f = result.fixes.get(name)
        if f is None:
            continue
        ok = np.isfinite(f["x_ecef_m"].to_numpy(float))
        ff = f.loc[ok]
        x, y = transform_xy(ff["lon_deg"].to_numpy(float), ff["lat_deg"].to_numpy(float),
                            "EPSG:4326", crs)
        d = pd.DataFrame({"solution": name, "gps_time_ns": ff["gps_time_ns"].to_numpy(np.int64),
                          "time_utc": _utc_iso(ff["gps_time_ns"].to_numpy()),
                          "lat_deg": ff["lat_deg"].to_numpy(float), "lon_deg": ff["lon_deg"].to_numpy(float),
                          "h_m": ff["h_m"].to_numpy(float), "x_m": np.asarray(x, float), "y_m": np.asarray(y, float),
                          "n_sats": ff["n_sats"].to_numpy(np.int64), "hdop": ff["hdop"].to_numpy(float),
                          "pdop": ff["pdop"].to_numpy(float), "status": ff["status"].astype(str).to_numpy()})
        # Outlier epochs stay visible on the map but are left out of the session means.
        d["outlier"] = (ff["outlier"].fillna(False).to_numpy(bool) if "outlier" in ff.columns
                        else np.zeros(len(ff), bool))
        e = result.errors.get(name)
        if e is not None:
            d["err_2d_m"] = e["dd_m"].to_numpy(float)[ok]
            d["dh_m"] = e["dh_m"].to_numpy(float)[ok]
        frames.append(d)
    fx = pd.concat(frames, ignore_index=True)
    out["fixes"] = gpd.GeoDataFrame(fx, geometry=shapely.points(fx["x_m"].to_numpy(), fx["y_m"].to_numpy()),
                                    crs=crs)

    rows, geoms = [], []
    acc = result.accuracy
    for name in ("wls_all", "selected"):
        m = result.means.get(name)
        if m is None:
            continue
        row = {"solution": name, "x_m": m["x_m"], "y_m": m["y_m"], "h_m": m["h_m"], "lat_deg": m["lat_deg"],
               "lon_deg": m["lon_deg"], "n_epochs": m["n_epochs"], "n_sats_median": m["n_sats_median"]}
        if acc is not None:
            row.update({k: float(acc.loc[name, k]) for k in ("dx_m", "dy_m", "dd_m", "dh_m")})
            row["rate_pct"] = float(acc.loc[name, "rate_of_improvement_pct"])
        rows.append(row)
        geoms.append(Point(m["x_m"], m["y_m"]))
    out["means"] = gpd.GeoDataFrame(pd.DataFrame(rows), geometry=geoms, crs=crs)

    if result.truth is not None:
        tx, ty, _ = result.truth
        vr, vg = [], []
        for row in rows:
            vr.append({"solution": row["solution"], "kind": "mean", "gps_time_ns": -1, "dx_m": row["dx_m"],
                       "dy_m": row["dy_m"], "dd_m": row["dd_m"]})
            vg.append(LineString([(tx, ty), (row["x_m"], row["y_m"])]))
        if epoch_vectors:
            for r in fx.itertuples():
                vr.append({"solution": r.solution, "kind": "epoch", "gps_time_ns": r.gps_time_ns,
                           "dx_m": r.x_m - tx, "dy_m": r.y_m - ty, "dd_m": r.err_2d_m})
                vg.append(LineString([(tx, ty), (r.x_m, r.y_m)]))
        out["error_vectors"] = gpd.GeoDataFrame(pd.DataFrame(vr), geometry=vg, crs=crs)
    if sky is not None:
        for k in _SKY_LAYERS:
            out[k] = sky[k]
    um = getattr(result, "uncertain_skymask", None)
    if um is not None:
        ug = um.to_geodataframes(scale_m=scale)
        for k in _USKY_LAYERS:
            g = ug[k][ug[k].geometry.notna()]  # an unbuildable band polygon is left out
            if len(g):
                out[k] = g
    out["satellites"] = _satellites(result, scale, track_step_s)

    out["classification"] = result.final_table.copy()
    out["sv_classes"] = result.sv_table.copy()
    arows = []
    if result.truth is not None:
        tx, ty, th = result.truth
        arows.append({"solution": "truth", "x_m": tx, "y_m": ty, "h_m": th})
    for name in ("wls_all", "selected"):
        m = result.means.get(name)
        if m is None:
            continue
        r = {"solution": name, "x_m": m["x_m"], "y_m": m["y_m"], "h_m": m["h_m"], "n_epochs": m["n_epochs"]}
        if acc is not None:
            r.update({k: float(acc.loc[name, k]) for k in ("dx_m", "dy_m", "dd_m", "dh_m")})
            r.update(err_2d_median_m=float(acc.loc[name, "median_m"]), err_2d_rms_m=float(acc.loc[name, "rms_m"]),
                     err_2d_p95_m=float(acc.loc[name, "p95_m"]),
                     rate_pct=float(acc.loc[name, "rate_of_improvement_pct"]))
        arows.append(r)
    cols = ["solution", "x_m", "y_m", "h_m", "dx_m", "dy_m", "dd_m", "dh_m", "err_2d_median_m", "err_2d_rms_m",
            "err_2d_p95_m", "n_epochs", "rate_pct"]
    a = pd.DataFrame(arows).reindex(columns=cols)
    a["n_epochs"] = a["n_epochs"].astype("Int64")
    out["accuracy"] = a
    return out


def check_finite_json(obj, what="summary", _path=""):
    """Fail before writing when a JSON record holds NaN or infinity (the key path is named).

    NaN is written as null on purpose where a value can be missing (:func:`_nan_none`);
    anything non-finite left is a result that went wrong (a truth in the wrong axis order,
    a diverged solution) and never reaches the file.

    Raises
    ------
    NonFiniteResultError
    """
    from gisvis.errors import NonFiniteResultError

    if isinstance(obj, dict):
        for k, v in obj.items():
            check_finite_json(v, what, f"{_path}.{k}" if _path else str(k))
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            check_finite_json(v, what, f"{_path}[{i}]")
    elif isinstance(obj, (float, np.floating)) and not np.isfinite(obj):
        raise NonFiniteResultError(f"{what}: {_path} is {float(obj)}; the result is not finite "
                                   "(a coordinate in the wrong order or CRS, or a diverged fix?)")


def summary_dict(result, outputs=None, provenance_record=None) -> dict:
    """The ``OUT.json`` summary of a session.

    Keys: ``format`` (``"gisvis-position"``), ``station_id``, ``crs``,
    ``station``, ``initial``, ``truth`` (or None), ``counts`` (epochs solved
    / skipped), ``classification`` (counts and the selected satellites),
    ``solutions`` -> ``wls_all`` / ``selected`` (None when absent) each with
    ``mean_lat_deg, mean_lon_deg, mean_h_m, mean_x_m, mean_y_m, n_epochs,
    n_sats_median`` and, with a truth, ``dx_m, dy_m, dd_m, dh_m,
    err_2d_median_m, err_2d_rms_m, err_2d_p95_m`` (``selected`` also
    ``rate_of_improvement_pct``), ``rate_of_improvement_pct`` (Eq. 7, or
    None), ``drop_report`` (what each measurement filter removed, per
    constellation: :mod:`gisvis.gnss.filters`), ``timings_s``, ``outputs``
    (file names) and ``provenance``.  NaN is written as null.
    """
    sols = {}
    acc = result.accuracy
    for name in ("wls_all", "selected"):
        m = result.means.get(name)
        if m is None:
            sols[name] = None
            continue
        s = {"mean_lat_deg": m["lat_deg"], "mean_lon_deg": m["lon_deg"], "mean_h_m": m["h_m"],
             "mean_x_m": m["x_m"], "mean_y_m": m["y_m"], "n_epochs": m["n_epochs"],
             "n_sats_median": m["n_sats_median"]}
        if acc is not None:
            s.update(dx_m=acc.loc[name, "dx_m"], dy_m=acc.loc[name, "dy_m"], dd_m=acc.loc[name, "dd_m"],
                     dh_m=acc.loc[name, "dh_m"], err_2d_median_m=acc.loc[name, "median_m"],
                     err_2d_rms_m=acc.loc[name, "rms_m"], err_2d_p95_m=acc.loc[name, "p95_m"])
            if name == "selected":
                s["rate_of_improvement_pct"] = acc.loc[name, "rate_of_improvement_pct"]
        sols[name] = {k: _nan_none(v) for k, v in s.items()}
    rate = None
    if acc is not None and "selected" in acc.index:
        rate = _nan_none(acc.loc["selected", "rate_of_improvement_pct"])
    svt = result.sv_table
    sel = svt.loc[svt["final_class"] == "selected", "sv"].tolist()
    cls = {"n_observed": int((svt["sig_class"] != "not observed").sum()),
           "n_signal_visible": int((svt["sig_class"] == "visible").sum()),
           "n_common": int((svt["category"] == "common").sum()),
           "n_candidates": int((svt["category"] == "candidate").sum()),
           "n_selected": len(sel) if result.combined is not None else None,
           "selected": sel if result.combined is not None else None,
           "signal_visible": svt.loc[svt["sig_class"] == "visible", "sv"].tolist()}
    tr = None
    if result.truth is not None:
        tr = {"x_m": result.truth[0], "y_m": result.truth[1], "h_m": _nan_none(result.truth[2])}
    rec = {
        "format": FORMAT, "version": 1, "station_id": result.station["station_id"],
        "crs": result.crs.to_string(),
        "station": {k: _nan_none(v) for k, v in result.station.items()},
        "initial": {k: _nan_none(v) for k, v in result.initial.items()},
        "truth": tr, "counts": result.counts, "classification": cls, "solutions": sols,
        "rate_of_improvement_pct": rate,
        "isb_m": getattr(result, "isb_m", None),
        "drop_report": getattr(result, "drop_report", None),
        "timings_s": {k: round(float(v), 6) for k, v in result.timings.items()},
    }
    if outputs is not None:
        rec["outputs"] = outputs
    if provenance_record is not None:
        rec["provenance"] = provenance_record
    return rec


def write_position_outputs(result, output, *, overwrite: bool = False, glyph_scale_m: float | None = None,
                           epoch_vectors: bool = False, track_step_s: float | None = DEFAULT_TRACK_STEP_S) -> dict:
    """Write ``OUT.gpkg``, ``OUT.geojson`` and ``OUT.json`` (module docstring), all or nothing.

    Every file is first written to a temporary name; the three are renamed
    into place only when all are complete, the summary last.  With
    ``overwrite`` an old summary is removed first, so an interrupted rewrite
    never looks complete.  The GeoJSON is built from the same GeoDataFrames as
    the GeoPackage; ``glyph_scale_m``, ``epoch_vectors`` and ``track_step_s``
    are those of :func:`position_layers`.

    Returns
    -------
    dict
        ``gpkg, geojson, json`` -> pathlib.Path.

    Raises
    ------
    ParameterError
        ``output`` does not end in ``.gpkg``.
    OutputExistsError, OutputWriteError
    """
    from gisvis.io.vector import geojson_text, gpkg_writer
    from gisvis.provenance import atomic_output, provenance

    paths = check_position_outputs(output, overwrite)
    layers = position_layers(result, glyph_scale_m=glyph_scale_m, epoch_vectors=epoch_vectors,
                             track_step_s=track_step_s)
    record = provenance(result.params, [p for p in result.inputs if Path(p).is_file()])
    record["format"] = FORMAT
    names = {k: p.name for k, p in paths.items()}
    summary = summary_dict(result, outputs=names, provenance_record=record)
    check_finite_json(summary, "OUT.json")
    text_json = json.dumps(summary, indent=1, sort_keys=True, allow_nan=False, default=_nan_none)
    text_geojson = geojson_text({n: layers[n] for n in SPATIAL_LAYERS if n in layers},
                                name=paths["geojson"].stem, provenance_record=record,
                                drop_columns=("params_json",))
    if overwrite and paths["json"].exists():
        os.unlink(paths["json"])
    # Nested: renamed innermost first -> gpkg, geojson, then the summary.
    with atomic_output(paths["json"], overwrite) as tj:
        with atomic_output(paths["geojson"], overwrite) as tg:
            with gpkg_writer(paths["gpkg"], overwrite=overwrite, provenance_record=record) as w:
                for name in SPATIAL_LAYERS + TABLE_LAYERS:
                    if name in layers:
                        w.write(name, layers[name])
                tg.write_text(text_geojson)
                tj.write_text(text_json)
    return paths
