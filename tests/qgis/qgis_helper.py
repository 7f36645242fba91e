"""PyQGIS side of the plugin tests, run with QGIS's Python (``python3`` with ``python3-qgis``).

The tests run under the project's venv, which has no ``qgis`` module; what needs PyQGIS
runs here, in a child process, and prints one JSON document:

* ``layers URI KIND [URI KIND ...]``: open each as QGIS would (``KIND`` raster or vector)
  and report validity, CRS, size;
* ``unzip ZIP PLUGINS_DIR``: install a plugin zip as QGIS's *Install from ZIP* does (the
  root folder of the shortest ``metadata.txt`` path, extracted by QGIS's own ``unzip``);
* ``run PLUGINS_DIR ALG JSON_PARAMS [cancel] [exe=PATH]``: load the plugin from ``PLUGINS_DIR``
  into a standalone Processing, run ``ALG``, record progress and errors; with ``cancel``
  the feedback is cancelled as soon as the gisvis command has been started, with
  ``exe=PATH`` the provider's "gisvis executable" setting is changed first.
* ``model PLUGINS_DIR OUT.model3``: write the two-step model (dembuild -> skymask).
* ``styled PLUGINS_DIR JSON_PARAMS REF.gpkg``: run ``gisvis:skymask`` with its outputs to be
  loaded into the project, apply the layer post-processors QGIS's GUI applies, and
  return each loaded layer's renderer (``dump()``) beside that of the same layer of
  ``REF.gpkg`` (the CLI's file) opened with its default style;
* ``toolbox PLUGINS_DIR OUT.png``: grab QGIS's Processing toolbox tree, filtered to the
  gisvis provider (the README's screenshot, ``docs/img/qgis_toolbox.png``).
"""

import json
import os
import sys
import zipfile
from pathlib import Path


def _app(gui=False):
    from qgis.core import QgsApplication

    QgsApplication.setPrefixPath("/usr", True)
    app = QgsApplication([], gui)
    app.initQgis()
    return app


def _processing(plugins_dir):
    from qgis.core import QgsApplication

    sys.path.append("/usr/share/qgis/python/plugins")
    from processing.core.Processing import Processing

    Processing.initialize()
    sys.path.insert(0, str(plugins_dir))
    import gisvis_processing

    plugin = gisvis_processing.classFactory(None)
    plugin.initProcessing()
    return QgsApplication.processingRegistry(), plugin


def layers(args):
    from qgis.core import QgsRasterLayer, QgsVectorLayer

    out = []
    for uri, kind in zip(args[::2], args[1::2]):
        lyr = QgsRasterLayer(uri, "r") if kind == "raster" else QgsVectorLayer(uri, "v", "ogr")
        info = {"uri": uri, "valid": lyr.isValid(), "crs": lyr.crs().authid(),
                "crs_valid": lyr.crs().isValid()}
        if kind == "raster" and lyr.isValid():
            info.update(width=lyr.width(), height=lyr.height(), bands=lyr.bandCount(),
                        renderer=lyr.renderer().type())  # the default style QGIS loaded
        elif lyr.isValid():
            info.update(count=lyr.featureCount(), fields=lyr.fields().names(),
                        geometry=lyr.geometryType())
        out.append(info)
    return out


def unzip(args):
    sys.path.append("/usr/share/qgis/python")  # QGIS's own Python packages
    from pyplugin_installer.unzip import unzip as qgis_unzip

    zip_path, plugins_dir = args
    with zipfile.ZipFile(zip_path) as zf:
        meta = sorted(f for f in zf.namelist() if f.endswith("metadata.txt"))
    name = os.path.split(meta[0])[0] if meta else None
    Path(plugins_dir).mkdir(parents=True, exist_ok=True)
    qgis_unzip(zip_path, plugins_dir)
    return {"plugin": name, "files": sorted(os.listdir(Path(plugins_dir) / name)) if name else []}


def run(args):
    from qgis.core import (
        QgsProcessingContext,
        QgsProcessingFeedback,
        QgsProcessingUtils,
    )

    plugins_dir, alg_id, params = args[0], args[1], json.loads(args[2])
    cancel = "cancel" in args[3:]
    exe = next((a[len("exe="):] for a in args[3:] if a.startswith("exe=")), None)
    registry, plugin = _processing(plugins_dir)  # keep the plugin (and its provider) alive
    from processing.core.ProcessingConfig import ProcessingConfig

    setting = ProcessingConfig.getSetting("GISVIS_EXECUTABLE")
    if exe is not None:  # as the user sets it in Processing's options page
        ProcessingConfig.setSettingValue("GISVIS_EXECUTABLE", exe)
    alg = registry.createAlgorithmById(alg_id)
    record = {"progress": [], "errors": [], "commands": [], "info": []}

    class Feedback(QgsProcessingFeedback):
        def reportError(self, error, fatalError=False):
            record["errors"].append(error)

        def pushCommandInfo(self, info):
            record["commands"].append(info)
            if cancel:
                self.cancel()

        def pushInfo(self, info):
            record["info"].append(info)

    fb = Feedback()
    fb.progressChanged.connect(lambda v: record["progress"].append(v))
    ctx = QgsProcessingContext()
    results, ok = alg.run(params, ctx, fb)
    record.update(ok=bool(ok), results={k: str(v) for k, v in (results or {}).items()},
                  temp_folder=QgsProcessingUtils.tempFolder(), setting=setting)
    return record


def model(args):
    from qgis.core import (
        QgsProcessing,
        QgsProcessingModelAlgorithm,
        QgsProcessingModelChildAlgorithm,
        QgsProcessingModelChildParameterSource,
        QgsProcessingModelOutput,
        QgsProcessingModelParameter,
        QgsProcessingParameterFile,
        QgsProcessingParameterVectorLayer,
    )

    plugins_dir, out = args
    _, plugin = _processing(plugins_dir)  # keep the plugin (and its provider) alive
    m = QgsProcessingModelAlgorithm("dsm then sky masks", "gisvis")
    for p in (QgsProcessingParameterFile("cloud", "Point cloud"),
              QgsProcessingParameterVectorLayer("stations", "Stations",
                                                [QgsProcessing.TypeVectorPoint])):
        m.addModelParameter(p, QgsProcessingModelParameter(p.name()))
    dem = QgsProcessingModelChildAlgorithm("gisvis:dembuild")
    dem.setChildId("dembuild")
    src = QgsProcessingModelChildParameterSource
    dem.addParameterSources("INPUT", [src.fromModelParameter("cloud")])
    dem.addParameterSources("RES_M", [src.fromStaticValue(2.0)])
    m.addChildAlgorithm(dem)
    sky = QgsProcessingModelChildAlgorithm("gisvis:skymask")
    sky.setChildId("skymask")
    sky.addParameterSources("DSM", [src.fromChildOutput("dembuild", "OUTPUT")])
    sky.addParameterSources("STATIONS", [src.fromModelParameter("stations")])
    for name, value in (("HEIGHT", 1.5), ("MAX_DISTANCE", 300.0), ("AZ_STEP", 1.0)):
        sky.addParameterSources(name, [src.fromStaticValue(value)])
    outs = {}
    for name in ("OUTPUT", "OUTPUT_GLYPHS"):
        label = {"OUTPUT": "footprints", "OUTPUT_GLYPHS": "glyphs"}[name]
        o = QgsProcessingModelOutput(label, label)
        o.setChildId("skymask")
        o.setChildOutputName(name)
        outs[label] = o
    sky.setModelOutputs(outs)
    m.addChildAlgorithm(sky)
    m.updateDestinationParameters()
    if not m.toFile(out):
        raise SystemExit(f"could not write {out}")
    return {"model": out, "parameters": [p.name() for p in m.parameterDefinitions()]}


def styled(args):
    from qgis.core import (
        QgsProcessingContext,
        QgsProcessingFeedback,
        QgsProcessingOutputLayerDefinition,
        QgsProcessingUtils,
        QgsProject,
        QgsVectorLayer,
    )

    plugins_dir, params, ref = args[0], json.loads(args[1]), args[2]
    registry, plugin = _processing(plugins_dir)  # keep the plugin (and its provider) alive
    alg = registry.createAlgorithmById("gisvis:skymask")
    ctx, fb = QgsProcessingContext(), QgsProcessingFeedback()
    ctx.setProject(QgsProject.instance())
    for name in ("OUTPUT", "OUTPUT_GLYPHS"):
        params[name] = QgsProcessingOutputLayerDefinition(params[name], QgsProject.instance())
    results, ok = alg.run(params, ctx, fb)
    out = {}
    for (name, layer_name) in (("OUTPUT", "skymask_footprint"), ("OUTPUT_GLYPHS", "skymask_glyph")):
        dest = results[name]
        details = ctx.layerToLoadOnCompletionDetails(dest)
        layer = QgsProcessingUtils.mapLayerFromString(dest, ctx)
        post = details.postProcessor()
        if post is not None:
            post.postProcessLayer(layer, ctx, fb)
        ref_layer = QgsVectorLayer(f"{ref}|layername={layer_name}", layer_name, "ogr")
        out[name] = {"post_processor": post is not None,
                     "renderer": layer.renderer().dump(),
                     "opacity": layer.opacity(),
                     "ref_renderer": ref_layer.renderer().dump(),
                     "ref_opacity": ref_layer.opacity()}
    return {"ok": bool(ok), "layers": out}


def toolbox(args):
    from qgis.core import QgsApplication
    from qgis.gui import QgsProcessingToolboxTreeView
    from qgis.PyQt.QtCore import QSize
    from qgis.PyQt.QtWidgets import QLabel, QLineEdit, QVBoxLayout, QWidget

    plugins_dir, out = args
    _, plugin = _processing(plugins_dir)  # keep the plugin (and its provider) alive
    w = QWidget()
    lay = QVBoxLayout(w)
    lay.addWidget(QLabel("<b>Processing Toolbox</b>"))
    search = QLineEdit()
    search.setText("gisvis")
    lay.addWidget(search)
    tree = QgsProcessingToolboxTreeView(w, QgsApplication.processingRegistry())
    tree.setHeaderHidden(True)
    tree.setIconSize(QSize(20, 20))
    tree.setFilterString("gisvis")
    tree.expandAll()
    lay.addWidget(tree)
    w.resize(420, 300)
    w.show()
    QgsApplication.processEvents()
    tree.clearSelection()
    QgsApplication.processEvents()
    return {"saved": bool(w.grab().save(out)), "png": out}


if __name__ == "__main__":
    app = _app(gui=sys.argv[1] == "toolbox")
    result = {"layers": layers, "unzip": unzip, "run": run, "model": model,
              "styled": styled, "toolbox": toolbox}[sys.argv[1]](sys.argv[2:])
    sys.stdout.write("\n@@JSON@@" + json.dumps(result) + "\n")
    sys.stdout.flush()
    os._exit(0)  # skip QGIS's exit-time teardown (slow, and noisy offscreen)
