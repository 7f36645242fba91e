"""``gisvis.qgis_install``: what ships, the settings edit, the recorded command (no QGIS needed)."""

from __future__ import annotations

import ast
import configparser
import fnmatch
import sys
from pathlib import Path

import pytest

from gisvis.qgis_install import (PLUGIN_NAME, enable_plugin, gisvis_executable, install_plugin,
                                 plugin_source)

ROOT = Path(__file__).resolve().parents[2]


def test_the_wheel_ships_every_plugin_file():
    """pyproject's package-data patterns cover the whole plugin folder (else a wheel lacks it)."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    patterns = cfg["tool"]["setuptools"]["package-data"]["gisvis"]
    pkg = ROOT / "gisvis"
    files = [p.relative_to(pkg).as_posix() for p in plugin_source().rglob("*")
             if p.is_file() and "__pycache__" not in p.parts]
    assert "_qgis_plugin/gisvis_processing/metadata.txt" in files
    # setuptools globs like glob.glob: "*" stays inside one folder
    missing = [f for f in files if not any(
        f.rsplit("/", 1)[0] == pat.rsplit("/", 1)[0]
        and fnmatch.fnmatchcase(f.rsplit("/", 1)[1], pat.rsplit("/", 1)[1]) for pat in patterns)]
    assert not missing, missing


def test_the_plugin_imports_no_gisvis():
    """The plugin runs in QGIS's Python, which has no gisvis: only qgis, Processing and stdlib."""
    allowed = {"qgis", "processing", "osgeo"} | set(sys.stdlib_module_names)
    bad = []
    for path in plugin_source().rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0
                     else [])
            bad += [f"{path.name}: {n}" for n in names if n.split(".")[0] not in allowed]
    assert not bad, bad


def _read(ini: Path) -> configparser.ConfigParser:
    cp = configparser.ConfigParser(interpolation=None, strict=False)
    cp.optionxform = str
    cp.read(ini, encoding="utf-8")
    return cp


def test_enable_plugin_creates_the_file_and_section(tmp_path):
    ini = enable_plugin(tmp_path / "QGIS" / "QGIS3.ini")
    assert _read(ini)["PythonPlugins"][PLUGIN_NAME] == "true"
    text = "[General]\nfoo=1\n"
    ini.write_text(text)
    enable_plugin(ini)
    cp = _read(ini)
    assert cp["General"]["foo"] == "1" and cp["PythonPlugins"][PLUGIN_NAME] == "true"


def test_enable_plugin_replaces_every_old_value(tmp_path):
    ini = tmp_path / "QGIS3.ini"
    ini.write_text(f"[PythonPlugins]\n{PLUGIN_NAME}=false\nprocessing=true\n{PLUGIN_NAME} = false\n"
                   f"[Other]\n{PLUGIN_NAME}=keep\n")
    enable_plugin(ini)
    lines = ini.read_text().splitlines()
    section = lines[:lines.index("[Other]")]
    assert [ln for ln in section if ln.startswith(PLUGIN_NAME)] == [f"{PLUGIN_NAME}=true"]
    assert "processing=true" in section and f"{PLUGIN_NAME}=keep" in lines  # other sections kept


def test_the_recorded_command_is_this_environments_gisvis(tmp_path):
    exe = Path(gisvis_executable())
    assert exe.is_absolute() and exe.is_file()
    assert exe.parent == Path(sys.executable).parent or exe == Path(sys.executable).absolute() \
        or exe.name.startswith("gisvis")
    dest = install_plugin("p", profiles_dir=tmp_path)
    assert (dest / "gisvis.json").read_text().count(str(exe)) == 1
