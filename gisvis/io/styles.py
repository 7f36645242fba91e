"""QGIS styles of every gisvis output (layer 2, io): QML text, ``.qml`` files, ``layer_styles``.

The vector writer (:mod:`gisvis.io.vector`) stores these styles in every GeoPackage it
writes; :func:`gisvis.viz.styles.style_outputs` styles a whole run folder with them.
QGIS opens a layer with its default style when one is stored

* in the GeoPackage's ``layer_styles`` table (``useAsDefault = 1``) -- written
  by :func:`style_gpkg` for every known layer it finds, or
* in a ``.qml`` file beside the data source with the same base name
  (``campus_dsm.tif`` -> ``campus_dsm.qml``) -- written by
  :func:`write_raster_qml` and :func:`write_vector_qml`.

Known layers (matched by name, a prefix such as ``batch_`` allowed) and the
fields their styles use -- those of the :func:`gisvis.pipelines.position.run_position`
GeoPackage (:mod:`gisvis.pipelines.position_layers`) and of the sky-mask batches:

==================  ========  ===================================================
layer               geometry  style
==================  ========  ===================================================
skymask_footprint   polygon   semi-transparent blue fill (visible range)
skymask_glyph       polygon   semi-transparent green fill (sky-plot glyph)
skyline             line      dark line
barrier_points      point     small grey dots
station             point     yellow triangle labelled by ``station_id``
fixes               point     dots categorised by ``solution``
means               point     crosses categorised by ``solution`` (session means;
                              also ``session_means``)
error_vectors       line      arrows truth -> mean categorised by ``solution``
truth               point     white star
initial_position    point     grey diamond
satellites          point     dots categorised by ``final_class`` (``selected`` /
                              ``excluded``), label ``sv``
==================  ========  ===================================================

Rasters: ``kind="dsm"`` -- single-band pseudocolour with a terrain ramp,
``kind="score"`` -- a heat ramp; both stretched over the data's min/max.

The QML is the QGIS 3 format with ``<prop k= v=>`` symbol-layer properties,
which every QGIS 3 release reads.
"""

from __future__ import annotations

import json
import sqlite3
import xml.etree.ElementTree as ET
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from gisvis.errors import InputFormatError, ParameterError
from gisvis.provenance import atomic_output

__all__ = ["style_gpkg", "write_raster_qml", "write_vector_qml", "layer_qml", "raster_qml",
           "known_layer", "STYLE_NAME", "LAYER_STYLES", "SOLUTIONS",
           "GNSS_LAYERS", "SOLUTION_FIELD", "FINAL_CLASSES", "SV_CLASSES", "CLASS_COLORS"]

STYLE_NAME = "gisvis"
QGIS_VERSION = "3.22.0-Białowieża"

#: Solutions (field ``solution``) -> (label, colour).
SOLUTIONS = {
    "wls_all": ("WLS, all satellites", "#D55E00"),
    "selected": ("WLS, selected satellites (SM)", "#0072B2"),
    "shadow": ("shadow matching", "#CC79A7"),
}

#: Field holding the solution name in the GNSS layers.
SOLUTION_FIELD = "solution"

#: Final satellite classes (sky mask x signal classification), in legend order.
SV_CLASSES = ("selected", "candidate accepted", "candidate rejected", "excluded by signal",
              "below the mask", "visible", "unclassified")

#: Class -> colour (colour-blind safe Okabe-Ito palette), the same in the QGIS styles and
#: the figures (:mod:`gisvis.viz.figure` uses these).
CLASS_COLORS = {
    "selected": "#009E73",            # green
    "candidate accepted": "#0072B2",  # blue
    "candidate rejected": "#E69F00",  # orange
    "excluded by signal": "#D55E00",  # vermillion
    "below the mask": "#7F7F7F",      # grey
    "visible": "#009E73",             # above the mask, no signal classification
    "unclassified": "#CC79A7",
}

#: Final classes of the ``satellites`` layer (field ``final_class``) -> (label, colour).
FINAL_CLASSES = {
    "selected": ("selected (LOS)", CLASS_COLORS["selected"]),
    "excluded": ("excluded (NLOS / signal-invisible)", CLASS_COLORS["excluded by signal"]),
}

#: Layer names of the GNSS results (:data:`LAYER_STYLES` styles them).
GNSS_LAYERS = ("fixes", "means", "session_means", "error_vectors", "truth", "initial_position",
               "satellites")


def _rgba(hex_color: str, alpha: int = 255) -> str:
    h = hex_color.lstrip("#")
    return f"{int(h[0:2], 16)},{int(h[2:4], 16)},{int(h[4:6], 16)},{int(alpha)}"


# -- XML builders -------------------------------------------------------------------------
def _sym_layer(parent, cls: str, props: dict):
    lay = ET.SubElement(parent, "layer", {"class": cls, "enabled": "1", "locked": "0",
                                          "pass": "0"})
    for k, v in props.items():
        ET.SubElement(lay, "prop", {"k": k, "v": str(v)})
    return lay


def _symbol(parent, kind: str, name: str, alpha: float = 1.0):
    return ET.SubElement(parent, "symbol", {"type": kind, "name": name, "alpha": f"{alpha:g}",
                                            "clip_to_extent": "1", "force_rhr": "0"})


def _fill(parent, name, color, alpha_fill, outline, width=0.4):
    s = _symbol(parent, "fill", name)
    _sym_layer(s, "SimpleFill", {"color": _rgba(color, alpha_fill), "style": "solid",
                                 "outline_color": _rgba(outline), "outline_style": "solid",
                                 "outline_width": width, "outline_width_unit": "MM",
                                 "joinstyle": "bevel", "offset": "0,0", "offset_unit": "MM"})
    return s


def _marker(parent, name, shape, color, size=2.4, outline="#000000", outline_width=0.3):
    s = _symbol(parent, "marker", name)
    _sym_layer(s, "SimpleMarker", {"name": shape, "color": _rgba(color), "size": size,
                                   "size_unit": "MM", "outline_color": _rgba(outline),
                                   "outline_style": "solid", "outline_width": outline_width,
                                   "outline_width_unit": "MM", "angle": "0",
                                   "scale_method": "diameter", "joinstyle": "bevel",
                                   "offset": "0,0", "offset_unit": "MM",
                                   "horizontal_anchor_point": "1", "vertical_anchor_point": "1"})
    return s


def _line(parent, name, color, width=0.6):
    s = _symbol(parent, "line", name)
    _sym_layer(s, "SimpleLine", {"line_color": _rgba(color), "line_width": width,
                                 "line_width_unit": "MM", "line_style": "solid",
                                 "capstyle": "square", "joinstyle": "bevel",
                                 "offset": "0", "offset_unit": "MM"})
    return s


def _arrow(parent, name, color, width=0.6):
    s = _symbol(parent, "line", name)
    lay = _sym_layer(s, "ArrowLine", {"arrow_width": width, "arrow_width_unit": "MM",
                                      "arrow_start_width": width,
                                      "arrow_start_width_unit": "MM", "arrow_type": "0",
                                      "head_type": "0", "head_length": "2.5",
                                      "head_length_unit": "MM", "head_thickness": "1.5",
                                      "head_thickness_unit": "MM", "is_curved": "0",
                                      "is_repeated": "0", "offset": "0", "offset_unit": "MM"})
    _fill(lay, f"@{name}@0", color, 255, color, 0.2)
    return s


def _root(categories: str = "Symbology|Labeling"):
    return ET.Element("qgis", {"version": QGIS_VERSION, "styleCategories": categories})


def _single(root, build):
    r = ET.SubElement(root, "renderer-v2", {"type": "singleSymbol", "symbollevels": "0",
                                            "enableorderby": "0", "forceraster": "0"})
    syms = ET.SubElement(r, "symbols")
    build(syms, "0")
    return r


def _categorized(root, attr, cats, build):
    """cats: [(value, label, colour)]; build(parent, name, colour) makes one symbol."""
    r = ET.SubElement(root, "renderer-v2", {"type": "categorizedSymbol", "attr": attr,
                                            "symbollevels": "0", "enableorderby": "0",
                                            "forceraster": "0"})
    ce = ET.SubElement(r, "categories")
    syms = ET.SubElement(r, "symbols")
    for i, (value, label, color) in enumerate(cats):
        ET.SubElement(ce, "category", {"render": "true", "symbol": str(i), "value": value,
                                       "label": label})
        build(syms, str(i), color)
    return r


def _labels(root, field, size=8.0, color="#000000"):
    root.set("labelsEnabled", "1")
    lab = ET.SubElement(root, "labeling", {"type": "simple"})
    st = ET.SubElement(lab, "settings", {"calloutType": "simple"})
    ET.SubElement(st, "text-style", {"fieldName": field, "isExpression": "0",
                                     "fontSize": f"{size:g}", "fontSizeUnit": "Point",
                                     "textColor": _rgba(color), "textOpacity": "1",
                                     "fontFamily": "Sans Serif", "namedStyle": "Regular"})
    ET.SubElement(st, "text-buffer", {"bufferDraw": "1", "bufferSize": "0.8",
                                      "bufferSizeUnits": "MM", "bufferColor": _rgba("#FFFFFF"),
                                      "bufferOpacity": "0.8"})
    ET.SubElement(st, "placement", {"placement": "0", "dist": "1.5", "distUnits": "MM",
                                    "quadOffset": "2", "offsetType": "0"})
    ET.SubElement(st, "rendering", {"obstacle": "1", "scaleVisibility": "0",
                                    "drawLabels": "1"})
    ET.SubElement(root, "layerGeometryType")  # filled below by caller when known
    return lab


def _sol_cats(values=None):
    names = list(SOLUTIONS) + [v for v in (values or []) if v not in SOLUTIONS]
    extra = ("#009E73", "#E69F00", "#56B4E9", "#F0E442")
    out = []
    for i, n in enumerate(names):
        label, col = SOLUTIONS.get(n, (n, extra[i % len(extra)]))
        out.append((n, label, col))
    return out


def _build(kind: str, values=None):
    """(root element, geometry type 0 point / 1 line / 2 polygon) of a known layer style."""
    root = _root()
    if kind == "skymask_footprint":
        _single(root, lambda p, n: _fill(p, n, "#56B4E9", 70, "#0072B2", 0.5))
        geom = 2
    elif kind == "skymask_glyph":
        _single(root, lambda p, n: _fill(p, n, "#009E73", 90, "#005C44", 0.4))
        geom = 2
    elif kind == "skymask_geojson":
        _categorized(root, "layer", [("skymask_footprint", "visible range", "#56B4E9"),
                                     ("skymask_glyph", "sky plot glyph", "#009E73")],
                     lambda p, n, c: _fill(p, n, c, 80, c, 0.5))
        geom = 2
    elif kind == "skyline":
        _single(root, lambda p, n: _line(p, n, "#333333", 0.5))
        geom = 1
    elif kind == "barrier_points":
        _single(root, lambda p, n: _marker(p, n, "circle", "#7F7F7F", 1.0, "#7F7F7F", 0.0))
        geom = 0
    elif kind == "station":
        _single(root, lambda p, n: _marker(p, n, "triangle", "#FFD400", 4.0))
        _labels(root, "station_id", 9)
        geom = 0
    elif kind == "fixes":
        _categorized(root, SOLUTION_FIELD, _sol_cats(values),
                     lambda p, n, c: _marker(p, n, "circle", c, 1.6, c, 0.0))
        geom = 0
    elif kind in ("means", "session_means"):
        _categorized(root, SOLUTION_FIELD, _sol_cats(values),
                     lambda p, n, c: _marker(p, n, "cross2", c, 4.0, c, 0.8))
        geom = 0
    elif kind == "error_vectors":
        _categorized(root, SOLUTION_FIELD, _sol_cats(values), lambda p, n, c: _arrow(p, n, c, 0.6))
        geom = 1
    elif kind == "initial_position":
        _single(root, lambda p, n: _marker(p, n, "diamond", "#BBBBBB", 3.0, "#000000", 0.4))
        geom = 0
    elif kind == "truth":
        _single(root, lambda p, n: _marker(p, n, "star", "#FFFFFF", 5.0, "#000000", 0.4))
        geom = 0
    elif kind == "satellites":
        _categorized(root, "final_class", [(k, lab, c) for k, (lab, c) in FINAL_CLASSES.items()],
                     lambda p, n, c: _marker(p, n, "circle", c, 2.6))
        _labels(root, "sv", 7)
        geom = 0
    else:
        raise ParameterError(f"no style for layer kind {kind!r}; known: {sorted(LAYER_STYLES)}")
    lg = root.find("layerGeometryType")
    if lg is None:
        lg = ET.SubElement(root, "layerGeometryType")
    lg.text = str(geom)
    ET.SubElement(root, "blendMode").text = "0"
    ET.SubElement(root, "featureBlendMode").text = "0"
    return root, geom


#: Known vector layer kinds -> geometry ("point" | "line" | "polygon").
LAYER_STYLES = {
    "skymask_footprint": "polygon", "skymask_glyph": "polygon", "skyline": "line",
    "barrier_points": "point", "station": "point", "fixes": "point", "means": "point",
    "session_means": "point", "error_vectors": "line", "truth": "point",
    "initial_position": "point", "satellites": "point",
    "skymask_geojson": "polygon",
}


def _serialize(root) -> str:
    ET.indent(root, space=" ")
    return "<!DOCTYPE qgis PUBLIC 'http://mrcc.com/qgis.dtd' 'SYSTEM'>\n" + \
        ET.tostring(root, encoding="unicode") + "\n"


def layer_qml(kind: str, values=None) -> str:
    """QML text of a known vector layer style (:data:`LAYER_STYLES`).

    ``values`` adds categories for solution names not in :data:`SOLUTIONS`.
    """
    root, _ = _build(kind, values)
    return _serialize(root)


def known_layer(name: str):
    """The style kind of a layer name (a prefix allowed), or None."""
    for k in sorted(LAYER_STYLES, key=len, reverse=True):
        if name == k or name.endswith("_" + k) or name.endswith(k):
            return k
    return None


# -- rasters --------------------------------------------------------------------------------
_RAMPS = {
    # terrain: low green -> yellow -> brown -> white (hypsometric tint)
    "dsm": [(0.0, "#1A9641"), (0.25, "#A6D96A"), (0.5, "#FFFFBF"), (0.75, "#B0875A"),
            (1.0, "#FFFFFF")],
    # heat: dark red -> red -> yellow -> white
    "score": [(0.0, "#1A0000"), (0.35, "#D7191C"), (0.7, "#FDAE61"), (0.9, "#FFFF66"),
              (1.0, "#FFFFFF")],
}


def raster_qml(vmin: float, vmax: float, kind: str = "dsm", band: int = 1) -> str:
    """QML text of a single-band pseudocolour style stretched over ``[vmin, vmax]``."""
    if kind not in _RAMPS:
        raise ParameterError(f"raster style kind must be one of {sorted(_RAMPS)}, got {kind!r}")
    vmin, vmax = float(vmin), float(vmax)
    if not (np.isfinite(vmin) and np.isfinite(vmax)):
        raise ParameterError(f"raster min/max must be finite, got {vmin}, {vmax}")
    if vmax <= vmin:
        vmax = vmin + 1.0
    root = _root("Symbology")
    pipe = ET.SubElement(root, "pipe")
    rr = ET.SubElement(pipe, "rasterrenderer", {
        "type": "singlebandpseudocolor", "band": str(band), "opacity": "1" if kind == "dsm"
        else "0.75", "alphaBand": "-1", "classificationMin": repr(vmin),
        "classificationMax": repr(vmax), "nodataColor": ""})
    ET.SubElement(rr, "rasterTransparency")
    mmo = ET.SubElement(rr, "minMaxOrigin")
    for tag, text in (("limits", "MinMax"), ("extent", "WholeRaster"),
                      ("statAccuracy", "Exact"), ("cumulativeCutLower", "0.02"),
                      ("cumulativeCutUpper", "0.98"), ("stdDevFactor", "2")):
        ET.SubElement(mmo, tag).text = text
    sh = ET.SubElement(ET.SubElement(rr, "rastershader"), "colorrampshader", {
        "colorRampType": "INTERPOLATED", "classificationMode": "1", "clip": "0",
        "minimumValue": repr(vmin), "maximumValue": repr(vmax), "labelPrecision": "2"})
    for t, col in _RAMPS[kind]:
        v = vmin + t * (vmax - vmin)
        ET.SubElement(sh, "item", {"alpha": "255", "value": repr(v), "label": f"{v:.2f}",
                                   "color": col})
    ET.SubElement(pipe, "brightnesscontrast", {"brightness": "0", "contrast": "0",
                                               "gamma": "1"})
    ET.SubElement(pipe, "huesaturation", {"saturation": "0", "grayscaleMode": "0",
                                          "colorizeOn": "0", "colorizeRed": "255",
                                          "colorizeGreen": "128", "colorizeBlue": "128",
                                          "colorizeStrength": "100", "invertColors": "0"})
    ET.SubElement(pipe, "rasterresampler", {"maxOversampling": "2"})
    ET.SubElement(root, "blendMode").text = "0"
    return _serialize(root)


def write_raster_qml(tif, kind: str = "dsm", *, overwrite: bool = True) -> Path:
    """Write ``<tif stem>.qml`` beside a GeoTIFF: pseudocolour over the data's min/max.

    Parameters
    ----------
    tif : path-like
    kind : {"dsm", "score"}
        Terrain or heat ramp.
    overwrite : bool, default True
        The QML is a derived sidecar of ``tif``; pass False to keep an existing one
        (then :class:`~gisvis.errors.OutputExistsError`).

    Returns
    -------
    pathlib.Path
    """
    from gisvis.io.raster import read_raster

    tif = Path(tif)
    if not tif.is_file():
        raise InputFormatError(f"{tif}: no such raster")
    a, _ = read_raster(tif)
    ok = np.isfinite(a)
    if not ok.any():
        raise InputFormatError(f"{tif}: the raster is all nodata")
    out = tif.with_suffix(".qml")
    with atomic_output(out, overwrite) as tmp:
        tmp.write_text(raster_qml(float(a[ok].min()), float(a[ok].max()), kind),
                       encoding="utf-8")
    return out


def write_vector_qml(path, kind: str, *, overwrite: bool = True, values=None) -> Path:
    """Write ``<path stem>.qml`` (a known layer style) beside a vector file (e.g. GeoJSON)."""
    path = Path(path)
    out = path.with_suffix(".qml")
    with atomic_output(out, overwrite) as tmp:
        tmp.write_text(layer_qml(kind, values), encoding="utf-8")
    return out


# -- GeoPackage layer_styles --------------------------------------------------------------------
_LAYER_STYLES_SQL = (
    "CREATE TABLE IF NOT EXISTS layer_styles (id INTEGER PRIMARY KEY AUTOINCREMENT, "
    "f_table_catalog TEXT(256), f_table_schema TEXT(256), f_table_name TEXT(256), "
    "f_geometry_column TEXT(256), styleName TEXT(30), styleQML TEXT, styleSLD TEXT, "
    "useAsDefault BOOLEAN, description TEXT, owner TEXT(30), ui TEXT(30), "
    "update_time DATETIME DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ','now')))")


def _sol_values(con, table):
    for field in (SOLUTION_FIELD, "sol"):
        try:
            return [r[0] for r in con.execute(f'SELECT DISTINCT "{field}" FROM "{table}"')
                    if r[0]]
        except sqlite3.DatabaseError:
            continue
    return None


def style_gpkg(path) -> list:
    """Store a default QGIS style for every known layer of a GeoPackage.

    Rows of ``layer_styles`` named :data:`STYLE_NAME` for the same table are
    replaced, so styling twice gives the same file.  ``layer_styles`` is
    registered in ``gpkg_contents`` as an attributes table (as OGR does).

    Parameters
    ----------
    path : path-like
        An existing ``.gpkg``.

    Returns
    -------
    list of str
        The styled layer names (unknown layers are left alone).
    """
    path = Path(path)
    if not path.is_file():
        raise InputFormatError(f"{path}: no such GeoPackage")
    con = sqlite3.connect(path)
    styled = []
    try:
        try:
            rows = con.execute("SELECT table_name, column_name FROM gpkg_geometry_columns"
                               ).fetchall()
        except sqlite3.DatabaseError as exc:
            raise InputFormatError(f"{path}: not a GeoPackage ({exc})") from None
        now = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"
        with con:
            con.execute(_LAYER_STYLES_SQL)
            have = con.execute("SELECT 1 FROM gpkg_contents WHERE table_name = 'layer_styles'"
                               ).fetchone()
            if not have:
                con.execute("INSERT INTO gpkg_contents (table_name, data_type, identifier, "
                            "description, last_change) VALUES ('layer_styles', 'attributes', "
                            "'layer_styles', 'QGIS layer styles', ?)", (now,))
            for table, geom_col in rows:
                kind = known_layer(table)
                if kind is None:
                    continue
                values = _sol_values(con, table) if kind in ("fixes", "means", "session_means",
                                                             "error_vectors") else None
                qml = layer_qml(kind, values)
                con.execute("DELETE FROM layer_styles WHERE f_table_name = ? AND styleName = ?",
                            (table, STYLE_NAME))
                con.execute("UPDATE layer_styles SET useAsDefault = 0 WHERE f_table_name = ?",
                            (table,))
                con.execute(
                    "INSERT INTO layer_styles (f_table_catalog, f_table_schema, f_table_name, "
                    "f_geometry_column, styleName, styleQML, styleSLD, useAsDefault, "
                    "description, owner, ui, update_time) VALUES ('', '', ?, ?, ?, ?, '', 1, ?, "
                    "'', NULL, ?)",
                    (table, geom_col, STYLE_NAME, qml,
                     json.dumps({"software": "gisvis", "kind": kind}), now))
                styled.append(table)
    finally:
        con.close()
    return styled
