"""Uncertainty-aware sky masks: the horizon over every position the phone may be at.

A single sky mask computed at the phone's fix is wrong by as much as the fix
is.  Here the initial position's uncertainty -- a radius, or a covariance
ellipse ``d^T C^-1 d <= k_sigma^2`` in map coordinates -- is sampled with a
grid of nodes (:func:`gisvis.horizon.candidates.horizon_grid`); nodes outside
the DSM, on nodata or inside buildings (see :mod:`gisvis.shadow`) are left
out.  For every azimuth the distribution of horizon elevation over the nodes
gives

* the **inner** mask ``max`` over the nodes: a satellite above it is visible
  from everywhere in the region ("surely visible");
* the **outer** mask ``min`` over the nodes: a satellite below it is blocked
  from everywhere ("surely blocked");
* the **uncertain band** between them, and percentiles (``percentiles=``).

Sampling: nodes are kept within the region grown by ``pad_m`` (default
``spacing_m * sqrt(2)``, the diagonal of a node cell), so every position of
the region has all four nodes of its cell in the sample.  Where the horizon
varies monotonically between neighbouring nodes (a wall seen from a cell) the
true mask of any position inside the region then lies between outer and
inner; ``pad_m=0`` samples the region itself.

Prediction: :func:`predict_with_uncertainty` labels satellites ``visible``
(above inner), ``blocked`` (below outer) or ``uncertain``.  Uncertain
satellites are reported as ``sky_visible=False`` with ``sky_uncertain=True``,
so :func:`gisvis.method.combine.combine_with_skymask` makes the signal-visible
ones *candidates* and runs the paper's Prc correlation test on them;
:func:`combine_with_uncertainty` does that and, by default
(``blocked="exclude"``), excludes signal-visible satellites that are surely
blocked instead of testing them.  Each satellite also gets
``sky_los_frac``: the fraction of the region's nodes from which it is above
the horizon (mean over its epochs) -- its LOS probability for a phone
anywhere in the region.

Too few satellites
------------------
In a deep canyon the inner mask of a 10 m region is almost the zenith, so few
or no satellites are *common* and the correlation test rejects every
candidate.  :func:`combine_with_uncertainty` then re-admits uncertain-band
candidates by evidence, else uses the single-mask selection: the rule, its
order of evidence and the attributes it records are
:func:`gisvis.method.select.ensure_enough` (module :mod:`gisvis.method.select`).
``min_selected=None`` (or 0) keeps the raw rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gisvis._validate import finite as _finite, one_of
from gisvis.errors import CoverageError, ParameterError
from gisvis.skymask import DEFAULT_GLYPH_SCALE_M, SkyMask

__all__ = ["UncertainSkyMask", "uncertain_skymask", "predict_with_uncertainty",
           "combine_with_uncertainty", "region_nodes", "CLASSES"]

CLASSES = ("visible", "blocked", "uncertain")
LAYERS = ("uskymask_footprint", "uskymask_glyph", "uskymask_region", "uskymask_nodes")


def _region(radius_m, covariance, k_sigma):
    """(half extent of the bounding square, inverse quadratic form, description)."""
    if (radius_m is None) == (covariance is None):
        raise ParameterError("give exactly one of radius_m or covariance")
    if radius_m is not None:
        r = _finite("radius_m", radius_m, nonneg=True)
        return r, np.eye(2) / max(r * r, 1e-300), {"radius_m": r}
    k = _finite("k_sigma", k_sigma, positive=True)
    C = np.asarray(covariance, dtype=np.float64)
    if C.shape != (2, 2) or not np.all(np.isfinite(C)) or not np.allclose(C, C.T):
        raise ParameterError("covariance must be a finite symmetric 2x2 matrix")
    ev = np.linalg.eigvalsh(C)
    if ev.min() <= 0:
        raise ParameterError("covariance must be positive definite")
    half = k * math.sqrt(max(C[0, 0], C[1, 1]))
    return half, np.linalg.inv(C) / (k * k), {"covariance": C.tolist(), "k_sigma": k}


def region_nodes(xs, ys, x, y, Q, pad_m):
    """Nodes within the region ``d^T Q d <= 1`` grown by ``pad_m`` (approximately, along d)."""
    xx, yy = np.meshgrid(xs, ys)
    dx, dy = xx - x, yy - y
    q = Q[0, 0] * dx * dx + 2 * Q[0, 1] * dx * dy + Q[1, 1] * dy * dy
    dist = np.hypot(dx, dy)
    with np.errstate(divide="ignore", invalid="ignore"):
        # the boundary point along the node's direction lies at dist / sqrt(q)
        rb = np.where(q > 0, dist / np.sqrt(q), np.inf)
    return (q <= 1.0) | (dist <= rb + pad_m)


@dataclass
class UncertainSkyMask:
    """Horizon statistics over the positions of an uncertainty region.

    Attributes
    ----------
    inner : SkyMask
        Max horizon over the nodes ("surely visible above").
    outer : SkyMask
        Min horizon over the nodes ("surely blocked below").
    percentiles : dict of float -> ndarray, shape (n_az,)
        Horizon percentiles over the nodes.
    az_deg : ndarray, shape (n_az,)
    nodes_xy : ndarray, shape (n_nodes, 2)
        The sampled positions.
    centre : (float, float)
    params : dict
    crs : pyproj.CRS or None
    node_el_deg : ndarray, shape (n_nodes, n_az), optional
        Horizon of every sampled node (for :meth:`los_fraction`).
    """

    inner: SkyMask
    outer: SkyMask
    percentiles: dict
    az_deg: np.ndarray
    nodes_xy: np.ndarray
    centre: tuple
    params: dict = field(default_factory=dict)
    crs: object = None
    node_el_deg: np.ndarray | None = None

    def los_fraction(self, az_deg, el_deg) -> np.ndarray:
        """Fraction of the sampled nodes from which each satellite is above the horizon.

        Parameters
        ----------
        az_deg, el_deg : array_like, shape (m,)
            Satellite azimuths/elevations (deg, the masks' north reference).

        Returns
        -------
        ndarray, shape (m,)
            Share of the nodes with ``el > horizon(az)`` (horizon linearly
            interpolated between azimuth samples), over the nodes whose
            horizon is known there; NaN without node horizons, for NaN input
            or where no node's horizon is known.
        """
        az = np.atleast_1d(np.asarray(az_deg, dtype=np.float64))
        el = np.atleast_1d(np.asarray(el_deg, dtype=np.float64))
        if az.shape != el.shape:
            raise ParameterError(f"az_deg {az.shape} and el_deg {el.shape} differ in shape")
        out = np.full(az.shape, np.nan)
        E = self.node_el_deg
        if E is None:
            return out
        n_az = E.shape[1]
        step = 360.0 / n_az
        ok = np.isfinite(az) & np.isfinite(el)
        f = np.mod(az[ok], 360.0) / step
        j0 = np.floor(f).astype(np.int64) % n_az
        t = f - np.floor(f)
        j1 = (j0 + 1) % n_az
        res = np.full(j0.shape, np.nan)
        for a in range(0, j0.size, 2048):  # chunks bound the (n_nodes, chunk) temporaries
            b = slice(a, a + 2048)
            h = (1.0 - t[b]) * E[:, j0[b]] + t[b] * E[:, j1[b]]
            known = np.isfinite(h)
            n = known.sum(axis=0)
            with np.errstate(invalid="ignore"):
                above = (known & (el[ok][b] > h)).sum(axis=0)
                res[b] = np.where(n > 0, above / np.maximum(n, 1), np.nan)
        out[ok] = res
        return out

    @property
    def band_deg(self) -> np.ndarray:
        """Width of the uncertain band per azimuth (inner - outer)."""
        return self.inner.el_deg - self.outer.el_deg

    def classify(self, az_deg, el_deg, *, interp: str = "linear") -> np.ndarray:
        """``"visible"`` / ``"blocked"`` / ``"uncertain"`` per satellite.

        Parameters
        ----------
        az_deg, el_deg : array_like
            Broadcastable satellite azimuths/elevations (deg).
        interp : {"linear", "nearest", "max"}
            Mask interpolation (see :mod:`gisvis.skymask`).

        Returns
        -------
        ndarray of str
            ``visible`` above the inner mask, ``blocked`` at or below the outer
            mask, ``uncertain`` between (and where a mask is unknown).
        """
        vis_in, m_in = self.inner.is_visible(az_deg, el_deg, interp=interp)
        vis_out, m_out = self.outer.is_visible(az_deg, el_deg, interp=interp)
        with np.errstate(invalid="ignore"):
            blocked = np.isfinite(m_out) & (m_out <= 0)
        out = np.full(np.shape(m_in), "uncertain", dtype=object)
        out[blocked] = "blocked"
        out[np.asarray(vis_in, bool)] = "visible"
        return out.astype(str)

    def region(self):
        """The uncertainty region (circle or ellipse) as a polygon."""
        from shapely import Polygon
        t = np.linspace(0, 2 * np.pi, 73)[:-1]
        x0, y0 = self.centre
        if "radius_m" in self.params:
            r = max(self.params["radius_m"], 1e-6)
            return Polygon(np.column_stack([x0 + r * np.cos(t), y0 + r * np.sin(t)]))
        C = np.asarray(self.params["covariance"]) * self.params["k_sigma"] ** 2
        L = np.linalg.cholesky(C)
        pts = (L @ np.vstack([np.cos(t), np.sin(t)])).T
        return Polygon(pts + [x0, y0])

    def to_geodataframes(self, *, scale_m: float = DEFAULT_GLYPH_SCALE_M) -> dict:
        """GeoPackage layers: footprints and glyphs of inner/outer/band, region, nodes.

        Returns
        -------
        dict of str -> geopandas.GeoDataFrame
            ``uskymask_footprint`` and ``uskymask_glyph``: one polygon per
            ``kind`` in ``inner, outer, band`` (the glyph band is the sky
            visible under the outer mask but not under the inner one; the
            footprint band is the symmetric difference of the two
            footprints); ``uskymask_region`` (the region polygon);
            ``uskymask_nodes`` (sampled positions).  A geometry that cannot be
            built is null.
        """
        import geopandas as gpd
        import shapely

        from gisvis.errors import CRSError, DegenerateGeometryError
        if self.crs is None:
            raise CRSError("cannot build layers: the UncertainSkyMask has no CRS")

        def safe(fn):
            try:
                g = fn()
                return None if g is None or g.is_empty else g
            except DegenerateGeometryError:
                return None

        fi, fo = safe(self.inner.footprint), safe(self.outer.footprint)
        gi, go = safe(lambda: self.inner.glyph(scale_m)), safe(lambda: self.outer.glyph(scale_m))
        band_f = None if fi is None or fo is None else fo.symmetric_difference(fi)
        if gi is None:
            band_g = go
        else:
            band_g = None if go is None else go.difference(gi)
        band_g = None if band_g is None or band_g.is_empty else band_g
        attrs = {"kind": ["inner", "outer", "band"], "station_id": [self.inner.station_id] * 3,
                 "centre_x_m": [self.centre[0]] * 3, "centre_y_m": [self.centre[1]] * 3,
                 "n_nodes": [len(self.nodes_xy)] * 3, "glyph_scale_m": [float(scale_m)] * 3}
        out = {
            "uskymask_footprint": gpd.GeoDataFrame(attrs, geometry=[fi, fo, band_f], crs=self.crs),
            "uskymask_glyph": gpd.GeoDataFrame(attrs, geometry=[gi, go, band_g], crs=self.crs),
            "uskymask_region": gpd.GeoDataFrame(
                {"station_id": [self.inner.station_id],
                 "params_json": [_json(self.params)]}, geometry=[self.region()], crs=self.crs),
            "uskymask_nodes": gpd.GeoDataFrame(
                {"x_m": self.nodes_xy[:, 0], "y_m": self.nodes_xy[:, 1]},
                geometry=shapely.points(self.nodes_xy), crs=self.crs),
        }
        return out

    def write_gpkg(self, path, *, overwrite: bool = False,
                   scale_m: float = DEFAULT_GLYPH_SCALE_M) -> Path:
        """Write :meth:`to_geodataframes` into a GeoPackage, atomically
        (:func:`gisvis.io.vector.write_gpkg`: QGIS styles for the known layers)."""
        from gisvis.io.vector import write_gpkg

        layers = self.to_geodataframes(scale_m=scale_m)
        return write_gpkg(path, {name: layers[name] for name in LAYERS}, overwrite=overwrite)


def _json(obj):
    import json
    return json.dumps(obj, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o),
                      sort_keys=True)


def _mask_from(stat_el, arg, hg, sel_r, sel_c, centre_xyz, crs, params, station_id):
    """A SkyMask whose samples come from the node attaining the statistic per azimuth."""
    n_az = len(hg.az_deg)
    a = np.radians(hg.az_deg)
    ok = arg >= 0
    idx = np.where(ok, arg, 0)
    r, c = sel_r[idx], sel_c[idx]
    k = np.arange(n_az)
    d = np.where(ok, hg.dist_m[r, c, k], np.nan)
    nx_ = hg.xs[c]
    ny_ = hg.ys[r]
    x = nx_ + d * np.sin(a)
    y = ny_ + d * np.cos(a)
    z = hg.z_m[r, c] + d * np.tan(np.radians(stat_el))
    edge = np.where(ok, hg.edge[r, c, k], False)
    return SkyMask(az_deg=hg.az_deg, el_deg=stat_el, dist_m=d, x_m=x, y_m=y, z_m=z, edge=edge,
                   observer=centre_xyz, crs=crs, params=params, station_id=station_id)


def uncertain_skymask(dsm, x: float, y: float, *, radius_m=None, covariance=None,
                      k_sigma: float = 2.0, spacing_m: float = 1.0, pad_m=None,
                      percentiles=(5, 50, 95), dtm=None, building_height_m: float = 2.0,
                      ground_window_m: float = 40.0, observer_height_m: float = 1.5,
                      step_deg: float = 1.0, max_distance_m: float = 300.0,
                      station_id: str = "", **horizon_kwargs) -> UncertainSkyMask:
    """Inner/outer sky masks over an uncertainty region around ``(x, y)``.

    Parameters
    ----------
    dsm : path-like or (ndarray, Grid)
    x, y : float
        Initial position (DSM CRS).
    radius_m : float, optional
        Circular region.
    covariance : array_like (2, 2), optional
        Position covariance in map coordinates (m^2); region = ``k_sigma``
        ellipse.  Give exactly one of ``radius_m`` / ``covariance``.
    k_sigma : float
        Ellipse size.
    spacing_m : float
        Node spacing (a whole multiple of the DSM cell size).
    pad_m : float, optional
        Region growth for the sampling (default ``spacing_m * sqrt(2)``).
    percentiles : sequence of float
        Horizon percentiles to keep.
    dtm, building_height_m, ground_window_m
        Building-node test (see :mod:`gisvis.shadow`).
    observer_height_m, step_deg, max_distance_m, **horizon_kwargs
        Horizon options (:func:`gisvis.horizon.candidates.horizon_grid`).
    station_id : str

    Returns
    -------
    UncertainSkyMask

    Raises
    ------
    ParameterError
        Both or neither of radius/covariance, bad values.
    CoverageError
        No open-ground node in the region.
    """
    from gisvis.horizon import candidate_horizons

    half, Q, reg = _region(radius_m, covariance, k_sigma)
    sp = _finite("spacing_m", spacing_m, positive=True)
    pad = sp * math.sqrt(2.0) if pad_m is None else _finite("pad_m", pad_m, nonneg=True)
    pcts = tuple(float(p) for p in percentiles)
    if any(not 0 <= p <= 100 for p in pcts):
        raise ParameterError(f"percentiles must lie in [0, 100], got {percentiles!r}")
    x = _finite("x", x)
    y = _finite("y", y)
    hg, cand = candidate_horizons(dsm, x, y, half_width_m=half + pad + sp, spacing_m=sp, dtm=dtm,
                                  building_height_m=building_height_m,
                                  ground_window_m=ground_window_m,
                                  observer_height_m=observer_height_m, step_deg=step_deg,
                                  max_distance_m=max_distance_m, **horizon_kwargs)
    inside = region_nodes(hg.xs, hg.ys, x, y, Q, pad)
    # The node of the cell holding (x, y) is always sampled, so a tiny region is not empty.
    inside[int(np.argmin(np.abs(hg.ys - y))), int(np.argmin(np.abs(hg.xs - x)))] = True
    inside &= cand
    if not inside.any():
        raise CoverageError(f"no open-ground node within the uncertainty region around "
                            f"({x:.3f}, {y:.3f})")
    sel_r, sel_c = np.nonzero(inside)
    E = hg.el_deg[sel_r, sel_c]  # (n_nodes, n_az)
    finite = np.isfinite(E)
    any_f = finite.any(axis=0)
    hi = np.where(finite, E, -np.inf)
    lo = np.where(finite, E, np.inf)
    arg_hi = np.where(any_f, hi.argmax(axis=0), -1)
    arg_lo = np.where(any_f, lo.argmin(axis=0), -1)
    el_in = np.where(any_f, hi.max(axis=0), np.nan)
    el_out = np.where(any_f, lo.min(axis=0), np.nan)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        pv = {p: np.nanpercentile(E, p, axis=0) for p in pcts}
    from gisvis.horizon.sweep import observer_z, load_dsm
    arr, g = load_dsm(dsm, x=[x], y=[y], max_distance_m=1.0)
    zc = float(observer_z(arr, g, [x], [y])[0])
    if not math.isfinite(zc):
        zc = float(np.nanmedian(hg.z_m[inside]) - observer_height_m)
    centre_xyz = (x, y, zc + observer_height_m)
    params = {**{k: v for k, v in hg.params.items() if k not in ("x", "y", "half_width_m")},
              **reg, "spacing_m": sp, "pad_m": pad, "n_nodes": int(inside.sum()),
              "building_height_m": float(building_height_m)}
    inner = _mask_from(el_in, arg_hi, hg, sel_r, sel_c, centre_xyz, hg.crs,
                       {**params, "statistic": "max"}, station_id)
    outer = _mask_from(el_out, arg_lo, hg, sel_r, sel_c, centre_xyz, hg.crs,
                       {**params, "statistic": "min"}, station_id)
    nodes_xy = np.column_stack([hg.xs[sel_c], hg.ys[sel_r]])
    return UncertainSkyMask(inner=inner, outer=outer, percentiles=pv, az_deg=hg.az_deg.copy(),
                            nodes_xy=nodes_xy, centre=(x, y), params=params, crs=hg.crs,
                            node_el_deg=np.ascontiguousarray(E, dtype=np.float64))


def predict_with_uncertainty(obs, umask: UncertainSkyMask, *, interp: str = "linear",
                             min_fraction: float = 0.5, obs_north: str = "true"):
    """Sky prediction per satellite with the uncertain band flagged.

    Parameters
    ----------
    obs : pandas.DataFrame
        ``sv, az_deg, el_deg`` per row.
    umask : UncertainSkyMask
    interp : {"linear", "nearest", "max"}
    min_fraction : float
        A satellite takes a class when at least this fraction of its rows
        has it; ``visible`` needs that many rows above the inner mask,
        ``blocked`` that many below the outer mask, otherwise ``uncertain``.
    obs_north : {"true", "grid"}
        North reference of ``obs["az_deg"]`` (converted to the masks').

    Returns
    -------
    pandas.DataFrame
        The columns of :func:`gisvis.method.predict.predict_from_skymask`
        (``sv, sky_visible_frac, sky_margin_med_deg, sky_visible``; fraction
        and margin against the inner mask) plus ``sky_blocked_frac``,
        ``sky_uncertain`` (bool), ``sky_class`` (``visible|blocked|uncertain``)
        and ``sky_los_frac`` (mean over the satellite's rows of
        :meth:`UncertainSkyMask.los_fraction`; NaN without node horizons).
        ``sky_visible`` is True only for ``visible`` satellites, so uncertain
        ones become candidates in ``combine_with_skymask``.
    """
    import pandas as pd
    for c in ("sv", "az_deg", "el_deg"):
        if c not in obs.columns:
            raise ParameterError(f"obs lacks column {c!r}")
    if not 0 < min_fraction <= 1:
        raise ParameterError(f"min_fraction must be in (0, 1], got {min_fraction!r}")
    from gisvis.horizon import horizon_azimuth
    az = horizon_azimuth(obs["az_deg"].to_numpy(np.float64), obs_north,
                         umask.inner.params.get("north", "grid"), umask.crs, *umask.centre)
    el = obs["el_deg"].to_numpy(np.float64)
    cls = umask.classify(az, el, interp=interp)
    _, margin = umask.inner.is_visible(az, el, interp=interp)
    df = pd.DataFrame({"sv": obs["sv"].astype(str).to_numpy(), "v": cls == "visible",
                       "b": cls == "blocked", "m": margin, "f": umask.los_fraction(az, el)})
    g = df.groupby("sv").agg(sky_visible_frac=("v", "mean"), sky_blocked_frac=("b", "mean"),
                             sky_margin_med_deg=("m", "median"),
                             sky_los_frac=("f", "mean")).reset_index()
    vis = g["sky_visible_frac"].to_numpy() >= min_fraction
    blk = ~vis & (g["sky_blocked_frac"].to_numpy() >= min_fraction)
    g["sky_visible"] = vis
    g["sky_uncertain"] = ~vis & ~blk
    g["sky_class"] = np.where(vis, "visible", np.where(blk, "blocked", "uncertain"))
    from gisvis.gnss.signals import sort_by_sv

    g = sort_by_sv(g)
    return g[["sv", "sky_visible_frac", "sky_margin_med_deg", "sky_visible", "sky_blocked_frac",
              "sky_uncertain", "sky_class", "sky_los_frac"]]


def combine_with_uncertainty(classes, predicted, *, blocked: str = "exclude",
                             min_selected: int | None = 4, single_predicted=None, geometry=None,
                             max_gdop: float = 10.0, clocks: str = "held", **kwargs):
    """:func:`gisvis.method.combine.combine_with_skymask` with the uncertain band.

    Parameters
    ----------
    classes : pandas.DataFrame
        :func:`gisvis.method.classify.classify_signals` output.
    predicted : pandas.DataFrame
        :func:`predict_with_uncertainty` output.
    blocked : {"exclude", "candidate"}
        Signal-visible satellites below the outer mask: excluded outright
        (default; they are blocked from everywhere the phone may be), or
        treated as candidates like the paper treats every predicted-invisible
        satellite.
    min_selected : int or None, default 4
        Fewest satellites the selection must leave; below it the fallback of
        :func:`gisvis.method.select.ensure_enough` re-admits uncertain-band
        candidates, then uses ``single_predicted``.  4 suits a WLS with the
        inter-system biases held (one clock); give ``3 +`` the number of
        constellations for one clock per constellation.  ``None`` or 0: the
        raw rule, no fallback.
    single_predicted : pandas.DataFrame, optional
        The paper's single-mask prediction at the initial position
        (:func:`gisvis.method.predict.predict_from_skymask`), the second
        fallback; without it the fallback stops at the re-admission.
    geometry : pandas.DataFrame, optional
        The measurement table (``sv, az_deg, el_deg`` and ``gps_time_ns`` or
        ``epoch``).  When given, a selection also counts as too small when
        its median GDOP over the epochs exceeds ``max_gdop`` (an epoch with
        fewer satellites than unknowns has infinite GDOP): enough satellites
        all near the zenith give no usable fix either.
    max_gdop : float, default 10
        The GDOP limit of a usable selection (module docstring); 50 would be
        :func:`gisvis.gnss.wls.solve_wls`'s own outlier limit.
    clocks : {"held", "constellation"}, default "held"
        Clock unknowns of that GDOP: one (inter-system biases held, as
        ``solve_wls(isb_m=...)``), or one per constellation present.
    **kwargs
        Passed to ``combine_with_skymask`` (``corr_min``, ``prc_series``...),
        for the single-mask fallback too.

    Returns
    -------
    pandas.DataFrame
        The ``combine_with_skymask`` table plus ``sky_class``,
        ``sky_los_frac``, ``cn0_mean_dbhz`` (from ``classes``, NaN if
        absent), ``readmitted`` (bool) and ``readmit_rank`` (1 = best
        evidence among the re-admissible satellites; NaN for the others).
        ``attrs`` add ``fallback`` (one of :data:`FALLBACKS`),
        ``n_selected_raw``, ``n_readmitted``, ``readmitted``,
        ``n_readmissible`` (size of the re-admission pool), ``min_selected``,
        ``max_gdop``, ``gdop_raw``, ``gdop`` (median GDOP of the raw and final
        selections; NaN without ``geometry``); ``n_selected`` counts the
        final selection.

    Raises
    ------
    ParameterError
        Bad ``blocked``, ``min_selected``, ``max_gdop``, ``clocks`` or
        ``geometry``.
    """
    from gisvis.method.combine import combine_with_skymask
    from gisvis.method.select import _num, ensure_enough

    one_of("blocked", blocked, ("exclude", "candidate"))
    out = combine_with_skymask(classes, predicted, **kwargs)
    psv = predicted["sv"].astype(str)
    cls = dict(zip(psv, predicted["sky_class"]))
    frac = (dict(zip(psv, predicted["sky_los_frac"].astype(float)))
            if "sky_los_frac" in predicted.columns else {})
    sv = out["sv"].astype(str)
    out["sky_class"] = [cls.get(s, "") for s in sv]
    out["sky_los_frac"] = [frac.get(s, np.nan) for s in sv]
    if blocked == "exclude":
        m = (out["category"] == "candidate") & (out["sky_class"] == "blocked")
        out.loc[m, "final"] = "excluded"
        out.loc[m, "final_reason"] = "candidate: below the outer mask (surely blocked)"
    cn0 = (dict(zip(classes["sv"].astype(str), _num(classes["cn0_mean_dbhz"])))
           if "cn0_mean_dbhz" in classes.columns else {})
    out["cn0_mean_dbhz"] = [cn0.get(s, np.nan) for s in sv]
    return ensure_enough(out, classes, min_selected=min_selected, single_predicted=single_predicted,
                         geometry=geometry, max_gdop=max_gdop, clocks=clocks, **kwargs)
