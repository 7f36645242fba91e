"""Running QGIS for the plugin tests: ``qgis_process.bin``, QGIS's Python, a temporary profile.

The plugin is installed with :func:`gisvis.qgis_install.install_plugin` into a
temporary configuration folder that QGIS is pointed at with ``QGIS_CUSTOM_CONFIG_PATH``;
``qgis_process.bin`` is called directly (Debian's ``qgis_process`` wrapper passes
``--noversioncheck``, which the binary rejects).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
HELPER = HERE / "qgis_helper.py"


def _is_script(path) -> bool:
    with open(path, "rb") as f:
        return f.read(2) == b"#!"


def find_qgis_process():
    """The ``qgis_process`` binary (not Debian's wrapper script), or None."""
    for name in ("qgis_process.bin", "qgis_process"):
        p = shutil.which(name)
        if p and Path(p).is_file() and not _is_script(p):
            return p  # the binary, not a wrapper script
    for p in (Path("/usr/bin/qgis_process.bin"), Path("/usr/lib/qgis/qgis_process.bin")):
        if p.is_file():
            return str(p)
    return None


def find_qgis_python():
    """A Python that imports ``qgis.core`` (the system ``python3`` with python3-qgis), or None."""
    for exe in ("/usr/bin/python3", shutil.which("python3")):
        if exe and Path(exe).is_file():
            r = subprocess.run([exe, "-c", "import qgis.core"], capture_output=True)
            if r.returncode == 0:
                return exe
    return None


def gisvis_command() -> str:
    """The venv's gisvis console script (the command the installed plugin records)."""
    exe = Path(sys.executable).parent / "gisvis"
    return str(exe) if exe.is_file() else sys.executable


class Qgis:
    """A QGIS configuration folder with the plugin installed, and ways to run QGIS in it."""

    def __init__(self, qgis_process, python, config):
        self.qgis_process, self.python, self.config = qgis_process, python, Path(config)
        self.runtime = self.config / "runtime"
        self.runtime.mkdir(mode=0o700, parents=True, exist_ok=True)

    @property
    def plugins_dir(self) -> Path:
        return self.config / "profiles" / "default" / "python" / "plugins"

    def env(self) -> dict:
        env = {k: v for k, v in os.environ.items()
               if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
        # GDAL_PAM_ENABLED=NO: QGIS writes no .aux.xml statistics beside the sample's DSM
        env.update(QGIS_CUSTOM_CONFIG_PATH=str(self.config), QT_QPA_PLATFORM="offscreen",
                   XDG_RUNTIME_DIR=str(self.runtime), GDAL_PAM_ENABLED="NO")
        return env

    def process(self, *args, check=True, timeout=300):
        """Run ``qgis_process.bin ARGS``; the CompletedProcess."""
        r = subprocess.run([self.qgis_process, *map(str, args)], capture_output=True, text=True,
                           env=self.env(), timeout=timeout)
        if check and r.returncode != 0:
            raise AssertionError(f"qgis_process {' '.join(map(str, args))} failed "
                                 f"({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
        return r

    def run(self, alg, full=False, **params):
        """``qgis_process.bin --json run ALG -- K=V ...``: its results (all of its JSON: full)."""
        argv = []
        for k, v in params.items():
            for item in (v if isinstance(v, (list, tuple)) else [v]):
                argv.append(f"{k}={item}")
        r = self.process("--json", "run", alg, "--", *argv)
        doc = json.loads(r.stdout)
        return doc if full else doc["results"]

    def helper(self, *args, timeout=300):
        """Run ``qgis_helper.py ARGS`` with QGIS's Python; its JSON answer."""
        r = subprocess.run([self.python, str(HELPER), *map(str, args)], capture_output=True,
                           text=True, env=self.env(), timeout=timeout)
        if r.returncode != 0 or "@@JSON@@" not in r.stdout:
            raise AssertionError(f"qgis_helper {args[0]} failed ({r.returncode}):\n"
                                 f"{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
        return json.loads(r.stdout.rsplit("@@JSON@@", 1)[1])

    def layers(self, *uri_kind):
        """Open ``(uri, "raster"|"vector")`` pairs with PyQGIS: validity, CRS, size."""
        return self.helper("layers", *[x for pair in uri_kind for x in pair])
