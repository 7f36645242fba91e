"""Grid shadow matching of one phone session, file in (layer 8, pipelines).

:func:`shadow_match_log` reads a GnssLogger log and its navigation file(s), finds the
initial position (the log's Fix mean, the all-satellite WLS mean, or a given point),
computes the satellites' elevations and azimuths there and runs
:func:`gisvis.shadow.match.shadow_match` on the DSM (``gisvis shadow-match``).  The score
surface is written by the caller (:meth:`gisvis.shadow.ShadowMatchResult.write`).
"""

from __future__ import annotations

from gisvis.errors import ParameterError
from gisvis.geo import transform_xy
from gisvis.shadow.match import shadow_match

__all__ = ["shadow_match_log"]


def _initial_xy(initial, log, obs_states, crs, dsm):
    """The initial position in the DSM CRS and an ECEF guess for the geometry."""
    import numpy as np

    from gisvis.errors import InputFormatError
    from gisvis.geo import crs_to_ecef, geodetic_to_ecef

    if initial == "fix":
        fx = log.fix
        if fx is None or len(fx) == 0 or "lat_deg" not in fx.columns:
            raise InputFormatError("the log has no Fix records; use --initial wls or X,Y")
        lat = float(np.nanmean(fx["lat_deg"].to_numpy(float)))
        lon = float(np.nanmean(fx["lon_deg"].to_numpy(float)))
        h = float(np.nanmean(fx["alt_m"].to_numpy(float))) if "alt_m" in fx.columns else 0.0
        h = h if np.isfinite(h) else 0.0
        x, y = transform_xy(lon, lat, "EPSG:4326", crs)
        return (float(x), float(y)), np.asarray(geodetic_to_ecef(lat, lon, h), float).ravel()
    if initial == "wls":
        from gisvis.geo import ecef_to_crs
        from gisvis.gnss.wls import session_mean, solve_wls
        m = session_mean(solve_wls(obs_states))
        x, y, _ = ecef_to_crs(m["x_ecef_m"], m["y_ecef_m"], m["z_ecef_m"], crs)
        return (float(x), float(y)), np.array([m["x_ecef_m"], m["y_ecef_m"], m["z_ecef_m"]])
    try:
        x, y = (float(v) for v in initial.split(","))
    except ValueError:
        raise ParameterError(f"--initial must be 'fix', 'wls' or 'X,Y', got {initial!r}") from None
    from gisvis.horizon.sweep import load_dsm, observer_z
    arr, g = load_dsm(dsm, x=[x], y=[y], max_distance_m=1.0)
    z = float(observer_z(arr, g, [x], [y])[0])
    # Orthometric DSM height used as ellipsoidal: tens of metres change az/el by < 1e-3 deg.
    rx = np.asarray(crs_to_ecef(x, y, z if np.isfinite(z) else 0.0, crs), float).ravel()
    return (x, y), rx


def shadow_match_log(log, nav, dsm, *, initial="fix", initial_crs=None, max_bias_sigma_ns=1e7,
                     max_sv_time_sigma_ns=500.0, max_time_offset_ns=1e9, min_pseudorange_m=1.0e7,
                     max_pseudorange_m=4.5e7, min_cn0_dbhz=0.0, drop_multipath=False,
                     check_state=True, on_bad_lines="error", **shadow_kwargs):
    """Shadow-match one GnssLogger session, as ``gisvis shadow-match LOG`` does.

    Parameters
    ----------
    log : path-like
        GnssLogger raw log (plain or gzip).
    nav : path-like or list
        RINEX navigation file(s).
    dsm : path-like
        Surface model GeoTIFF (its CRS is the map CRS).
    initial : {"fix", "wls"} or (x, y)
        Initial position: the log's Fix mean, the session-mean WLS, or a point.
    initial_crs : optional
        CRS of an ``(x, y)`` initial point (default the DSM's).
    max_bias_sigma_ns, max_sv_time_sigma_ns, max_time_offset_ns, min_pseudorange_m, max_pseudorange_m, min_cn0_dbhz, drop_multipath, check_state, on_bad_lines
        The measurement filters and the bad-line policy of
        :func:`gisvis.gnss.readers.android.read_android`; what they removed is
        ``result.drop_report``, and a loss of > 20 % of the epochs or of a whole
        constellation warns (:class:`~gisvis.errors.MeasurementsDroppedWarning`).
    **shadow_kwargs
        Keywords of :func:`gisvis.shadow.shadow_match`.

    Returns
    -------
    result : gisvis.shadow.ShadowMatchResult
    initial_xy : (float, float)
        The initial position in the DSM CRS.

    Raises
    ------
    MeasurementsFilteredError
        The filters left no measurement (the message names the filter and its flag).
    CoverageError
        An ``(x, y)`` initial point outside the area of use of its CRS.
    """
    import warnings

    from gisvis.errors import MeasurementsDroppedWarning, MeasurementsFilteredError
    from gisvis.gnss.filters import drop_warnings, filtered_out_message
    from gisvis.gnss.readers.android import read_android
    from gisvis.gnss.geometry import add_el_az, add_sv_states
    from gisvis.gnss.readers.nav import read_nav
    from gisvis.grid import to_crs
    from gisvis.io.raster import open_raster_grid

    if not nav:
        raise ParameterError("shadow matching needs a navigation file (nav=, --nav)")
    grid, _ = open_raster_grid(dsm)
    if not isinstance(initial, str):
        try:
            x, y = (float(v) for v in initial)
        except (TypeError, ValueError):
            raise ParameterError(f"initial must be 'fix', 'wls' or (x, y), got {initial!r}") from None
        from gisvis.geo import check_in_area_of_use

        check_in_area_of_use(x, y, initial_crs if initial_crs is not None else grid.crs,
                             what="initial point (--initial in --initial-crs)")
        if initial_crs is not None and not to_crs(initial_crs) == grid.crs:
            x, y = transform_xy(x, y, initial_crs, grid.crs)
        initial = f"{x!r},{y!r}"
    lg = read_android(log, max_bias_sigma_ns=max_bias_sigma_ns, max_sv_time_sigma_ns=max_sv_time_sigma_ns,
                      max_time_offset_ns=max_time_offset_ns, min_pseudorange_m=min_pseudorange_m,
                      max_pseudorange_m=max_pseudorange_m, min_cn0_dbhz=min_cn0_dbhz,
                      drop_multipath=drop_multipath, check_state=check_state, on_bad_lines=on_bad_lines)
    if lg.raw.empty:
        raise MeasurementsFilteredError(filtered_out_message(lg.drop_report, str(log)))
    for msg in drop_warnings(lg.drop_report):
        warnings.warn(msg, MeasurementsDroppedWarning, stacklevel=2)
    nv = read_nav([str(p) for p in (nav if isinstance(nav, (list, tuple)) else [nav])])
    states = add_sv_states(lg.raw, nv) if initial == "wls" else None
    xy, rx = _initial_xy(initial, lg, states, grid.crs, dsm)
    obs = add_el_az(add_sv_states(lg.raw, nv, receiver_ecef=rx), rx)
    res = shadow_match(obs, dsm, xy, **shadow_kwargs)
    res.drop_report = lg.drop_report
    return res, xy
