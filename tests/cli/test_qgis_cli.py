"""``gisvis qgis install-plugin`` / ``package`` / ``style`` through click's CliRunner.

No QGIS needed: the installed files are compared with the plugin folder the package
ships (listed here independently), the settings file is read back with
:mod:`configparser` (QGIS's INI is plain ``key=value`` lines), and the zip is read back
with :mod:`zipfile`.  ``tests/qgis/`` loads both in QGIS itself.
"""

from __future__ import annotations

import configparser
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import rasterio
from click.testing import CliRunner

import gisvis
from gisvis.cli.main import cli
from gisvis.io.styles import raster_qml

PLUGIN = Path(gisvis.__file__).resolve().parent / "_qgis_plugin" / "gisvis_processing"
# what QGIS needs of a plugin (QGIS's plugin_installer and qgis.utils.findPlugins)
REQUIRED_METADATA = ("name", "qgisMinimumVersion", "description", "about", "version",
                     "author", "email", "repository")


def _source_files() -> dict:
    return {p.relative_to(PLUGIN).as_posix(): p.read_bytes() for p in PLUGIN.rglob("*")
            if p.is_file() and "__pycache__" not in p.parts}


def _run(*args, code=0):
    r = CliRunner().invoke(cli, [str(a) for a in args])
    assert r.exit_code == code, r.output
    return r.output


def _ini(path) -> configparser.ConfigParser:
    cp = configparser.ConfigParser(interpolation=None, strict=False)
    cp.optionxform = str
    cp.read(path, encoding="utf-8")
    return cp


def test_install_copies_the_plugin_and_enables_it(tmp_path):
    exe = tmp_path / "bin" / "gisvis"
    out = _run("qgis", "install-plugin", "--profiles-dir", tmp_path, "--profile", "survey",
               "--executable", exe)
    dest = tmp_path / "survey" / "python" / "plugins" / "gisvis_processing"
    assert str(dest) in out
    got = {p.relative_to(dest).as_posix(): p.read_bytes() for p in dest.rglob("*") if p.is_file()}
    record = json.loads(got.pop("gisvis.json"))
    assert got == _source_files()
    assert record == {"executable": str(exe)}
    ini = _ini(tmp_path / "survey" / "QGIS" / "QGIS3.ini")
    assert ini["PythonPlugins"]["gisvis_processing"] == "true"


def test_install_keeps_the_other_settings_and_replaces_an_old_copy(tmp_path):
    ini_path = tmp_path / "default" / "QGIS" / "QGIS3.ini"
    ini_path.parent.mkdir(parents=True)
    before = ("[General]\nlocale\\userLocale=en_US\n\n[PythonPlugins]\nprocessing=true\n"
              "gisvis_processing=false\n\n[qgis]\nstylesheet\\fontPointSize=10\n")
    ini_path.write_text(before, encoding="utf-8")
    stale = tmp_path / "default" / "python" / "plugins" / "gisvis_processing" / "stale.py"
    stale.parent.mkdir(parents=True)
    stale.write_text("old = True\n")
    _run("qgis", "install-plugin", "--profiles-dir", tmp_path, "--quiet")
    _run("qgis", "install-plugin", "--profiles-dir", tmp_path, "--quiet")  # twice: idempotent
    assert not stale.exists()
    text = ini_path.read_text(encoding="utf-8")
    assert text.count("gisvis_processing=") == 1
    ini, old = _ini(ini_path), _ini_from_text(before)
    assert ini["PythonPlugins"]["gisvis_processing"] == "true"
    for section in old.sections():  # everything else as it was
        for key, value in old[section].items():
            if key != "gisvis_processing":
                assert ini[section][key] == value
    assert not list(stale.parent.parent.glob(".gisvis_processing*"))


def _ini_from_text(text):
    cp = configparser.ConfigParser(interpolation=None, strict=False)
    cp.optionxform = str
    cp.read_string(text)
    return cp


def test_install_honours_qgis_custom_config_path(tmp_path, monkeypatch):
    monkeypatch.setenv("QGIS_CUSTOM_CONFIG_PATH", str(tmp_path / "cfg"))
    _run("qgis", "install-plugin", "--quiet")
    assert (tmp_path / "cfg" / "profiles" / "default" / "python" / "plugins"
            / "gisvis_processing" / "metadata.txt").is_file()


@pytest.mark.parametrize("profile", ["../elsewhere", "a/b", ""])
def test_a_bad_profile_is_one_line(tmp_path, profile):
    out = _run("qgis", "install-plugin", "--profiles-dir", tmp_path, "--profile", profile, code=1)
    assert out.startswith("Error: ") and "profile" in out and len(out.strip().splitlines()) == 1
    assert not any(tmp_path.iterdir())


def test_package_writes_an_install_from_zip_archive(tmp_path):
    out = tmp_path / "gisvis_processing.zip"
    _run("qgis", "package", "-o", out, "--executable", "/opt/gisvis/bin/gisvis", "--quiet")
    with zipfile.ZipFile(out) as zf:
        assert zf.testzip() is None
        names = zf.namelist()
        files = {n.split("/", 1)[1]: zf.read(n) for n in names}
    # one root folder, the plugin's name (QGIS takes the folder of the shortest metadata.txt)
    assert {n.split("/", 1)[0] for n in names} == {"gisvis_processing"}
    assert json.loads(files.pop("gisvis.json")) == {"executable": "/opt/gisvis/bin/gisvis"}
    assert files == _source_files()
    meta = configparser.ConfigParser(interpolation=None)
    meta.optionxform = str
    meta.read_string(files["metadata.txt"].decode("utf-8"))
    assert all(meta["general"].get(k) for k in REQUIRED_METADATA)
    assert meta["general"]["hasProcessingProvider"] == "yes"  # qgis_process loads it
    assert meta["general"]["icon"] in files
    # a second run needs --overwrite
    err = _run("qgis", "package", "-o", out, code=1)
    assert err.startswith("Error: ") and len(err.strip().splitlines()) == 1
    _run("qgis", "package", "-o", out, "--overwrite", "--quiet")


def test_package_needs_a_zip_name(tmp_path):
    err = _run("qgis", "package", "-o", tmp_path / "plugin.tar", code=1)
    assert ".zip" in err and not (tmp_path / "plugin.tar").exists()


def test_style_writes_the_raster_qml(tmp_path, sample_dir):
    tif = tmp_path / "campus_dsm.tif"
    tif.write_bytes((sample_dir / "campus_dsm.tif").read_bytes())
    _run("qgis", "style", tmp_path, "--quiet")
    with rasterio.open(tif) as src:  # the stretch of the style: the data's own min/max
        a = src.read(1, masked=True).astype(float).filled(np.nan)
    ok = np.isfinite(a)
    assert tif.with_suffix(".qml").read_text(encoding="utf-8") == raster_qml(
        float(a[ok].min()), float(a[ok].max()), "dsm")
