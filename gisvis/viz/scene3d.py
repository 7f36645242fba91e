"""3D scene of a station: surface, observer, skyline barrier fan and satellite rays.

The scene is a :class:`pyvista.MultiBlock` with the blocks

* ``surface`` -- the DSM around the observer as a structured grid (point data
  ``z_m``; nodata filled with the lowest valid height so the grid stays
  connected) or the given TIN/mesh,
* ``observer`` -- one point per station (``station_id`` in field data),
* ``fan`` -- the skyline barrier fan(s) (:meth:`gisvis.skymask.SkyMask.barrier_mesh`),
* ``rays`` -- one line per satellite from the observer towards it (cell data
  ``los``: 1 line of sight, 0 NLOS; ``az_deg``, ``el_deg``; field data ``sv``),
  present only when satellite directions are given.

Writing the ``.vtm`` file needs no OpenGL; the screenshot does.  Rendering is
off-screen (``pyvista.Plotter(off_screen=True)``); use
:func:`rendering_available` first on machines that may lack a GL library --
it probes in a subprocess so that a crashing driver cannot take the caller down.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from gisvis.errors import OutputExistsError, ParameterError
from gisvis.provenance import atomic_output, check_output

__all__ = ["scene3d", "rendering_available", "write_vtm", "sv_unit_vectors", "LOS_COLOR",
           "NLOS_COLOR"]

LOS_COLOR = "#009E73"
NLOS_COLOR = "#D55E00"

_PROBE = r"""
import pyvista as pv
pl = pv.Plotter(off_screen=True, window_size=(64, 48))
pl.add_mesh(pv.Sphere(), color="red")
img = pl.screenshot(return_img=True)
pl.close()
print("OK", float(img.std()))
"""


def rendering_available(timeout_s: float = 120.0) -> bool:
    """Whether off-screen pyvista rendering works here (probed in a subprocess).

    Returns False when the probe crashes, hangs past ``timeout_s`` or renders
    a blank image.
    """
    try:
        r = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                           timeout=timeout_s)
    except (subprocess.TimeoutExpired, OSError):
        return False
    if r.returncode != 0:
        return False
    for line in r.stdout.splitlines():
        if line.startswith("OK"):
            return float(line.split()[1]) > 0
    return False


def sv_unit_vectors(az_deg, el_deg) -> np.ndarray:
    """Unit vectors (east, north, up) towards azimuth/elevation, shape (n, 3)."""
    az = np.radians(np.asarray(az_deg, dtype=np.float64))
    el = np.radians(np.asarray(el_deg, dtype=np.float64))
    return np.column_stack([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)])


def _sv_table(sv_dirs):
    """(names, az, el) from a table (last row per sv) or an (n, 2) array."""
    if sv_dirs is None:
        return [], np.empty(0), np.empty(0)
    if hasattr(sv_dirs, "columns"):
        missing = [c for c in ("az_deg", "el_deg") if c not in sv_dirs.columns]
        if missing:
            raise ParameterError(f"sv_dirs lacks column(s) {missing}")
        t = sv_dirs
        if "sv" in t.columns:
            if "gps_time_ns" in t.columns:
                t = t.sort_values("gps_time_ns", kind="stable")
            t = t.groupby(t["sv"].astype(str), sort=True).tail(1)
            t = t.iloc[np.argsort(t["sv"].astype(str).to_numpy(), kind="stable")]
            names = t["sv"].astype(str).tolist()
        else:
            names = [str(i) for i in range(len(t))]
        return names, t["az_deg"].to_numpy(np.float64), t["el_deg"].to_numpy(np.float64)
    a = np.asarray(sv_dirs, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ParameterError(f"sv_dirs must be a table or an (n, 2) array of az, el; got {a.shape}")
    return [str(i) for i in range(len(a))], a[:, 0], a[:, 1]


def _surface_from_dsm(dsm, centre, radius_m, max_points):
    import pyvista as pv

    from gisvis.viz.mapfig import load_grid_array

    if isinstance(dsm, pv.DataSet):
        return dsm.copy()
    a, grid = load_grid_array(dsm)
    x0, y0 = centre
    r0, c0 = grid.rowcol(x0 - radius_m, y0 + radius_m)
    r1, c1 = grid.rowcol(x0 + radius_m, y0 - radius_m)
    r0, c0 = max(int(math.floor(r0)), 0), max(int(math.floor(c0)), 0)
    r1, c1 = min(int(math.ceil(r1)), grid.height), min(int(math.ceil(c1)), grid.width)
    if r1 - r0 < 2 or c1 - c0 < 2:
        raise ParameterError("the scene window does not overlap the DSM")
    sub = a[r0:r1, c0:c1]
    stride = max(1, int(math.ceil(math.sqrt(sub.size / max_points))))
    sub = sub[::stride, ::stride]
    rows = np.arange(r0, r1, stride) + 0.5
    cols = np.arange(c0, c1, stride) + 0.5
    xs = grid.x0 + cols * grid.res
    ys = grid.y_top - rows * grid.res
    ok = np.isfinite(sub)
    if not ok.any():
        raise ParameterError("the DSM is all nodata around the observer")
    z = np.where(ok, sub, np.nanmin(sub))
    X, Y = np.meshgrid(xs, ys)
    sg = pv.StructuredGrid(X, Y, z)
    # StructuredGrid orders points x-fastest in Fortran order of the (ny, nx) arrays
    sg.point_data["z_m"] = z.ravel(order="F")
    sg.point_data["valid"] = ok.ravel(order="F").astype(np.uint8)
    sg.field_data["stride"] = [stride]
    return sg


def _rays(observer, names, az, el, los, length_m):
    import pyvista as pv

    o = np.asarray(observer, dtype=np.float64)
    u = sv_unit_vectors(az, el)
    pts = np.empty((2 * len(az), 3))
    pts[0::2] = o
    pts[1::2] = o + length_m * u
    lines = np.column_stack([np.full(len(az), 2), np.arange(0, 2 * len(az), 2),
                             np.arange(1, 2 * len(az), 2)]).ravel()
    rays = pv.PolyData(pts, lines=lines)
    rays.cell_data["los"] = np.asarray(los, dtype=np.uint8)
    rays.cell_data["az_deg"] = az
    rays.cell_data["el_deg"] = el
    rays.field_data["sv"] = names
    return rays


def _fan(mask):
    """The mask's barrier fan; VTK field data must be ASCII, some CRS WKTs are not."""
    import dataclasses

    try:
        return mask.barrier_mesh()
    except ValueError:
        fan = dataclasses.replace(mask, crs=None).barrier_mesh()
        wkt = mask.crs.to_wkt("WKT2_2019") if mask.crs is not None else ""
        fan.field_data["crs_wkt"] = [wkt.encode("ascii", "backslashreplace").decode("ascii")]
        return fan


def write_vtm(scene, path, *, overwrite: bool = False) -> Path:
    """Write a MultiBlock as ``path`` (.vtm) plus its folder of blocks, atomically.

    Both are written in a temporary folder beside ``path`` and moved into place
    when complete.
    """
    path = Path(path)
    if path.suffix.lower() != ".vtm":
        raise ParameterError(f"scene file must end in .vtm, got {path.name!r}")
    check_output(path, overwrite)
    folder = path.with_suffix("")
    if folder.exists() and not overwrite:
        raise OutputExistsError(f"{folder} exists; pass overwrite=True to replace it")
    tmpdir = Path(tempfile.mkdtemp(prefix=f".{path.stem}.", suffix=".partial", dir=path.parent))
    try:
        scene.save(str(tmpdir / path.name), binary=True)
        if folder.exists():
            shutil.rmtree(folder)
        if (tmpdir / folder.name).exists():
            os.replace(tmpdir / folder.name, folder)
        os.replace(tmpdir / path.name, path)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
    return path


def _render(scene, screenshot, overwrite, window_size):
    import pyvista as pv

    pl = pv.Plotter(off_screen=True, window_size=tuple(window_size))
    try:
        pl.set_background("white")
        surf = scene["surface"]
        scalars = "z_m" if "z_m" in surf.point_data else None
        pl.add_mesh(surf, scalars=scalars, cmap="terrain", show_scalar_bar=False,
                    smooth_shading=False)
        if scene.get("fan") is not None:
            pl.add_mesh(scene["fan"], color="#56B4E9", opacity=0.35, show_edges=False)
        if scene.get("rays") is not None and scene["rays"].n_cells:
            rays = scene["rays"]
            for flag, col in ((1, LOS_COLOR), (0, NLOS_COLOR)):
                sel = rays.extract_cells(np.flatnonzero(rays.cell_data["los"] == flag))
                if sel.n_cells:
                    pl.add_mesh(sel, color=col, line_width=3)
        obs = scene["observer"]
        pl.add_mesh(obs, color="#FFD400", point_size=14, render_points_as_spheres=True)
        b = surf.bounds
        cx, cy = obs.points[0, 0], obs.points[0, 1]
        span = max(b[1] - b[0], b[3] - b[2])
        zc = obs.points[0, 2]
        pl.camera_position = [(cx - 0.5 * span, cy - 0.9 * span, zc + 1.2 * span),
                              (cx, cy, zc), (0, 0, 1)]
        with atomic_output(screenshot, overwrite) as tmp:
            pl.screenshot(str(tmp))
    finally:
        pl.close()
    return Path(screenshot)


def scene3d(dsm, mask, *, sv_dirs=None, los=None, screenshot=None, scene_file=None,
            overwrite: bool = False, radius_m: float | None = None,
            ray_length_m: float | None = None, max_points: int = 200_000,
            window_size=(1200, 900)):
    """Build (and optionally render and save) the 3D scene of a station.

    Parameters
    ----------
    dsm : path-like, (ndarray, Grid) or pyvista.DataSet
        Surface: a DSM (cropped to ``radius_m`` around the observer and
        subsampled to at most ``max_points`` points) or a TIN mesh used as is.
    mask : gisvis.skymask.SkyMask or sequence of SkyMask
        Station(s); the first one's observer is the origin of the rays.
    sv_dirs : DataFrame (``sv, az_deg, el_deg``; the last epoch per satellite)
        or (n, 2) array of azimuth, elevation, optional
        Satellite directions.
    los : array_like of bool, or dict sv -> bool, optional
        Line of sight per satellite; default: above the (first) mask.
    screenshot : path-like, optional
        PNG to render (needs OpenGL; see :func:`rendering_available`).
    scene_file : path-like, optional
        ``.vtm`` to write (ParaView / ``pyvista.read``).
    overwrite : bool
    radius_m : float, optional
        Half-width of the surface window; default the largest finite
        obstruction distance of the masks plus 10 m, at most 300 m.
    ray_length_m : float, optional
        Length of the drawn rays; default ``radius_m``.

    Returns
    -------
    pyvista.MultiBlock
        Blocks ``surface``, ``observer``, ``fan`` and, with ``sv_dirs``, ``rays``.
    """
    import pyvista as pv

    from gisvis.skymask import SkyMask

    masks = [mask] if isinstance(mask, SkyMask) else list(mask)
    if not masks or not all(isinstance(m, SkyMask) for m in masks):
        raise ParameterError("scene3d needs a SkyMask or a sequence of SkyMasks")
    for p in (screenshot, scene_file):
        if p is not None:
            check_output(p, overwrite)
    obs0 = masks[0].observer
    if radius_m is None:
        d = np.concatenate([m.dist_m[np.isfinite(m.dist_m)] for m in masks])
        far = max((abs(m.observer[0] - obs0[0]) + abs(m.observer[1] - obs0[1]) for m in masks))
        radius_m = min(float(d.max()) + 10.0 if d.size else 100.0, 300.0) + far
    if not (radius_m > 0):
        raise ParameterError(f"radius_m must be > 0, got {radius_m!r}")
    scene = pv.MultiBlock()
    scene["surface"] = _surface_from_dsm(dsm, obs0[:2], float(radius_m), int(max_points))
    opts = pv.PolyData(np.array([m.observer for m in masks], dtype=np.float64))
    opts.field_data["station_id"] = [m.station_id for m in masks]
    scene["observer"] = opts
    fans = [_fan(m) for m in masks]
    fan = fans[0] if len(fans) == 1 else pv.merge(fans)
    scene["fan"] = fan
    names, az, el = _sv_table(sv_dirs)
    if len(names):
        if los is None:
            vis, _ = masks[0].is_visible(az, el)
            los_arr = np.asarray(vis, bool)
        elif isinstance(los, dict):
            los_arr = np.array([bool(los.get(n, False)) for n in names])
        else:
            los_arr = np.asarray(los, dtype=bool).ravel()
            if los_arr.shape != (len(names),):
                raise ParameterError(f"los has {los_arr.size} values for {len(names)} satellites")
        length = float(ray_length_m) if ray_length_m is not None else float(radius_m)
        scene["rays"] = _rays(obs0, names, az, el, los_arr, length)
    if scene_file is not None:
        write_vtm(scene, scene_file, overwrite=overwrite)
    if screenshot is not None:
        _render(scene, screenshot, overwrite, window_size)
    return scene
