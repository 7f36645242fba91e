"""The four gisvis algorithms; each builds one ``gisvis`` command line and runs it.

Every run writes into a private temporary folder (:class:`.runner.WorkDir`); the
results are moved to (or copied into) the algorithm's destinations only after the
command succeeded, so a cancelled or failed run leaves no partial output.  Rasters
get the project's ``.qml`` style beside them (``gisvis qgis style``, the CLI's
:func:`gisvis.viz.styles.style_outputs`) and vector outputs keep the style the CLI
stored in its GeoPackage (applied when QGIS loads the layer).

The ids are fixed (models and scripts rely on them): ``gisvis:dembuild``,
``gisvis:skymask``, ``gisvis:position``, ``gisvis:shadowmatch``.
"""

import re
import shlex
from pathlib import Path

from qgis.core import (
    QgsCoordinateTransform,
    QgsFeature,
    QgsFeatureSink,
    QgsField,
    QgsFields,
    QgsGeometry,
    QgsPointXY,
    QgsProcessing,
    QgsProcessingAlgorithm,
    QgsProcessingContext,
    QgsProcessingException,
    QgsProcessingLayerPostProcessorInterface,
    QgsProcessingOutputString,
    QgsProcessingParameterBoolean,
    QgsProcessingParameterCrs,
    QgsProcessingParameterDefinition,
    QgsProcessingParameterEnum,
    QgsProcessingParameterExtent,
    QgsProcessingParameterFeatureSink,
    QgsProcessingParameterFeatureSource,
    QgsProcessingParameterField,
    QgsProcessingParameterFile,
    QgsProcessingParameterFileDestination,
    QgsProcessingParameterMultipleLayers,
    QgsProcessingParameterNumber,
    QgsProcessingParameterRasterDestination,
    QgsProcessingParameterRasterLayer,
    QgsProcessingParameterString,
    QgsVectorLayer,
    QgsWkbTypes,
)
from qgis.PyQt.QtCore import QVariant
from qgis.PyQt.QtGui import QIcon
from qgis.PyQt.QtXml import QDomDocument

from .runner import WorkDir, has_option, move_output, run_gisvis

ICON = Path(__file__).resolve().parent / "icon.svg"
# id-like attribute names gisvis itself accepts for stations (gisvis.batch.horizons)
_ID_FIELDS = ("station_id", "id", "station", "name", "site", "point_id", "pid", "fid")
_POSITION = re.compile(r"^position\s+(\S+)\s+(\S+)\s+spread\s+(\S+)\s+m\s+best nodes\s+(\d+)"
                       r"\s+candidates\s+(\d+)")


def _advanced(param):
    param.setFlags(param.flags() | QgsProcessingParameterDefinition.FlagAdvanced)
    return param


def _extra_param():
    return _advanced(QgsProcessingParameterString(
        "EXTRA_ARGS", "Further gisvis options (as on the command line, e.g. --mask-deg 20)",
        optional=True))


def _extra(alg, parameters, context) -> list:
    text = alg.parameterAsString(parameters, "EXTRA_ARGS", context) or ""
    try:
        return shlex.split(text)
    except ValueError as exc:
        raise QgsProcessingException(f"Further gisvis options: {exc}") from None


def _file_path(alg, parameters, name, context) -> str:
    path = alg.parameterAsFile(parameters, name, context)
    if not path or not Path(path).is_file():
        raise QgsProcessingException(f"{name}: no such file: {path!r}")
    return path


def _raster_file(alg, parameters, name, context):
    """A raster parameter's GDAL file path and its layer (gisvis reads files, not layers)."""
    layer = alg.parameterAsRasterLayer(parameters, name, context)
    if layer is None:
        raise QgsProcessingException(f"{name}: not a raster layer")
    path = layer.source().split("|")[0]
    if not Path(path).is_file():
        raise QgsProcessingException(f"{name}: gisvis needs a raster file on disk, got "
                                     f"{layer.source()!r}")
    return path, layer


def _files(alg, parameters, name, context) -> list:
    paths = [p.split("|")[0] for p in alg.parameterAsFileList(parameters, name, context)]
    for p in paths:
        if not Path(p).is_file():
            raise QgsProcessingException(f"{name}: no such file: {p!r}")
    return paths


def _given(parameters, name) -> bool:
    """An optional parameter with a value (not left empty)."""
    return parameters.get(name) not in (None, "")


def _num(value) -> str:
    return repr(float(value))


def _style_rasters(work, feedback, progress):
    """Write the project's ``.qml`` beside every GeoTIFF of ``work`` (``gisvis qgis style``)."""
    run_gisvis(["qgis", "style", str(work), "--quiet"], feedback, progress=progress)


class LayerStyle(QgsProcessingLayerPostProcessorInterface):
    """Applies a QML style (the one the CLI stored with the layer) when QGIS loads an output."""

    _keep = []  # QGIS holds post-processors by pointer only: keep them alive

    def __init__(self, qml: str):
        super().__init__()
        self.qml = qml

    @classmethod
    def create(cls, qml: str):
        obj = cls(qml)
        cls._keep.append(obj)
        return obj

    def postProcessLayer(self, layer, context, feedback):
        doc = QDomDocument()
        if doc.setContent(self.qml)[0]:
            layer.importNamedStyle(doc)
            layer.triggerRepaint()


def _gpkg_layer(path, name) -> QgsVectorLayer:
    layer = QgsVectorLayer(f"{path}|layername={name}", name, "ogr")
    if not layer.isValid():
        raise QgsProcessingException(f"gisvis wrote no layer {name!r} in {path}")
    return layer


def _gpkg_style(path, name):
    """The default QML the CLI stored for layer ``name`` (``layer_styles``), or None."""
    styles = QgsVectorLayer(f"{path}|layername=layer_styles", "layer_styles", "ogr")
    if not styles.isValid():
        return None
    for f in styles.getFeatures():
        if f["f_table_name"] == name and f["styleQML"]:
            return str(f["styleQML"])
    return None


def _copy_to_sink(alg, parameters, out_name, context, src: QgsVectorLayer, crs, feedback):
    """Copy every feature of ``src`` into the sink parameter ``out_name``; its destination id."""
    fields = QgsFields()
    for fld in src.fields():
        if fld.name().lower() != "fid":  # the GeoPackage key: the sink makes its own
            fields.append(fld)
    sink, dest = alg.parameterAsSink(parameters, out_name, context, fields, src.wkbType(), crs)
    if sink is None:
        raise QgsProcessingException(alg.invalidSinkError(parameters, out_name))
    names = fields.names()
    for f in src.getFeatures():
        g = QgsFeature(fields)
        g.setGeometry(f.geometry())
        g.setAttributes([f[n] for n in names])
        if not sink.addFeature(g, QgsFeatureSink.FastInsert):
            raise QgsProcessingException(f"{out_name}: could not write a feature")
        if feedback.isCanceled():
            break
    return dest


class GisvisAlgorithm(QgsProcessingAlgorithm):
    """What the four share: ids, group, help, the icon."""

    NAME = ""
    TITLE = ""
    HELP = ""
    GROUP = ""
    TAGS = ()

    def name(self):
        return self.NAME

    def displayName(self):
        return self.TITLE

    def group(self):
        return self.GROUP

    def groupId(self):
        return self.GROUP.lower().replace(" ", "")

    def shortHelpString(self):
        return self.HELP

    def tags(self):
        # the toolbox search matches tags: "gisvis" finds all four
        return ["gisvis", self.NAME, *self.TAGS]

    def icon(self):
        return QIcon(str(ICON))

    def createInstance(self):
        return type(self)()


class DemBuild(GisvisAlgorithm):
    """``gisvis dem build``: point cloud -> DSM GeoTIFF."""

    NAME, TITLE, GROUP = "dembuild", "Build DSM from point cloud", "Surface models"
    TAGS = ("dsm", "dem", "tin", "lidar", "point cloud")
    HELP = ("Point cloud (LAS/LAZ/PLY/XYZ) -> DEM/DSM GeoTIFF through a Delaunay TIN "
            "('gisvis dem build'). Classes keeps only those ASPRS classes (e.g. 2,6); "
            "Max edge turns longer triangles into nodata. The advanced parameters are the "
            "CLI's DEM filters (window, noise classes, height range, statistical outliers); "
            "any other option of 'gisvis dem build' goes in 'Further gisvis options'.")
    METHODS = ["tin", "max"]
    DEDUPS = ["max", "min", "mean"]

    def initAlgorithm(self, config=None):
        self.addParameter(QgsProcessingParameterFile(
            "INPUT", "Point cloud", fileFilter="Point clouds (*.las *.laz *.ply *.xyz *.txt "
            "*.csv);;All files (*.*)"))
        self.addParameter(QgsProcessingParameterNumber(
            "RES_M", "Cell size (m)", QgsProcessingParameterNumber.Double, 0.5, minValue=1e-6))
        self.addParameter(QgsProcessingParameterCrs("CRS", "CRS of the cloud when it has none",
                                                    optional=True))
        self.addParameter(QgsProcessingParameterEnum("METHOD", "Method", self.METHODS,
                                                     defaultValue=0))
        self.addParameter(QgsProcessingParameterString(
            "CLASSES", "Keep only these ASPRS classes (e.g. 2,6)", optional=True))
        self.addParameter(QgsProcessingParameterNumber(
            "MAX_EDGE_M", "Max triangle edge (m)", QgsProcessingParameterNumber.Double,
            optional=True, minValue=0.0))
        self.addParameter(_advanced(QgsProcessingParameterEnum(
            "DEDUP", "Height kept where points share x, y", self.DEDUPS, defaultValue=0)))
        # the DEM filters of `gisvis dem build` (each passed only when given)
        self.addParameter(_advanced(QgsProcessingParameterExtent(
            "BOUNDS", "Window to grid (in the cloud's CRS)", optional=True)))
        self.addParameter(_advanced(QgsProcessingParameterBoolean(
            "KEEP_NOISE", "Keep ASPRS noise classes 7 and 18", defaultValue=False)))
        for name, label in (("Z_MIN", "Drop points below this height"),
                            ("Z_MAX", "Drop points above this height")):
            self.addParameter(_advanced(QgsProcessingParameterNumber(
                name, label, QgsProcessingParameterNumber.Double, optional=True)))
        self.addParameter(_advanced(QgsProcessingParameterNumber(
            "OUTLIER_K", "Outlier filter: neighbours (e.g. 8; off when empty)",
            QgsProcessingParameterNumber.Integer, optional=True, minValue=1)))
        self.addParameter(_advanced(QgsProcessingParameterNumber(
            "OUTLIER_STD", "Outlier filter: threshold in standard deviations",
            QgsProcessingParameterNumber.Double, 2.0, minValue=0.0)))
        self.addParameter(_extra_param())
        self.addParameter(QgsProcessingParameterRasterDestination("OUTPUT", "DSM"))

    def processAlgorithm(self, parameters, context, feedback):
        src = _file_path(self, parameters, "INPUT", context)
        dest = self.parameterAsOutputLayer(parameters, "OUTPUT", context)
        args = ["dem", "build", src, "--res-m", _num(self.parameterAsDouble(
            parameters, "RES_M", context)),
            "--method", self.METHODS[self.parameterAsEnum(parameters, "METHOD", context)],
            "--dedup", self.DEDUPS[self.parameterAsEnum(parameters, "DEDUP", context)]]
        crs = self.parameterAsCrs(parameters, "CRS", context)
        if crs.isValid():
            args += ["--crs", crs.authid() or crs.toWkt()]
        classes = (self.parameterAsString(parameters, "CLASSES", context) or "").strip()
        if classes:
            args += ["--classes", classes]
        for name, flag in (("MAX_EDGE_M", "--max-edge-m"), ("Z_MIN", "--z-min"),
                           ("Z_MAX", "--z-max")):
            if _given(parameters, name):
                args += [flag, _num(self.parameterAsDouble(parameters, name, context))]
        if _given(parameters, "BOUNDS"):
            e = self.parameterAsExtent(parameters, "BOUNDS", context)
            args += ["--bounds", ",".join(_num(v) for v in (e.xMinimum(), e.yMinimum(),
                                                            e.xMaximum(), e.yMaximum()))]
        if self.parameterAsBoolean(parameters, "KEEP_NOISE", context):
            args += ["--keep-noise"]
        if _given(parameters, "OUTLIER_K"):
            args += ["--outlier-k", str(self.parameterAsInt(parameters, "OUTLIER_K", context)),
                     "--outlier-std", _num(self.parameterAsDouble(parameters, "OUTLIER_STD",
                                                                  context))]
        with WorkDir() as work:
            out = work / "dsm.tif"
            run_gisvis(args + _extra(self, parameters, context) + ["-o", str(out)], feedback,
                       progress=(0, 90))
            _style_rasters(work, feedback, (90, 100))
            move_output(out, dest)
        return {"OUTPUT": dest}


class SkyMask(GisvisAlgorithm):
    """``gisvis horizon batch``: one sky mask per station of a point layer."""

    NAME, TITLE, GROUP = "skymask", "Sky masks of stations", "Sky masks"
    TAGS = ("horizon", "sky view factor", "svf", "gnss", "visibility")
    HELP = ("DSM raster + point layer of stations (any CRS; reprojected to the DSM's) -> "
            "sky-mask footprints (the visible range, polygons) and sky-plot glyphs, one "
            "feature per station with its station_id and sky view factor (svf) "
            "('gisvis horizon batch').")

    def initAlgorithm(self, config=None):
        self.addParameter(QgsProcessingParameterRasterLayer("DSM", "DSM"))
        self.addParameter(QgsProcessingParameterFeatureSource(
            "STATIONS", "Stations", [QgsProcessing.TypeVectorPoint]))
        self.addParameter(QgsProcessingParameterField(
            "STATION_ID", "Station id field (default station_id / id / name, else the "
            "feature id)", parentLayerParameterName="STATIONS", optional=True))
        self.addParameter(QgsProcessingParameterNumber(
            "HEIGHT", "Eye height above the DSM surface (m)",
            QgsProcessingParameterNumber.Double, 1.5))
        self.addParameter(QgsProcessingParameterNumber(
            "MAX_DISTANCE", "Range of the horizon search (m)",
            QgsProcessingParameterNumber.Double, 300.0, minValue=1e-6))
        self.addParameter(QgsProcessingParameterNumber(
            "AZ_STEP", "Azimuth step (deg, must divide 360)",
            QgsProcessingParameterNumber.Double, 1.0, minValue=1e-6, maxValue=360.0))
        self.addParameter(_extra_param())
        self.addParameter(QgsProcessingParameterFeatureSink(
            "OUTPUT", "Sky-mask footprints", QgsProcessing.TypeVectorPolygon))
        self.addParameter(QgsProcessingParameterFeatureSink(
            "OUTPUT_GLYPHS", "Sky-plot glyphs", QgsProcessing.TypeVectorPolygon))

    def _write_stations(self, parameters, context, dsm_crs, path):
        source = self.parameterAsSource(parameters, "STATIONS", context)
        if source is None:
            raise QgsProcessingException(self.invalidSourceError(parameters, "STATIONS"))
        names = [f.name() for f in source.fields()]
        id_field = self.parameterAsString(parameters, "STATION_ID", context) or next(
            (n for a in _ID_FIELDS for n in names if n.lower() == a), None)
        xform = QgsCoordinateTransform(source.sourceCrs(), dsm_crs, context.transformContext())
        rows, seen = [], set()
        for f in source.getFeatures():
            g = f.geometry()
            if g.isNull() or g.isEmpty():
                continue
            pt = g.asMultiPoint()[0] if g.isMultipart() else g.asPoint()
            try:
                p = xform.transform(QgsPointXY(pt))
            except Exception as exc:
                raise QgsProcessingException(f"station {f.id()}: cannot reproject to the "
                                             f"DSM's CRS ({exc})") from None
            sid = str(f[id_field]) if id_field else str(f.id())
            if sid in seen:
                raise QgsProcessingException(f"station id {sid!r} occurs twice in "
                                             f"{id_field or 'the feature ids'}; pick a "
                                             "unique Station id field")
            seen.add(sid)
            rows.append(f"{_csv(sid)},{p.x()!r},{p.y()!r}")
        if not rows:
            raise QgsProcessingException("Stations: no point features")
        path.write_text("station_id,x_m,y_m\n" + "\n".join(rows) + "\n", encoding="utf-8")
        return len(rows)

    def processAlgorithm(self, parameters, context, feedback):
        dsm, layer = _raster_file(self, parameters, "DSM", context)
        crs = layer.crs()
        with WorkDir() as work:
            stations = work / "stations.csv"
            n = self._write_stations(parameters, context, crs, stations)
            feedback.pushInfo(f"{n} station(s), reprojected to {crs.authid() or 'the DSM CRS'}")
            (work / "stations.prj").write_text(crs.toWkt(), encoding="utf-8")
            out = work / "skymasks.gpkg"
            # gisvis releases whose batch writes only footprints by default take --layers
            layers = (["--layers", "glyph"]
                      if has_option(["horizon", "batch"], "--layers") else [])
            run_gisvis(["horizon", "batch", dsm, str(stations), "-o", str(out), *layers,
                        "--observer-height-m", _num(self.parameterAsDouble(
                            parameters, "HEIGHT", context)),
                        "--max-distance-m", _num(self.parameterAsDouble(
                            parameters, "MAX_DISTANCE", context)),
                        "--step-deg", _num(self.parameterAsDouble(parameters, "AZ_STEP",
                                                                  context))]
                       + _extra(self, parameters, context), feedback, progress=(0, 95))
            results = {}
            for param, layer_name in (("OUTPUT", "skymask_footprint"),
                                      ("OUTPUT_GLYPHS", "skymask_glyph")):
                src = _gpkg_layer(out, layer_name)
                dest = _copy_to_sink(self, parameters, param, context, src, crs, feedback)
                qml = _gpkg_style(out, layer_name)
                if qml and context.willLoadLayerOnCompletion(dest):
                    context.layerToLoadOnCompletionDetails(dest).setPostProcessor(
                        LayerStyle.create(qml))
                results[param] = dest
        return results


def _csv(text: str) -> str:
    return '"' + text.replace('"', '""') + '"' if any(c in text for c in ',"\n') else text


def _session_params(alg, with_dsm_optional: bool):
    alg.addParameter(QgsProcessingParameterFile("LOG", "GnssLogger log (.txt / .txt.gz)"))
    alg.addParameter(QgsProcessingParameterMultipleLayers(
        "NAV", "Navigation file(s) (RINEX)", QgsProcessing.TypeFile))
    alg.addParameter(QgsProcessingParameterRasterLayer("DSM", "DSM",
                                                       optional=with_dsm_optional))
    alg.addParameter(QgsProcessingParameterString(
        "INITIAL", "Initial position: fix, wls or X,Y (DSM CRS)", defaultValue="fix"))


def _session_args(alg, parameters, context, dsm_required: bool):
    args = [_file_path(alg, parameters, "LOG", context)]
    navs = _files(alg, parameters, "NAV", context)
    if not navs:
        raise QgsProcessingException("NAV: give at least one navigation file")
    for n in navs:
        args += ["--nav", n]
    if dsm_required or parameters.get("DSM") not in (None, ""):
        dsm, _ = _raster_file(alg, parameters, "DSM", context)
        args += ["--dsm", dsm]
    args += ["--initial", (alg.parameterAsString(parameters, "INITIAL", context) or "fix").strip()]
    return args


class Position(GisvisAlgorithm):
    """``gisvis position``: the WLS and shadow-matching selection solutions of a session."""

    NAME, TITLE, GROUP = "position", "Position a phone session", "GNSS positioning"
    TAGS = ("gnss", "smartphone", "wls", "gnsslogger", "nlos")
    HELP = ("GnssLogger log + navigation file(s) + optional DSM -> the position layers of "
            "'gisvis position' (fixes, means, error vectors, satellites...) in one GeoPackage, "
            "with a WGS 84 .geojson and a .json summary beside it. The command's report "
            "(including the drop report of filtered measurements) is in the log.")

    def initAlgorithm(self, config=None):
        _session_params(self, with_dsm_optional=True)
        self.addParameter(QgsProcessingParameterNumber(
            "MASK_DEG", "Elevation mask (deg)", QgsProcessingParameterNumber.Double, 15.0))
        self.addParameter(QgsProcessingParameterNumber(
            "HEIGHT", "Phone height above the DSM surface (m)",
            QgsProcessingParameterNumber.Double, 1.5))
        self.addParameter(QgsProcessingParameterString(
            "TRUTH", "Truth point X,Y[,Z] (DSM CRS; optional)", optional=True))
        # measurement filters of `gisvis position` (passed only when changed)
        self.addParameter(_advanced(QgsProcessingParameterNumber(
            "MIN_CN0_DBHZ", "Drop measurements with a C/N0 below (dB-Hz; 0: no floor)",
            QgsProcessingParameterNumber.Double, 0.0, minValue=0.0)))
        self.addParameter(_advanced(QgsProcessingParameterBoolean(
            "DROP_MULTIPATH", "Drop measurements flagged as multipath", defaultValue=False)))
        self.addParameter(_extra_param())
        self.addParameter(QgsProcessingParameterFileDestination(
            "OUTPUT", "Position layers", "GeoPackage (*.gpkg)"))
        self.addOutput(QgsProcessingOutputString("SUMMARY", "Summary JSON file"))

    def processAlgorithm(self, parameters, context, feedback):
        from osgeo import ogr

        dest = Path(self.parameterAsFileOutput(parameters, "OUTPUT", context))
        if dest.suffix.lower() != ".gpkg":
            raise QgsProcessingException(f"OUTPUT must be a .gpkg file, got {dest}")
        args = ["position", "session"] + _session_args(self, parameters, context, False)
        args += ["--mask-deg", _num(self.parameterAsDouble(parameters, "MASK_DEG", context)),
                 "--observer-height-m", _num(self.parameterAsDouble(parameters, "HEIGHT",
                                                                    context))]
        truth = (self.parameterAsString(parameters, "TRUTH", context) or "").strip()
        if truth:
            args += ["--truth", truth]
        cn0 = self.parameterAsDouble(parameters, "MIN_CN0_DBHZ", context)
        if cn0 > 0:
            args += ["--min-cn0-dbhz", _num(cn0)]
        if self.parameterAsBoolean(parameters, "DROP_MULTIPATH", context):
            args += ["--drop-multipath"]
        with WorkDir() as work:
            out = work / dest.name  # the names the CLI prints are those the user gets
            run_gisvis(args + _extra(self, parameters, context) + ["-o", str(out)], feedback,
                       shown={str(work): str(dest.parent)})
            for ext in (".geojson", ".json"):
                if out.with_suffix(ext).is_file():
                    move_output(out.with_suffix(ext), dest.with_suffix(ext))
            move_output(out, dest)
        ds = ogr.Open(str(dest))
        names = [ds.GetLayer(i).GetName() for i in range(ds.GetLayerCount())] if ds else []
        ds = None
        for name in names:
            if name == "layer_styles":
                continue
            uri = f"{dest}|layername={name}"
            context.addLayerToLoadOnCompletion(uri, QgsProcessingContext.LayerDetails(
                name, context.project(), name))
        summary = dest.with_suffix(".json")
        return {"OUTPUT": str(dest), "SUMMARY": str(summary) if summary.is_file() else ""}


class ShadowMatch(GisvisAlgorithm):
    """``gisvis shadow-match``: the score raster and the estimated point."""

    NAME, TITLE, GROUP = "shadowmatch", "Shadow-match a phone session", "GNSS positioning"
    TAGS = ("gnss", "smartphone", "shadow matching", "urban canyon")
    HELP = ("GnssLogger log + navigation file(s) + DSM -> the shadow-matching score "
            "surface (GeoTIFF) on a candidate grid around the initial position, and the "
            "estimate as a point ('gisvis shadow-match').")

    def initAlgorithm(self, config=None):
        _session_params(self, with_dsm_optional=False)
        self.addParameter(QgsProcessingParameterNumber(
            "HALF_WIDTH_M", "Half width of the candidate grid (m)",
            QgsProcessingParameterNumber.Double, 30.0, minValue=1e-6))
        self.addParameter(QgsProcessingParameterNumber(
            "SPACING_M", "Candidate spacing (m, a multiple of the DSM cell)",
            QgsProcessingParameterNumber.Double, 1.0, minValue=1e-6))
        self.addParameter(QgsProcessingParameterNumber(
            "MASK_DEG", "Elevation mask (deg)", QgsProcessingParameterNumber.Double, 15.0))
        self.addParameter(_extra_param())
        self.addParameter(QgsProcessingParameterRasterDestination("OUTPUT", "Score surface"))
        self.addParameter(QgsProcessingParameterFeatureSink(
            "OUTPUT_POINT", "Estimated position", QgsProcessing.TypeVectorPoint))

    def processAlgorithm(self, parameters, context, feedback):
        dest = self.parameterAsOutputLayer(parameters, "OUTPUT", context)
        _, dsm_layer = _raster_file(self, parameters, "DSM", context)
        args = ["shadow-match", "session"] + _session_args(self, parameters, context, True)
        args += ["--half-width-m", _num(self.parameterAsDouble(parameters, "HALF_WIDTH_M",
                                                               context)),
                 "--spacing-m", _num(self.parameterAsDouble(parameters, "SPACING_M", context)),
                 "--mask-deg", _num(self.parameterAsDouble(parameters, "MASK_DEG", context))]
        with WorkDir() as work:
            out = work / "shadow_score.tif"
            lines = run_gisvis(args + _extra(self, parameters, context) + ["-o", str(out)],
                               feedback, progress=(0, 90))
            hit = next((m for m in map(_POSITION.match, lines) if m), None)
            if hit is None:
                raise QgsProcessingException("gisvis shadow-match printed no position line")
            fallback = next((ln.split(":", 1)[1].strip() for ln in lines
                             if ln.startswith("fallback:")), "")
            _style_rasters(work, feedback, (90, 100))
            fields = QgsFields()
            for name, kind in (("x_m", QVariant.Double), ("y_m", QVariant.Double),
                               ("spread_m", QVariant.Double), ("n_best", QVariant.Int),
                               ("n_candidates", QVariant.Int), ("fallback", QVariant.String)):
                fields.append(QgsField(name, kind))
            sink, point_dest = self.parameterAsSink(parameters, "OUTPUT_POINT", context,
                                                    fields, QgsWkbTypes.Point, dsm_layer.crs())
            if sink is None:
                raise QgsProcessingException(self.invalidSinkError(parameters, "OUTPUT_POINT"))
            x, y, spread = (float(v) for v in hit.groups()[:3])
            f = QgsFeature(fields)
            f.setGeometry(QgsGeometry.fromPointXY(QgsPointXY(x, y)))
            f.setAttributes([x, y, spread, int(hit.group(4)), int(hit.group(5)), fallback])
            sink.addFeature(f, QgsFeatureSink.FastInsert)
            move_output(out, dest)
        return {"OUTPUT": dest, "OUTPUT_POINT": point_dest}


ALGORITHMS = (DemBuild, SkyMask, Position, ShadowMatch)
