"""The ``gisvis`` Processing provider and its one setting, the gisvis executable."""

from qgis.core import QgsProcessingProvider
from qgis.PyQt.QtGui import QIcon

from .algorithms import ALGORITHMS, ICON
from .runner import EXECUTABLE_SETTING, recorded_executable


class GisvisProvider(QgsProcessingProvider):
    """Provider id ``gisvis``: dembuild, skymask, position, shadowmatch."""

    def id(self):
        return "gisvis"

    def name(self):
        return "gisvis"

    def longName(self):
        return "gisvis (smartphone GNSS visibility from 3D surface models)"

    def icon(self):
        return QIcon(str(ICON))

    def svgIconPath(self):
        return str(ICON)

    def load(self):
        from processing.core.ProcessingConfig import ProcessingConfig, Setting

        ProcessingConfig.settingIcons[self.name()] = self.icon()
        ProcessingConfig.addSetting(Setting(
            self.name(), EXECUTABLE_SETTING, "gisvis executable (the command line the "
            "algorithms run; recorded by 'gisvis qgis install-plugin')",
            recorded_executable(), valuetype=Setting.FILE))
        ProcessingConfig.readSettings()
        self.refreshAlgorithms()
        return True

    def unload(self):
        from processing.core.ProcessingConfig import ProcessingConfig

        ProcessingConfig.removeSetting(EXECUTABLE_SETTING)

    def loadAlgorithms(self):
        for cls in ALGORITHMS:
            self.addAlgorithm(cls())

    def supportedOutputRasterLayerExtensions(self):
        return ["tif"]  # the gisvis CLI writes GeoTIFF

    def defaultRasterFileExtension(self):
        return "tif"
