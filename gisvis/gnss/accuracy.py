"""Accuracy of position solutions against a truth point (paper Tables 18, 20, 22).

Every solution and the truth are transformed into one projected CRS (the
DSM's); ``dx_m, dy_m`` are solution minus truth along the CRS's first and
second axes (easting, northing for the usual ``always_xy`` order),
``dd_m = hypot(dx_m, dy_m)`` the 2D distance and ``dh_m`` the height
difference.  Heights are ellipsoidal (WGS 84) unless the truth CRS carries
another vertical datum, in which case ``dh_m`` compares the solution's
ellipsoidal height with it -- pass an ellipsoidal truth (e.g. EPSG:4979)
for a meaningful ``dh_m``.

The rate of improvement is the paper's Eq. 7::

    rate (%) = (WLS - SM) / SM * 100

with WLS and SM the 2D errors ``dd_m`` of the all-satellite and the
selected-satellite solutions.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from gisvis.errors import CRSError, ParameterError
from gisvis.geo import transform_xy
from gisvis.grid import to_crs

__all__ = ["rate_of_improvement", "truth_point", "fix_errors", "error_stats", "accuracy_report"]


def rate_of_improvement(err_wls_m, err_sm_m):
    """Eq. 7: ``(err_wls - err_sm) / err_sm * 100`` (percent); NaN when ``err_sm`` is 0 or NaN."""
    w = np.asarray(err_wls_m, dtype=np.float64)
    s = np.asarray(err_sm_m, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(s > 0, (w - s) / s * 100.0, np.nan)
    return float(r) if r.ndim == 0 else r


def truth_point(truth, truth_crs, crs):
    """A truth point ``(x, y[, h])`` in ``truth_crs`` -> ``(x, y, h)`` in the projected ``crs``.

    ``h`` is NaN for a 2D truth.  Geographic CRSs take ``(lon, lat[, h])``
    (``always_xy`` order).
    """
    t = np.asarray(truth, dtype=np.float64).ravel()
    if t.size not in (2, 3):
        raise ParameterError(f"truth must be (x, y) or (x, y, h), got {t.size} values")
    src, dst = to_crs(truth_crs), to_crs(crs)
    if not dst.is_projected:
        raise CRSError(f"accuracy needs a projected CRS, got {dst.name!r}")
    h = t[2] if t.size == 3 else np.nan
    x, y = transform_xy(t[0], t[1], src, dst)
    return float(x), float(y), float(h)


def fix_errors(fixes: pd.DataFrame, truth_xyh, crs) -> pd.DataFrame:
    """Per-epoch errors of a fixes table (``lat_deg, lon_deg, h_m``) against a projected truth.

    Returns ``gps_time_ns`` (if present), ``x_m, y_m, dx_m, dy_m, dd_m, dh_m``.
    """
    for c in ("lat_deg", "lon_deg", "h_m"):
        if c not in fixes.columns:
            raise ParameterError(f"fixes lack column {c!r}")
    x, y = transform_xy(fixes["lon_deg"].to_numpy(np.float64), fixes["lat_deg"].to_numpy(np.float64),
                        "EPSG:4326", crs)
    x, y = np.asarray(x, float), np.asarray(y, float)
    tx, ty, th = truth_xyh
    out = pd.DataFrame({"x_m": x, "y_m": y, "dx_m": x - tx, "dy_m": y - ty})
    out["dd_m"] = np.hypot(out["dx_m"], out["dy_m"])
    out["dh_m"] = fixes["h_m"].to_numpy(np.float64) - th
    if "gps_time_ns" in fixes.columns:
        out.insert(0, "gps_time_ns", fixes["gps_time_ns"].to_numpy())
    return out


def error_stats(err_m) -> dict:
    """``median_m, rms_m, p95_m, max_m, n`` of the finite values of an error series."""
    e = np.asarray(err_m, dtype=np.float64)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"median_m": np.nan, "rms_m": np.nan, "p95_m": np.nan, "max_m": np.nan, "n": 0}
    return {"median_m": float(np.median(e)), "rms_m": float(np.sqrt(np.mean(e * e))),
            "p95_m": float(np.percentile(e, 95)), "max_m": float(e.max()), "n": int(e.size)}


def accuracy_report(solutions: dict, truth, *, truth_crs="EPSG:4979", crs, reference: str = "wls_all",
                    improved: str = "selected"):
    """Session accuracy of several solutions (paper Tables 18, 20, 22 layout).

    Parameters
    ----------
    solutions : dict
        name -> per-epoch fixes (:func:`gisvis.gnss.wls.solve_wls`); a None
        value is reported as a row of NaN.
    truth : (x, y) or (x, y, h) or None
        Truth point in ``truth_crs``; None -> the function returns None (no
        accuracy; everything upstream still works).
    truth_crs : CRS-like, default "EPSG:4979" (lon, lat, ellipsoidal h)
    crs : CRS-like
        Projected CRS of the report (the DSM's).
    reference, improved : str
        Names of the WLS and SM solutions for Eq. 7.

    Returns
    -------
    pandas.DataFrame or None
        Index: solution name; columns ``x_m, y_m, h_m`` (session mean fix),
        ``dx_m, dy_m, dd_m, dh_m`` (of the mean), per-epoch horizontal error
        ``median_m, rms_m, p95_m``, ``n_epochs``, and
        ``rate_of_improvement_pct`` on the ``improved`` row.
    """
    if truth is None:
        return None
    from gisvis.gnss.wls import session_mean

    txyh = truth_point(truth, truth_crs, crs)
    rows = {}
    for name, fixes in solutions.items():
        row = dict.fromkeys(["x_m", "y_m", "h_m", "dx_m", "dy_m", "dd_m", "dh_m", "median_m", "rms_m",
                             "p95_m"], np.nan)
        row["n_epochs"] = 0
        if fixes is not None and np.isfinite(fixes["lat_deg"].to_numpy(float)).any():
            m = session_mean(fixes)
            e = fix_errors(pd.DataFrame({"lat_deg": [m["lat_deg"]], "lon_deg": [m["lon_deg"]],
                                         "h_m": [m["h_m"]]}), txyh, crs).iloc[0]
            row.update(x_m=e["x_m"], y_m=e["y_m"], h_m=m["h_m"], dx_m=e["dx_m"], dy_m=e["dy_m"],
                       dd_m=e["dd_m"], dh_m=e["dh_m"])
            st = error_stats(fix_errors(fixes, txyh, crs)["dd_m"])
            row.update(median_m=st["median_m"], rms_m=st["rms_m"], p95_m=st["p95_m"], n_epochs=st["n"])
        rows[name] = row
    rep = pd.DataFrame.from_dict(rows, orient="index")
    rep["rate_of_improvement_pct"] = np.nan
    if reference in rep.index and improved in rep.index:
        rep.loc[improved, "rate_of_improvement_pct"] = rate_of_improvement(rep.loc[reference, "dd_m"],
                                                                           rep.loc[improved, "dd_m"])
    rep.attrs.update(truth_xyh=txyh, crs=str(to_crs(crs)))
    return rep
