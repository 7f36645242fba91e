"""Fixtures of the plugin tests: QGIS found, and a temporary profile with the plugin.

Everything skips cleanly where QGIS (``qgis_process.bin`` and ``python3-qgis``) is
absent; the helpers are in ``qgis_run.py``.
"""

from __future__ import annotations

import pytest
from qgis_run import Qgis, find_qgis_process, find_qgis_python, gisvis_command


@pytest.fixture(scope="session")
def qgis_tools():
    """``(qgis_process binary, QGIS's python)``; skips when QGIS is not installed."""
    qp = find_qgis_process()
    if qp is None:
        pytest.skip("QGIS not installed (no qgis_process.bin)")
    py = find_qgis_python()
    if py is None:
        pytest.skip("python3-qgis not installed (no PyQGIS)")
    return qp, py


@pytest.fixture(scope="session")
def qgis(qgis_tools, tmp_path_factory):
    """QGIS pointed at a temporary configuration with the plugin installed and enabled."""
    from gisvis.qgis_install import install_plugin

    config = tmp_path_factory.mktemp("qgis_config")
    install_plugin("default", profiles_dir=config / "profiles", executable=gisvis_command())
    return Qgis(*qgis_tools, config)
