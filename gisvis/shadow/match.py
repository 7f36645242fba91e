"""Grid shadow matching (Groves 2011; Wang, Groves & Ziebart 2015) and the hybrid mode.

Shadow matching places candidate positions on a regular grid around an
initial fix, predicts for each candidate which satellites are in line of sight
(LOS) from its horizon (sky mask), and scores how well the prediction agrees
with what the phone observed.  The best-scoring candidates give the position.
Street canyons make the prediction change fastest *across* the street, which
is where pseudorange positioning is worst, so the method mostly improves the
cross-street component.

Candidates
----------
Nodes at ``initial + k * spacing_m`` (``|k * spacing_m| <= half_width_m``,
default +-30 m at 1 m: 61 x 61 = 3,721 nodes), snapped to DSM cell centres
(see :func:`gisvis.horizon.candidates.horizon_grid`).  Nodes are dropped when

* outside the DSM or on nodata (a grid partly outside is clipped with a
  :class:`~gisvis.errors.ClippedWarning`; entirely outside raises
  :class:`~gisvis.errors.CoverageError`);
* inside a building (or a tree crown): the DSM under the node is more than
  ``building_height_m`` (2 m) above the ground.  The ground is the DTM when
  ``dtm=`` is given, else a local estimate from the DSM: the 10th percentile of
  each 5 m block, then the minimum of those over a square neighbourhood of
  +-``ground_window_m`` (40 m) -- wider than the buildings' half widths, so
  roofs are not mistaken for ground;
* outside the ``sigma_k`` ellipse of ``covariance`` (when given).

Scoring (per epoch)
-------------------
Each measurement ``k`` (one per satellite and epoch) has an *observed* LOS
probability from its C/N0 (logistic)::

    p_k = 1 / (1 + exp(-(cn0_k - cn0_mid_dbhz) / cn0_scale_db))

(35 dB-Hz, 3 dB by default).  A satellite that is above ``mask_deg`` but was
not received (``cn0_dbhz`` NaN, or listed in ``expected=`` and absent from
``obs``) has ``p_k = p_not_received`` (0: it is evidence of a blocked line of
sight).  The *predicted* visibility at node ``n`` compares the satellite
elevation with the node's horizon at the satellite azimuth (linear
interpolation between azimuth samples, wrapping at 360); ``soft_deg > 0``
turns it into a probability ``q = 1 / (1 + exp(-(el - horizon) / soft_deg))``.
The score of node ``n`` at epoch ``t`` (Wang et al. 2015, with probabilities)::

    S_nt = sum_k [ q_nk p_k + (1 - q_nk) (1 - p_k) ]

i.e. the expected number of satellites whose predicted and observed states
agree; the session score is ``sum_t S_nt``.  Satellites below ``mask_deg``
are ignored (their visibility says little about the position).  An unknown
horizon sample contributes 0.5.

Position
--------
``estimator="max-mean"`` (the paper, section 2.2): the mean of all candidates
sharing the maximum session score; ``spread`` is their covariance (ddof 0).
``estimator="weighted"``: softmax weights ``exp((S - S_max) / T)`` with ``T =
temperature`` (default: the number of epochs, i.e. one disagreeing satellite
per epoch costs a factor e), optionally over the ``top_k`` best nodes only;
``spread`` is the weighted covariance.

Flat surface (open sky) fallback
--------------------------------
Where every candidate predicts the same visibility -- open sky, or a grid
whose only buildings sit at its edge -- the score surface carries no position
information: the maximum is shared by most nodes, and its mean is merely the
centroid of the nodes that happen not to be near a building, which drifts
away from the initial position by metres to tens of metres.  With
``flat_fallback=True`` (default) the surface is declared *flat* when

* the max-score nodes cover at least ``flat_share`` (0.5) of the candidate
  nodes (they predict exactly the same visibility for every measurement), or
* the contrast ``(S_max - S_median) / n_epochs`` is below ``flat_contrast``
  (1.0): the session score is the expected number of agreeing satellites
  summed over epochs, so the contrast is how many more satellites per epoch
  the best node explains than the typical node of the grid.  The unit is the
  measurement noise of the method: a single satellite whose observed state is
  ambiguous (a weak but direct low-elevation signal, ``p_los`` near 0.5 or
  below) moves a node's score by up to one per epoch wherever some distant
  building happens to block it, so a best node that explains less than one
  whole satellite per epoch more than the median node is not evidence of a
  position.  (Simulated sample campus, 20 seeds, +-30 m grid: open field
  0-0.78; low-rise, high-rise canyon and courtyard 2.0-16.)

A flat surface returns the initial position itself (``x, y = initial_xy``)
with ``fallback=True`` and a ``fallback_reason``; ``cov`` is then the spread
of the max-score nodes about the initial position (how far the grid cannot
tell positions apart), ``best``/``weights`` keep the diagnostic max-score set.
The hybrid mode consequently runs the paper's selection at the initial
position (it equals the paper's method there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gisvis.shadow import _kernels as K
from gisvis._validate import finite as _finite, in_range, one_of, sat_rows
from gisvis.errors import (CoverageError, InsufficientSatellitesError, ParameterError)
from gisvis.grid import Grid
from gisvis.horizon.candidates import candidate_horizons, horizon_azimuth

__all__ = [
    "ShadowMatchResult",
    "HybridResult",
    "p_los_from_cn0",
    "measurement_arrays",
    "score_grid",
    "score_reference",
    "shadow_match",
    "hybrid_match",
    "ESTIMATORS",
]

ESTIMATORS = ("max-mean", "weighted")


def p_los_from_cn0(cn0_dbhz, *, cn0_mid_dbhz: float = 35.0, cn0_scale_db: float = 3.0):
    """Observed LOS probability from C/N0 (logistic).

    Parameters
    ----------
    cn0_dbhz : array_like
        Carrier-to-noise density (dB-Hz); NaN -> NaN.
    cn0_mid_dbhz : float
        C/N0 of probability 0.5.
    cn0_scale_db : float
        Logistic scale (> 0): 1 scale above the middle gives 0.73.

    Returns
    -------
    ndarray of float
    """
    _finite("cn0_mid_dbhz", cn0_mid_dbhz)
    s = _finite("cn0_scale_db", cn0_scale_db, positive=True)
    c = np.asarray(cn0_dbhz, dtype=np.float64)
    with np.errstate(over="ignore"):
        return 1.0 / (1.0 + np.exp(-(c - cn0_mid_dbhz) / s))


# --------------------------------------------------------------------------- results

@dataclass
class ShadowMatchResult:
    """Outcome of :func:`shadow_match`.

    Attributes
    ----------
    xs : ndarray, shape (nx,)
        Node x (west to east).
    ys : ndarray, shape (ny,)
        Node y (north to south, like raster rows).
    score : ndarray, shape (ny, nx)
        Session score; NaN where the node is not a candidate.
    valid : ndarray of bool, shape (ny, nx)
        Candidate nodes (inside the DSM, not in a building, inside the
        covariance ellipse).
    score_epochs : ndarray, shape (n_epochs, ny, nx) or None
        Per-epoch scores (``per_epoch=True``).
    epochs : ndarray
        Epoch keys (``gps_time_ns``) in score order.
    x, y : float
        Estimated position.
    cov : ndarray, shape (2, 2)
        Spread of the estimate (covariance of the max-score nodes, or the
        weighted covariance).
    n_best : int
        Number of nodes sharing the maximum score.
    best : ndarray of bool, shape (ny, nx)
        The max-score nodes.
    weights : ndarray, shape (ny, nx)
        Weight of each node in the estimate (0 outside).
    params : dict
    crs : pyproj.CRS or None
    fallback : bool
        True when the score surface was flat and ``x, y`` is the initial
        position (module docstring, "Flat surface").
    fallback_reason : str
        Why (``""`` without fallback).
    flatness : dict
        ``share_best`` (max-score nodes / candidates) and
        ``contrast_per_epoch`` (``(S_max - S_median) / n_epochs``), computed
        whether or not the fallback is enabled.
    drop_report : dict
        What the measurement filters removed from the log
        (:func:`gisvis.pipelines.shadow.shadow_match_log` fills it; empty otherwise).
    """

    xs: np.ndarray
    ys: np.ndarray
    score: np.ndarray
    valid: np.ndarray
    score_epochs: np.ndarray | None
    epochs: np.ndarray
    x: float
    y: float
    cov: np.ndarray
    n_best: int
    best: np.ndarray
    weights: np.ndarray
    params: dict = field(default_factory=dict)
    crs: object = None
    fallback: bool = False
    fallback_reason: str = ""
    flatness: dict = field(default_factory=dict)
    drop_report: dict = field(default_factory=dict)

    @property
    def spread_m(self) -> float:
        """2D RMS spread ``sqrt(trace(cov))`` in metres."""
        return float(math.sqrt(max(float(np.trace(self.cov)), 0.0)))

    @property
    def grid(self) -> Grid:
        """Raster grid whose pixel centres are the nodes."""
        sp = float(self.params["spacing_m"])
        return Grid(float(self.xs[0]) - sp / 2, float(self.ys[0]) + sp / 2, sp,
                    len(self.xs), len(self.ys), self.crs)

    def write_geotiff(self, path, *, per_epoch: bool = False, overwrite: bool = False) -> Path:
        """Write the score surface as a GeoTIFF (node centres = pixel centres).

        Parameters
        ----------
        path : path-like
            ``.tif`` output.
        per_epoch : bool
            Write one band per epoch (needs ``per_epoch=True`` in
            :func:`shadow_match`) instead of the single session band.
        overwrite : bool
            Replace an existing file.

        Returns
        -------
        pathlib.Path
        """
        from gisvis.provenance import provenance_json

        tags = {"gisvis_provenance": provenance_json(self.params_for_tags()),
                "x_m": self.x, "y_m": self.y, "n_best": self.n_best,
                "fallback": int(self.fallback), "fallback_reason": self.fallback_reason}
        if not per_epoch:
            from gisvis.io.raster import write_raster
            return write_raster(path, self.score, self.grid, tags=tags, overwrite=overwrite)
        if self.score_epochs is None:
            raise ParameterError("per-epoch scores were not kept; run shadow_match(per_epoch=True)")
        return _write_multiband(path, self.score_epochs, self.grid, tags, overwrite)

    def epoch_positions(self):
        """Per-epoch position: mean of the nodes with that epoch's maximum score.

        Needs ``per_epoch=True``.

        Returns
        -------
        x, y : ndarray, shape (n_epochs,)
        n_best : ndarray of int, shape (n_epochs,)
        """
        if self.score_epochs is None:
            raise ParameterError("per-epoch scores were not kept; run shadow_match(per_epoch=True)")
        xx, yy = np.meshgrid(self.xs, self.ys)
        s = np.where(self.valid[None], self.score_epochs, -np.inf)
        smax = s.reshape(len(s), -1).max(axis=1)
        best = s >= (smax - 1e-9 * np.maximum(1.0, np.abs(smax)))[:, None, None]
        n = best.sum(axis=(1, 2))
        return ((best * xx).sum(axis=(1, 2)) / n, (best * yy).sum(axis=(1, 2)) / n,
                n.astype(np.int64))

    def params_for_tags(self) -> dict:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.params.items()}

    def to_geodataframe(self):
        """The candidate nodes as points.

        Returns
        -------
        geopandas.GeoDataFrame
            One row per candidate: ``x_m, y_m, score, best, weight``; CRS of
            the DSM.
        """
        import geopandas as gpd
        import shapely

        xx, yy = np.meshgrid(self.xs, self.ys)
        m = self.valid
        return gpd.GeoDataFrame(
            {"x_m": xx[m], "y_m": yy[m], "score": self.score[m], "best": self.best[m],
             "weight": self.weights[m]},
            geometry=shapely.points(xx[m], yy[m]), crs=self.crs)


def _write_multiband(path, bands, grid, tags, overwrite):
    import json

    import rasterio

    from gisvis.errors import CRSError
    from gisvis.provenance import atomic_output
    from gisvis.io.raster import NODATA

    if grid.crs is None:
        raise CRSError("refusing to write a GeoTIFF without a CRS")
    prof = dict(driver="GTiff", width=grid.width, height=grid.height, count=bands.shape[0],
                dtype="float32", crs=grid.crs.to_wkt(), transform=grid.transform, nodata=NODATA,
                compress="deflate", interleave="band")
    with atomic_output(path, overwrite) as tmp:
        with rasterio.open(tmp, "w", **prof) as dst:
            dst.write(np.where(np.isfinite(bands), bands, NODATA).astype(np.float32))
            dst.update_tags(**{k: (v if isinstance(v, str) else json.dumps(v, default=str))
                               for k, v in tags.items()})
    return Path(path)


# --------------------------------------------------------------------------- inputs

def measurement_arrays(obs, *, mask_deg: float = 15.0, cn0_mid_dbhz: float = 35.0,
                       cn0_scale_db: float = 3.0, p_not_received: float = 0.0, expected=None,
                       cn0_mid_slope_db: float = 0.0):
    """Reduce a measurement table to the scorer's flat arrays.

    Parameters
    ----------
    obs : pandas.DataFrame
        Columns ``sv, az_deg, el_deg, cn0_dbhz`` and an epoch key
        (``gps_time_ns``, else ``epoch``).  Several signals of one satellite
        and epoch are reduced to the one of highest C/N0.  Rows with NaN
        ``cn0_dbhz`` are satellites expected but not received.
    mask_deg : float
        Satellites below this elevation are ignored.
    cn0_mid_dbhz, cn0_scale_db : float
        See :func:`p_los_from_cn0`.
    cn0_mid_slope_db : float
        Elevation-dependent middle: ``cn0_mid_dbhz + cn0_mid_slope_db *
        (sin(el) - 0.5)`` (0 = constant; a phone whose direct-signal C/N0 is
        ``a + b sin(el)`` with NLOS ``~10 dB`` weaker has slope ``b`` and
        ``cn0_mid_dbhz = a + b / 2 - 5`` at 30 deg).
    p_not_received : float
        Observed LOS probability of a satellite above the mask that was not
        received.
    expected : pandas.DataFrame, optional
        Satellites in the sky (``sv, az_deg, el_deg`` and the epoch key), e.g.
        from the navigation message; those absent from ``obs`` at an epoch are
        added as not received.

    Returns
    -------
    dict
        ``az_deg, el_deg, p_los`` (float64, shape (m,)), ``epoch_index``
        (int64, (m,)), ``epochs`` (unique keys), ``sv`` (object, (m,)),
        ``received`` (bool, (m,)).

    Raises
    ------
    ParameterError
        Empty table (a zero-length session), or missing columns.
    InsufficientSatellitesError
        No satellite above ``mask_deg`` in any epoch.
    """
    import pandas as pd

    if not isinstance(obs, pd.DataFrame):
        raise ParameterError("obs must be a pandas DataFrame (the measurement table)")
    if len(obs) == 0:
        raise ParameterError("zero-length session: the measurement table has no rows")
    key = "gps_time_ns" if "gps_time_ns" in obs.columns else "epoch"
    need = [key, "sv", "az_deg", "el_deg", "cn0_dbhz"]
    missing = [c for c in need if c not in obs.columns]
    if missing:
        raise ParameterError(f"measurement table lacks column(s) {missing} "
                             "(run add_sv_states and add_el_az first)")
    mask = _finite("mask_deg", mask_deg)
    pnr = in_range("p_not_received", p_not_received, 0.0, 1.0)
    t = obs[need].copy()
    t["sv"] = t["sv"].astype(str)
    t["_c"] = t["cn0_dbhz"].astype(float).fillna(-np.inf)
    t = t.sort_values([key, "sv", "_c"], ascending=[True, True, False], kind="stable")
    t = t.drop_duplicates([key, "sv"], keep="first").drop(columns="_c")
    if expected is not None:
        ex = sat_rows(expected, key, "expected")
        ex = ex.merge(t[[key, "sv"]], on=[key, "sv"], how="left", indicator=True)
        ex = ex[ex["_merge"] == "left_only"].drop(columns="_merge")
        ex["cn0_dbhz"] = np.nan
        ex = ex[ex[key].isin(t[key].unique())]  # only epochs of the session
        t = pd.concat([t, ex], ignore_index=True)
    az = t["az_deg"].to_numpy(np.float64)
    el = t["el_deg"].to_numpy(np.float64)
    cn0 = t["cn0_dbhz"].to_numpy(np.float64)
    received = np.isfinite(cn0)
    slope = _finite("cn0_mid_slope_db", cn0_mid_slope_db)
    with np.errstate(invalid="ignore"):
        shift = slope * (np.sin(np.radians(el)) - 0.5)
    c_eff = np.where(received, cn0 - np.nan_to_num(shift), 0.0)
    p = np.where(received, p_los_from_cn0(c_eff, cn0_mid_dbhz=cn0_mid_dbhz,
                                          cn0_scale_db=cn0_scale_db), pnr)
    epochs, inv = np.unique(t[key].to_numpy(), return_inverse=True)
    use = np.isfinite(az) & np.isfinite(el) & (el >= mask)
    if not use.any():
        raise InsufficientSatellitesError(
            f"no satellite above the {mask:g} deg mask in any of the {len(epochs)} epoch(s)")
    return {"az_deg": az[use], "el_deg": el[use], "p_los": p[use],
            "epoch_index": inv[use].astype(np.int64), "epochs": epochs,
            "sv": t["sv"].to_numpy(object)[use], "received": received[use]}


# --------------------------------------------------------------------------- scoring

def score_grid(hgrid, az_deg, el_deg, cn0_dbhz=None, epoch_index=None, *, p_los=None,
               nodes=None, mask_deg: float = 15.0, cn0_mid_dbhz: float = 35.0,
               cn0_scale_db: float = 3.0, soft_deg: float = 0.0, n_epochs=None):
    """Per-epoch shadow-matching scores of every node of a horizon grid.

    Parameters
    ----------
    hgrid : gisvis.horizon.HorizonGrid
        Candidate horizons (uniform azimuth step starting at 0).
    az_deg, el_deg : array_like, shape (m,)
        Satellite azimuth/elevation of each measurement.
    cn0_dbhz : array_like, shape (m,), optional
        C/N0 -> observed LOS probability (:func:`p_los_from_cn0`).
    epoch_index : array_like of int, shape (m,), optional
        Epoch of each measurement, ``0 .. n_epochs - 1`` (default: one epoch).
    p_los : array_like, shape (m,), optional
        Observed LOS probabilities (instead of ``cn0_dbhz``), e.g. 0/1.
    nodes : ndarray of bool, shape (ny, nx), optional
        Nodes to score (default ``hgrid.valid``); others get NaN.
    mask_deg : float
        Measurements below this elevation are ignored.
    cn0_mid_dbhz, cn0_scale_db : float
    soft_deg : float
        Soft prediction scale (module docstring); 0 = hard.
    n_epochs : int, optional
        Number of epochs (default ``max(epoch_index) + 1``).

    Returns
    -------
    ndarray, shape (n_epochs, ny, nx)
        Score per epoch; NaN at nodes not scored.

    Raises
    ------
    InsufficientSatellitesError
        No measurement above the mask.
    ParameterError
        Inconsistent shapes or bad options.
    """
    az = np.ascontiguousarray(np.atleast_1d(np.asarray(az_deg, dtype=np.float64)))
    el = np.ascontiguousarray(np.atleast_1d(np.asarray(el_deg, dtype=np.float64)))
    m = az.size
    if el.shape != az.shape:
        raise ParameterError(f"az_deg {az.shape} and el_deg {el.shape} differ in shape")
    if p_los is None:
        if cn0_dbhz is None:
            raise ParameterError("give cn0_dbhz or p_los")
        p = p_los_from_cn0(np.atleast_1d(cn0_dbhz), cn0_mid_dbhz=cn0_mid_dbhz,
                           cn0_scale_db=cn0_scale_db)
    else:
        p = np.atleast_1d(np.asarray(p_los, dtype=np.float64))
        if np.any((p < 0) | (p > 1)):
            raise ParameterError("p_los must lie in [0, 1]")
    if p.shape != az.shape:
        raise ParameterError(f"C/N0 or p_los shape {p.shape} != az_deg shape {az.shape}")
    ep = (np.zeros(m, np.int64) if epoch_index is None
          else np.atleast_1d(np.asarray(epoch_index)).astype(np.int64))
    if ep.shape != az.shape:
        raise ParameterError(f"epoch_index shape {ep.shape} != az_deg shape {az.shape}")
    if m and ep.min() < 0:
        raise ParameterError("epoch_index must be >= 0")
    ne = int(ep.max()) + 1 if (n_epochs is None and m) else int(n_epochs or 0)
    if ne < 1:
        raise ParameterError("zero-length session: no epochs to score")
    if m and ep.max() >= ne:
        raise ParameterError(f"epoch_index reaches {ep.max()} but n_epochs is {ne}")
    mask = _finite("mask_deg", mask_deg)
    soft = _finite("soft_deg", soft_deg, nonneg=True)
    use = np.isfinite(az) & np.isfinite(el) & np.isfinite(p) & (el >= mask)
    if not use.any():
        raise InsufficientSatellitesError(f"no satellite measurement above the {mask:g} deg mask")
    az, el, p, ep = az[use], el[use], np.ascontiguousarray(p[use]), ep[use]
    step, n_az = _az_step(hgrid.az_deg)
    valid = hgrid.valid if nodes is None else np.asarray(nodes, bool) & hgrid.valid
    ny, nx = valid.shape
    H = np.ascontiguousarray(hgrid.el_deg[valid], dtype=np.float64)
    i0, t = K.azimuth_weights(az, step, n_az)
    sc = np.empty((H.shape[0], ne))
    K.score_nodes(H, i0, t, el, p, ep, ne, soft, sc)
    out = np.full((ne, ny, nx), np.nan)
    out[:, valid] = sc.T
    return out


def _az_step(az_deg):
    az = np.asarray(az_deg, dtype=np.float64)
    n = az.size
    step = 360.0 / n
    if n < 1 or not np.allclose(az, np.arange(n) * step, atol=1e-9):
        raise ParameterError("horizon azimuths must be uniform, starting at 0")
    return step, n


def score_reference(hgrid, az_deg, el_deg, p_los, epoch_index, n_epochs, *, nodes=None,
                    soft_deg: float = 0.0):
    """Plain-numpy reference scorer (a loop over nodes; for tests and benchmarks).

    Same result as :func:`score_grid` with ``p_los=`` and no mask.
    """
    valid = hgrid.valid if nodes is None else np.asarray(nodes, bool) & hgrid.valid
    ny, nx = valid.shape
    az = np.asarray(az_deg, float)
    el = np.asarray(el_deg, float)
    p = np.asarray(p_los, float)
    ep = np.asarray(epoch_index, np.int64)
    out = np.full((n_epochs, ny, nx), np.nan)
    a_ext = np.append(hgrid.az_deg, 360.0)
    for r in range(ny):
        for c in range(nx):
            if not valid[r, c]:
                continue
            h_ext = np.append(hgrid.el_deg[r, c], hgrid.el_deg[r, c, 0])
            h = np.interp(np.mod(az, 360.0), a_ext, h_ext)
            if soft_deg > 0:
                q = 1.0 / (1.0 + np.exp(-(el - h) / soft_deg))
            else:
                q = (el > h).astype(float)
            s = np.where(np.isnan(h), 0.5, q * p + (1 - q) * (1 - p))
            out[:, r, c] = np.bincount(ep, weights=s, minlength=n_epochs)
    return out


# --------------------------------------------------------------------------- estimate

def _estimate(score, xs, ys, cand, estimator, top_k, temperature, n_epochs):
    xx, yy = np.meshgrid(xs, ys)
    s = np.where(cand, score, -np.inf)
    smax = float(np.max(s))
    tol = 1e-9 * max(1.0, abs(smax))
    best = cand & (s >= smax - tol)
    if estimator == "max-mean":
        w = best.astype(float)
    else:
        T = float(n_epochs) if temperature is None else _finite("temperature", temperature,
                                                                positive=True)
        w = np.where(cand, np.exp((s - smax) / T), 0.0)
        if top_k is not None:
            k = int(top_k)
            if k < 1:
                raise ParameterError(f"top_k must be >= 1, got {top_k!r}")
            flat = np.where(cand.ravel(), s.ravel(), -np.inf)
            if k < flat.size:
                thr = np.partition(flat, -k)[-k]
                w = np.where(s >= thr, w, 0.0)
    w = w / w.sum()
    x = float((w * xx).sum())
    y = float((w * yy).sum())
    dx, dy = xx - x, yy - y
    cov = np.array([[(w * dx * dx).sum(), (w * dx * dy).sum()],
                    [(w * dx * dy).sum(), (w * dy * dy).sum()]])
    return x, y, cov, best, w


def _flatness(score, cand, best, n_epochs):
    """Share of candidates at the maximum, and the best-vs-median contrast per epoch."""
    v = score[cand]
    n = int(v.size)
    smax = float(v.max())
    return {"share_best": float(best.sum()) / n,
            "contrast_per_epoch": (smax - float(np.median(v))) / max(int(n_epochs), 1)}


def _is_flat(flat, share, contrast):
    """(flat?, reason) for the two criteria of the module docstring."""
    if flat["share_best"] >= share:
        return True, (f"flat score surface: the max-score nodes are "
                      f"{100 * flat['share_best']:.0f} % of the candidates (>= {100 * share:g} %)")
    if flat["contrast_per_epoch"] < contrast:
        return True, (f"flat score surface: best - median score "
                      f"{flat['contrast_per_epoch']:.3f} satellite/epoch (< {contrast:g})")
    return False, ""


def _spread_about(xs, ys, nodes, x0, y0):
    xx, yy = np.meshgrid(xs, ys)
    dx, dy = xx[nodes] - x0, yy[nodes] - y0
    return np.array([[np.mean(dx * dx), np.mean(dx * dy)], [np.mean(dx * dy), np.mean(dy * dy)]])


def _ellipse_nodes(xs, ys, centre, covariance, k):
    C = np.asarray(covariance, dtype=np.float64)
    if C.shape != (2, 2) or not np.all(np.isfinite(C)):
        raise ParameterError(f"covariance must be a finite 2x2 matrix, got shape {C.shape}")
    try:
        Ci = np.linalg.inv(C)
        ok = np.all(np.linalg.eigvalsh((C + C.T) / 2) > 0)
    except np.linalg.LinAlgError:
        ok = False
    if not ok:
        raise ParameterError("covariance must be symmetric positive definite")
    xx, yy = np.meshgrid(xs, ys)
    d = np.stack([xx - centre[0], yy - centre[1]], axis=-1)
    m2 = np.einsum("...i,ij,...j->...", d, Ci, d)
    return m2 <= k * k


def shadow_match(obs, dsm, initial_xy, *, half_width_m: float = 30.0, spacing_m: float = 1.0,
                 mask_deg: float = 15.0, cn0_mid_dbhz: float = 35.0, cn0_scale_db: float = 3.0,
                 cn0_mid_slope_db: float = 0.0, estimator: str = "max-mean", covariance=None, sigma_k: float = 3.0,
                 per_epoch: bool = False, top_k=None, temperature=None, soft_deg: float = 0.0,
                 p_not_received: float = 0.0, expected=None, dtm=None,
                 building_height_m: float = 2.0, ground_window_m: float = 40.0,
                 observer_height_m: float = 1.5, step_deg: float = 1.0,
                 max_distance_m: float = 300.0, obs_north: str = "true",
                 hgrid=None, flat_fallback: bool = True, flat_share: float = 0.5,
                 flat_contrast: float = 1.0) -> ShadowMatchResult:
    """Grid shadow matching of one static session (module docstring).

    Parameters
    ----------
    obs : pandas.DataFrame
        Measurement table: ``sv, az_deg, el_deg, cn0_dbhz`` and ``gps_time_ns``
        (or ``epoch``) per row -- from ``add_sv_states`` + ``add_el_az``, or the
        simulator.
    dsm : path-like or (ndarray, Grid)
        Surface model (its CRS is the map CRS of every coordinate).
    initial_xy : (float, float)
        Initial position in the DSM CRS (the phone's fix, a WLS fix...).
    half_width_m, spacing_m : float
        Candidate grid (default +-30 m at 1 m = 3,721 nodes).
    mask_deg : float
        Elevation mask (deg); satellites below are ignored.
    cn0_mid_dbhz, cn0_scale_db : float
        Logistic C/N0 -> LOS probability.
    cn0_mid_slope_db : float
        Elevation dependence of the middle (:func:`measurement_arrays`).
    estimator : {"max-mean", "weighted"}
    covariance : array_like (2, 2), optional
        Covariance of ``initial_xy`` in map coordinates (m^2); candidates are
        restricted to its ``sigma_k`` ellipse.
    sigma_k : float
        Ellipse size in standard deviations.
    per_epoch : bool
        Keep the per-epoch score surfaces.
    top_k, temperature
        Options of the weighted estimator.
    soft_deg : float
        Soft predicted visibility (0 = hard, the classic method).
    p_not_received : float
        LOS probability of a satellite expected but not received.
    expected : pandas.DataFrame, optional
        Satellites in the sky per epoch (see :func:`measurement_arrays`).
    dtm, building_height_m, ground_window_m
        Building-node test (module docstring).
    observer_height_m, step_deg, max_distance_m
        Horizon options.
    obs_north : {"true", "grid"}
        North reference of ``obs["az_deg"]`` (``add_el_az`` and the
        simulator give true azimuths); converted to the horizons' (grid)
        reference with the meridian convergence.
    hgrid : (HorizonGrid, ndarray of bool), optional
        Precomputed :func:`candidate_horizons` output (reuse across sessions).
    flat_fallback : bool, default True
        Return the initial position, flagged ``fallback=True``, when the
        score surface is flat (module docstring, "Flat surface"); False
        keeps the classic estimate whatever the surface.
    flat_share : float, default 0.5
        Flat when the max-score nodes are at least this share of the
        candidates (in (0, 1]).
    flat_contrast : float, default 1.0
        Flat when ``(S_max - S_median) / n_epochs`` (satellites per epoch
        the best node explains beyond the median node) is below this
        (>= 0; 0 disables this criterion).

    Returns
    -------
    ShadowMatchResult
        ``fallback``, ``fallback_reason`` and ``flatness`` say whether the
        initial position was returned; they are also in ``params``.

    Raises
    ------
    ParameterError
        Zero-length session, bad options.
    InsufficientSatellitesError
        No satellite above the mask.
    CoverageError
        The grid is outside the DSM, or no candidate node is left.
    """
    one_of("estimator", estimator, ESTIMATORS)
    try:
        x0, y0 = (float(v) for v in initial_xy)
    except (TypeError, ValueError):
        raise ParameterError(f"initial_xy must be (x, y), got {initial_xy!r}") from None
    if not (math.isfinite(x0) and math.isfinite(y0)):
        raise ParameterError(f"initial_xy must be finite, got {initial_xy!r}")
    if not isinstance(flat_fallback, (bool, np.bool_)):
        raise ParameterError(f"flat_fallback must be True or False, got {flat_fallback!r}")
    fshare = _finite("flat_share", flat_share, positive=True)
    if fshare > 1:
        raise ParameterError(f"flat_share must be in (0, 1], got {flat_share!r}")
    fcon = _finite("flat_contrast", flat_contrast, nonneg=True)
    meas = measurement_arrays(obs, mask_deg=mask_deg, cn0_mid_dbhz=cn0_mid_dbhz,
                              cn0_scale_db=cn0_scale_db, p_not_received=p_not_received,
                              expected=expected, cn0_mid_slope_db=cn0_mid_slope_db)
    if hgrid is None:
        hg, cand = candidate_horizons(dsm, x0, y0, half_width_m=half_width_m, spacing_m=spacing_m,
                                      dtm=dtm, building_height_m=building_height_m,
                                      ground_window_m=ground_window_m,
                                      observer_height_m=observer_height_m, step_deg=step_deg,
                                      max_distance_m=max_distance_m)
    else:
        hg, cand = hgrid
    if covariance is not None:
        k = _finite("sigma_k", sigma_k, positive=True)
        cand = cand & _ellipse_nodes(hg.xs, hg.ys, (x0, y0), covariance, k)
    if not cand.any():
        raise CoverageError("no candidate node left (all outside the DSM, in buildings or "
                            "outside the covariance ellipse)")
    ne = len(meas["epochs"])
    az = horizon_azimuth(meas["az_deg"], obs_north, hg.params.get("north", "grid"), hg.crs,
                         float(np.mean(hg.xs)), float(np.mean(hg.ys)))
    se = score_grid(hg, az, meas["el_deg"], p_los=meas["p_los"],
                    epoch_index=meas["epoch_index"], n_epochs=ne, nodes=cand,
                    mask_deg=-90.0, soft_deg=soft_deg)
    score = se.sum(axis=0)
    x, y, cov, best, w = _estimate(score, hg.xs, hg.ys, cand, estimator, top_k, temperature, ne)
    flat = _flatness(score, cand, best, ne)
    fb, why = False, ""
    if flat_fallback:
        fb, why = _is_flat(flat, fshare, fcon)
    if fb:
        # No position information: the initial position, with the spread of the
        # nodes the surface cannot tell apart from it.
        x, y = x0, y0
        cov = _spread_about(hg.xs, hg.ys, best, x0, y0)
    params = dict(initial_x=x0, initial_y=y0, half_width_m=float(half_width_m),
                  spacing_m=float(spacing_m), mask_deg=float(mask_deg),
                  cn0_mid_dbhz=float(cn0_mid_dbhz), cn0_scale_db=float(cn0_scale_db),
                  cn0_mid_slope_db=float(cn0_mid_slope_db), estimator=estimator, sigma_k=float(sigma_k),
                  covariance=None if covariance is None else np.asarray(covariance).tolist(),
                  top_k=top_k, temperature=temperature, soft_deg=float(soft_deg),
                  p_not_received=float(p_not_received), obs_north=obs_north,
                  building_height_m=float(building_height_m),
                  ground_window_m=float(ground_window_m), n_epochs=ne,
                  n_measurements=int(meas["az_deg"].size), n_candidates=int(cand.sum()),
                  flat_fallback=bool(flat_fallback), flat_share=fshare, flat_contrast=fcon,
                  fallback=bool(fb), fallback_reason=why, flatness=dict(flat),
                  horizon={k: v for k, v in hg.params.items()})
    return ShadowMatchResult(xs=hg.xs, ys=hg.ys, score=np.where(cand, score, np.nan), valid=cand,
                             score_epochs=se if per_epoch else None, epochs=meas["epochs"],
                             x=x, y=y, cov=cov, n_best=int(best.sum()), best=best, weights=w,
                             params=params, crs=hg.crs, fallback=bool(fb), fallback_reason=why,
                             flatness=flat)


# --------------------------------------------------------------------------- hybrid

@dataclass
class HybridResult:
    """Outcome of :func:`hybrid_match`.

    Attributes
    ----------
    shadow : ShadowMatchResult
        The grid shadow-matching step.
    skymask : gisvis.skymask.SkyMask
        Sky mask at the shadow-matching position.
    predicted : pandas.DataFrame
        Table 1's sky input at that position (:attr:`gisvis.method.run.MethodResult.predicted`).
    combined : pandas.DataFrame
        :func:`gisvis.method.combine.combine_with_skymask` table.
    selected : list of str
        Satellites used for the final WLS.
    fixes : pandas.DataFrame or None
        Per-epoch WLS fixes with the selected satellites (None when they
        cannot give a fix).
    """

    shadow: ShadowMatchResult
    skymask: object
    predicted: object
    combined: object
    selected: list
    fixes: object

    @property
    def fallback(self) -> bool:
        """True when the shadow matching fell back to the initial position."""
        return bool(self.shadow.fallback)


def hybrid_match(obs, dsm, initial_xy, *, shadow=None, classes=None, prc_series=None, fixes_all=None,
                 corr_min: float = 0.4, selected_clocks: str = "held-isb", **shadow_kwargs) -> HybridResult:
    """Shadow matching, then the paper's method at the matched position.

    The best grid position replaces the phone's fix as the initial position of
    the paper's method, :func:`gisvis.method.run.run_method` (the same function
    ``gisvis position`` runs): the sky mask is recomputed there, combined with
    the signal classification (Table 1) and a WLS solution is computed with the
    selected satellites.  When the shadow matching fell back on a flat score
    surface (``shadow.fallback``), its position is ``initial_xy`` itself, so the
    hybrid is then exactly the paper's selection at the initial position
    (``HybridResult.fallback``).

    Parameters
    ----------
    obs : pandas.DataFrame
        Measurement table (the columns :func:`shadow_match` and
        :func:`gisvis.method.run.run_method` need).
    dsm : path-like or (ndarray, Grid)
    initial_xy : (float, float)
    shadow : ShadowMatchResult, optional
        Reuse a finished shadow-matching run.
    classes, prc_series : pandas.DataFrame, optional
        Precomputed :func:`~gisvis.method.classify.classify_signals` and
        :func:`~gisvis.method.classify.prc_series` tables of this session
        (both or neither; default: computed by ``run_method``).
    fixes_all : pandas.DataFrame, optional
        Precomputed all-satellite fixes (their inter-system biases are held).
    corr_min : float
        Candidate correlation threshold (0.4).
    selected_clocks : {"held-isb", "constellation"}, default "held-isb"
        Clock model of the selected WLS (:mod:`gisvis.method.select`).
    **shadow_kwargs
        Passed to :func:`shadow_match`; its ``observer_height_m``,
        ``step_deg``, ``max_distance_m`` and ``obs_north`` also shape the
        sky mask at the matched position.

    Returns
    -------
    HybridResult
    """
    from gisvis.method.run import run_method

    sm = shadow if shadow is not None else shadow_match(obs, dsm, initial_xy, **shadow_kwargs)
    hkw = {k: shadow_kwargs[k] for k in ("observer_height_m", "step_deg", "max_distance_m")
           if k in shadow_kwargs}
    obs_north = shadow_kwargs.get("obs_north", sm.params.get("obs_north", "true"))
    m = run_method(obs, dsm=dsm, initial_xy=(sm.x, sm.y), fixes_all=fixes_all, classes=classes,
                   prc=prc_series, corr_min=corr_min, selected_clocks=selected_clocks,
                   obs_north=obs_north, **hkw)
    return HybridResult(shadow=sm, skymask=m.skymask, predicted=m.predicted, combined=m.combined,
                        selected=m.selected, fixes=m.fixes_selected)
