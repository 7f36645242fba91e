"""Writing the bundled sample scene (a face: it runs the DEM engine on the sample's points).

:mod:`gisvis.sample` holds the scene's geometry and the paths of its committed files;
this module writes them (``python sample_dem/make_sample.py`` calls it).
"""

from __future__ import annotations

import csv
import datetime as _dt
from pathlib import Path

import numpy as np

from gisvis._validate import one_of
from gisvis.errors import ParameterError
from gisvis.sample import (CAMPUS_CRS, CAMPUS_ORIGIN, CLASS_GROUND, DENSITY_PER_M2, LAS_SCALE_M, NOISE_M, SEED, FILE_NAMES,
                           check_bbox, campus_point_cloud, campus_stations, campus_surface)

__all__ = ["make_sample_scene"]


def _write_laz(path, pts: dict, *, overwrite: bool) -> Path:
    import laspy
    import pyproj

    from gisvis.provenance import atomic_output

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([LAS_SCALE_M] * 3)
    header.offsets = np.array([CAMPUS_ORIGIN[0], CAMPUS_ORIGIN[1], 0.0])
    header.add_crs(pyproj.CRS(CAMPUS_CRS))
    # Fixed metadata so regeneration is byte-identical.
    header.creation_date = _dt.date(2024, 1, 1)
    header.generating_software = "gisvis sample scene"
    header.system_identifier = "gisvis synthetic"
    las = laspy.LasData(header)
    las.x = pts["x"]
    las.y = pts["y"]
    las.z = pts["z"]
    las.classification = pts["classification"]
    las.return_number = pts["return_number"]
    las.number_of_returns = pts["number_of_returns"]
    las.intensity = pts["intensity"]
    with atomic_output(path, overwrite) as tmp:
        las.write(str(tmp), do_compress=True, laz_backend=laspy.LazBackend.Lazrs)
    return Path(path)


def _analytic_raster(path, *, dtm: bool, bbox, overwrite: bool) -> Path:
    """Rasterise the analytic surface at 0.5 m cell centres (fallback without the DEM stage)."""
    from gisvis.grid import aligned_grid
    from gisvis.provenance import provenance_json
    from gisvis.io.raster import write_raster

    xmin, ymin, xmax, ymax = bbox
    grid = aligned_grid(xmin, ymin, xmax - 1e-9, ymax - 1e-9, 0.5, CAMPUS_CRS)
    xs, ys = grid.cell_centers()
    z_dsm, z_dtm, _ = campus_surface(xs[None, :], ys[:, None])
    tags = {"gisvis_provenance": provenance_json(
        {"source": "gisvis.sample.campus_surface (analytic)", "surface": "dtm" if dtm else "dsm",
         "res_m": 0.5})}
    return write_raster(path, z_dtm if dtm else z_dsm, grid, tags=tags, overwrite=overwrite)


def _write_stations(csv_path, prj_path, *, overwrite: bool) -> None:
    from pyproj import CRS

    from gisvis.provenance import atomic_output

    with atomic_output(csv_path, overwrite) as tmp:
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(["station_id", "x_m", "y_m", "height_m", "environment"])
            for s in campus_stations():
                w.writerow([s["station_id"], f"{s['x_m']:.3f}", f"{s['y_m']:.3f}",
                            f"{s['height_m']:.2f}", s["environment"]])
    with atomic_output(prj_path, overwrite) as tmp:
        tmp.write_text(CRS(CAMPUS_CRS).to_wkt("WKT2_2019") + "\n", encoding="utf-8")


def make_sample_scene(out_dir, *, density_per_m2: float = DENSITY_PER_M2, seed: int = SEED,
                      noise_m: float = NOISE_M, bbox=None, dsm: bool = True, dtm: bool = True,
                      dsm_source: str = "pointcloud", overwrite: bool = False,
                      quiet: bool = True) -> dict[str, Path]:
    """Generate the sample scene's files into a folder.

    With the defaults this reproduces the committed ``sample_dem/`` files.

    Parameters
    ----------
    out_dir : path-like
        Existing folder to write into.
    density_per_m2, seed, noise_m, bbox
        Point-cloud parameters, see :func:`campus_point_cloud`.
    dsm, dtm : bool
        Also write ``campus_dsm.tif`` (all points) and ``campus_dtm.tif``
        (class 2 only), 0.5 m.
    dsm_source : {"pointcloud", "analytic"}
        ``"pointcloud"`` builds the rasters from the LAZ with
        :func:`gisvis.dem.build.build_dem` (TIN, 0.5 m); ``"analytic"``
        samples :func:`campus_surface` at the cell centres.
    overwrite : bool
        Replace existing files.
    quiet : bool
        Silence progress output of the DEM stage.

    Returns
    -------
    dict of pathlib.Path
        Keys ``laz``, ``stations``, ``stations_prj`` and, when written, ``dsm``, ``dtm``.
    """
    from gisvis.provenance import check_output

    one_of("dsm_source", dsm_source, ("pointcloud", "analytic"))
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise ParameterError(f"output folder {out_dir} does not exist")
    bbox = check_bbox(bbox)
    paths = {k: out_dir / v for k, v in FILE_NAMES.items()}
    if not dsm:
        paths.pop("dsm")
    if not dtm:
        paths.pop("dtm")
    for p in paths.values():  # fail before doing any work
        check_output(p, overwrite)
    build_dem = None
    if dsm_source == "pointcloud" and (dsm or dtm):
        try:
            from gisvis.dem.build import build_dem
        except ImportError as exc:
            raise ParameterError("dsm_source='pointcloud' needs gisvis.dem.build "
                                 f"({exc}); use dsm_source='analytic'") from None

    pts = campus_point_cloud(density_per_m2=density_per_m2, seed=seed, noise_m=noise_m, bbox=bbox)
    _write_laz(paths["laz"], pts, overwrite=overwrite)
    for key, classes in (("dsm", None), ("dtm", [CLASS_GROUND])):
        if key not in paths:
            continue
        if build_dem is None:
            _analytic_raster(paths[key], dtm=key == "dtm", bbox=bbox, overwrite=overwrite)
        else:
            build_dem(paths["laz"], paths[key], res_m=0.5, crs=CAMPUS_CRS, method="tin",
                      classes=classes, dedup="max", overwrite=overwrite, quiet=quiet)
    _write_stations(paths["stations"], paths["stations_prj"], overwrite=overwrite)
    return paths
