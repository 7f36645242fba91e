"""QGIS styles for a whole run folder (layer 10, review).

The styles themselves (QML text, ``.qml`` sidecars, GeoPackage ``layer_styles``) are
built in :mod:`gisvis.io.styles`, which the vector writer uses for every GeoPackage it
writes; this module only walks a run's outputs and styles what an older run, or a file
written by another tool, lacks.  :func:`style_gpkg`, :func:`write_raster_qml` and
:func:`write_vector_qml` are those of :mod:`gisvis.io.styles`, re-exported here for the
review code that always found them here.
"""

from __future__ import annotations

import json
from pathlib import Path

from gisvis.errors import InputFormatError
from gisvis.io.styles import style_gpkg, write_raster_qml, write_vector_qml

__all__ = ["style_outputs", "style_gpkg", "write_raster_qml", "write_vector_qml"]

#: Feature ``layer`` values of a sky-mask GeoJSON (:func:`gisvis.io.vector.write_geojson`
#: of the sky-mask layers): polygons styled by the ``skymask_geojson`` QML, plus stations.
_SKYMASK_GEOJSON_LAYERS = ("skymask_footprint", "skymask_glyph", "station")


def _run_files(run_dir: Path, patterns):
    """Files of a run folder and its direct subfolders (hidden ones skipped)."""
    dirs = [run_dir] + sorted(q for q in run_dir.iterdir() if q.is_dir()
                              and not q.name.startswith(".") and q.name != "figures")
    out = []
    for d in dirs:
        for pat in patterns:
            out += [p for p in sorted(d.glob(pat)) if not p.name.startswith(".")
                    and ".partial" not in p.name]
    return out


def style_outputs(run_dir) -> dict:
    """Style every gisvis output in a folder (and its direct subfolders) for QGIS.

    * ``*.gpkg`` -- :func:`style_gpkg` (sky masks, position layers; a no-op change for
      the GeoPackages gisvis writes, which carry their styles already);
    * GeoTIFFs -- :func:`write_raster_qml` (``kind="score"`` when the name
      contains ``score``, else ``"dsm"``);
    * ``*.geojson`` of sky masks (every feature's ``layer`` property a
      ``skymask_*`` layer or ``station``, at least one polygon) -- a categorised
      polygon ``.qml``.  The mixed position GeoJSON is left alone (QGIS splits it by
      geometry type; its GeoPackage twin carries the styles).

    Parameters
    ----------
    run_dir : path-like
        An existing folder.

    Returns
    -------
    dict of str -> list
        Path of each styled file -> what was styled (layer names, or the QML path).

    Raises
    ------
    InputFormatError
        ``run_dir`` is not a folder.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InputFormatError(f"{run_dir}: no such folder")
    done = {}
    for p in _run_files(run_dir, ["*.gpkg"]):
        done[str(p)] = style_gpkg(p)
    for p in _run_files(run_dir, ["*.tif", "*.tiff"]):
        kind = "score" if "score" in p.stem.lower() else "dsm"
        done[str(p)] = [str(write_raster_qml(p, kind))]
    for p in _run_files(run_dir, ["*.geojson"]):
        try:
            doc = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        feats = doc.get("features") if isinstance(doc, dict) else None
        if not (isinstance(feats, list) and all(isinstance(f, dict) for f in feats)):
            continue  # JSON, but no GeoJSON feature collection: not a sky mask
        layers = {str((f.get("properties") or {}).get("layer", "")) for f in feats}
        if (feats and layers <= set(_SKYMASK_GEOJSON_LAYERS)
                and any(v.startswith("skymask_") for v in layers)):
            done[str(p)] = [str(write_vector_qml(p, "skymask_geojson"))]
    return done
