"""Open gisvis outputs with PyQGIS (run by the system python that has ``qgis.core``).

Usage: ``/usr/bin/python3 qgis_probe.py OUT_PNG FILE...`` with GeoPackages, GeoJSON and
GeoTIFFs.  Prints one JSON object: per layer validity, CRS, feature count and renderer
type, plus the rendered map's non-white pixel count.  Kept free of gisvis imports: the
system python does not have the project's venv.
"""

import json
import os
import sqlite3
import sys

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from qgis.core import (QgsApplication, QgsMapRendererSequentialJob, QgsMapSettings,  # noqa: E402
                       QgsRasterLayer, QgsRectangle, QgsRenderContext,
                       QgsVectorLayer)
from qgis.PyQt.QtCore import QSize  # noqa: E402
from qgis.PyQt.QtGui import QColor  # noqa: E402


def gpkg_tables(path):
    con = sqlite3.connect(path)
    try:
        return [r[0] for r in con.execute("SELECT table_name FROM gpkg_geometry_columns")]
    finally:
        con.close()


def main():
    out_png, files = sys.argv[1], sys.argv[2:]
    app = QgsApplication([], False)
    app.initQgis()
    report = {"layers": [], "qgis": QgsApplication.instance().applicationVersion()}
    layers = []
    for f in files:
        if f.endswith(".gpkg"):
            for t in gpkg_tables(f):
                layers.append((f, t, QgsVectorLayer(f"{f}|layername={t}", t, "ogr")))
        elif f.endswith(".geojson"):
            # the polygon sublayer (the collection also holds the station points, which
            # QGIS offers as a sublayer of their own)
            layers.append((f, None, QgsVectorLayer(f"{f}|geometrytype=Polygon",
                                                   os.path.basename(f), "ogr")))
        else:
            layers.append((f, None, QgsRasterLayer(f, os.path.basename(f))))
    extent = QgsRectangle()
    for f, t, lay in layers:
        rec = {"file": os.path.basename(f), "layer": t, "valid": lay.isValid(),
               "crs": lay.crs().authid()}
        if isinstance(lay, QgsVectorLayer):
            rec["features"] = lay.featureCount()
            rec["renderer"] = lay.renderer().type() if lay.renderer() else None
            rec["labels"] = bool(lay.labelsEnabled())
            r = lay.renderer()
            if r is not None and r.type() == "categorizedSymbol":
                rec["attr"] = r.classAttribute()
                cats = r.categories()  # keep the list alive while using its symbols
                rec["categories"] = len(cats)
                rec["values"] = [c.value() for c in cats]
                rec["color"] = cats[0].symbol().color().name(QColor.HexArgb)
            elif r is not None and r.type() == "singleSymbol":
                rec["color"] = r.symbol().color().name(QColor.HexArgb)
            if r is not None:
                syms = r.symbols(QgsRenderContext())
                rec["symbol_layers"] = sorted({s.symbolLayer(i).layerType() for s in syms
                                               for i in range(s.symbolLayerCount())})
        else:
            rec["renderer"] = lay.renderer().type() if lay.renderer() else None
            try:
                shader = lay.renderer().shader().rasterShaderFunction()
                rec["min"], rec["max"] = shader.minimumValue(), shader.maximumValue()
            except AttributeError:
                pass
        report["layers"].append(rec)
        if lay.isValid() and lay.crs().authid() == layers[0][2].crs().authid():
            extent.combineExtentWith(lay.extent())
    ms = QgsMapSettings()
    ms.setLayers([lay for _, _, lay in layers if lay.isValid()])  # first on top
    ms.setDestinationCrs(layers[0][2].crs())
    ms.setExtent(extent)
    ms.setOutputSize(QSize(800, 800))
    ms.setBackgroundColor(QColor(255, 255, 255))
    job = QgsMapRendererSequentialJob(ms)
    job.start()
    job.waitForFinished()
    img = job.renderedImage()
    img.save(out_png, "png")
    nonwhite = 0
    colours = set()
    for y in range(0, img.height(), 4):
        for x in range(0, img.width(), 4):
            c = img.pixel(x, y) & 0xFFFFFF
            colours.add(c)
            if c != 0xFFFFFF:
                nonwhite += 1
    report["png"] = out_png
    report["sampled"] = (img.height() // 4) * (img.width() // 4)
    report["nonwhite"] = nonwhite
    report["colours"] = len(colours)
    print("JSON" + json.dumps(report), flush=True)
    os._exit(0)  # QGIS may crash tearing down layers at exit; the result is out


if __name__ == "__main__":
    main()
