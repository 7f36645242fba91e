"""The gisvis QGIS plugin: a Processing provider that runs the ``gisvis`` command line.

QGIS loads this package with its own Python and calls :func:`classFactory`.  Nothing here
imports gisvis: every algorithm runs the ``gisvis`` executable of the environment the
plugin was installed from (``gisvis qgis install-plugin`` records it in ``gisvis.json``;
Processing's options page for the provider changes it).
"""


def classFactory(iface):
    """QGIS's entry point: the plugin object (``iface`` is None under ``qgis_process``)."""
    from .plugin import GisvisProcessingPlugin

    return GisvisProcessingPlugin(iface)
