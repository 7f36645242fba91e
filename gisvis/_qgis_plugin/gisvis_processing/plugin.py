"""The plugin object: registers the gisvis Processing provider (also under ``qgis_process``)."""

from qgis.core import QgsApplication


class GisvisProcessingPlugin:
    """Adds the ``gisvis`` provider to the Processing registry while loaded."""

    def __init__(self, iface):
        self.iface = iface
        self.provider = None

    def initProcessing(self):
        from .provider import GisvisProvider

        if self.provider is None:
            self.provider = GisvisProvider()
            QgsApplication.processingRegistry().addProvider(self.provider)

    def initGui(self):
        self.initProcessing()

    def unload(self):
        if self.provider is not None:
            QgsApplication.processingRegistry().removeProvider(self.provider)
            self.provider = None
