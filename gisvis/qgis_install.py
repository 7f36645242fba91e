"""Installing the gisvis QGIS Processing plugin (layer 11, faces).

The plugin (``gisvis/_qgis_plugin/gisvis_processing/``, package data shipped in the
wheel and found the same way from an editable install) is a QGIS Processing provider
whose algorithms run the ``gisvis`` command of *this* environment, so QGIS's own Python
needs none of gisvis's dependencies.  Installing it therefore records which command to
run: :func:`install_plugin` and :func:`package_plugin` write ``gisvis.json``
(``{"executable": ...}``) into the copy they make; the provider uses it as the default
of its "gisvis executable" setting in Processing's options, which the user can change.

* :func:`install_plugin` copies the plugin into a QGIS profile
  (``<profiles>/<profile>/python/plugins/gisvis_processing``) and enables it in the
  profile's ``QGIS/QGIS3.ini`` (``[PythonPlugins] gisvis_processing=true``), the key
  QGIS and ``qgis_process`` read at start-up.
* :func:`package_plugin` writes the zip QGIS's *Plugins > Install from ZIP* accepts:
  one top folder named like the plugin, with ``metadata.txt`` and ``__init__.py``.

The profiles folder is QGIS's: ``$QGIS_CUSTOM_CONFIG_PATH/profiles`` when that
variable is set (QGIS and ``qgis_process`` honour it, which is how the tests use a
temporary profile), else the platform's default.  Nothing here imports QGIS.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import zipfile
from pathlib import Path

from gisvis.errors import InputNotFoundError, OutputWriteError, ParameterError
from gisvis.provenance import atomic_output

__all__ = ["PLUGIN_NAME", "default_profiles_dir", "enable_plugin", "gisvis_executable",
           "install_plugin", "package_plugin", "plugin_source"]

#: The plugin's folder name: QGIS's plugin id, the ``[PythonPlugins]`` key.
PLUGIN_NAME = "gisvis_processing"
#: The file in the installed plugin that records the gisvis command to run.
RECORD_NAME = "gisvis.json"
_SKIP = ("__pycache__", ".pyc", ".pyo", RECORD_NAME)


def plugin_source() -> Path:
    """The plugin folder shipped with this gisvis (package data).

    Returns
    -------
    pathlib.Path
        ``.../gisvis/_qgis_plugin/gisvis_processing``.

    Raises
    ------
    InputNotFoundError
        The folder is missing (a broken installation).
    """
    src = Path(__file__).resolve().parent / "_qgis_plugin" / PLUGIN_NAME
    if not (src / "metadata.txt").is_file():
        raise InputNotFoundError(f"{src}: the QGIS plugin is not in this gisvis installation "
                                 "(reinstall gisvis)")
    return src


def default_profiles_dir() -> Path:
    """QGIS's folder of user profiles, as QGIS itself finds it.

    ``$QGIS_CUSTOM_CONFIG_PATH/profiles`` when the variable is set; else
    ``%APPDATA%/QGIS/QGIS3/profiles`` (Windows),
    ``~/Library/Application Support/QGIS/QGIS3/profiles`` (macOS) or
    ``$XDG_DATA_HOME/QGIS/QGIS3/profiles`` (default ``~/.local/share``).

    Returns
    -------
    pathlib.Path
    """
    custom = os.environ.get("QGIS_CUSTOM_CONFIG_PATH")
    if custom:
        return Path(custom) / "profiles"
    if sys.platform.startswith("win"):
        base = Path(os.environ.get("APPDATA", Path.home() / "AppData" / "Roaming"))
    elif sys.platform == "darwin":
        base = Path.home() / "Library" / "Application Support"
    else:
        base = Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share")
    return base / "QGIS" / "QGIS3" / "profiles"


def gisvis_executable() -> str:
    """The ``gisvis`` command of the running environment (the one the plugin should call).

    The ``gisvis`` console script beside this interpreter (``.venv/bin/gisvis``,
    ``Scripts\\gisvis.exe``), else the one on ``PATH``, else this interpreter
    itself (the plugin then runs ``python -m gisvis.cli.main``).

    Returns
    -------
    str
        An absolute path.
    """
    bindir = Path(sys.executable).parent
    for name in ("gisvis", "gisvis.exe"):
        if (bindir / name).is_file():
            return str((bindir / name).absolute())
    found = shutil.which("gisvis")
    return str(Path(found).absolute()) if found else str(Path(sys.executable).absolute())


def _check_name(value: str, what: str) -> str:
    if not isinstance(value, str) or not value.strip() or any(c in value for c in "/\\") \
            or value in (".", ".."):
        raise ParameterError(f"{what} must be a plain folder name, got {value!r}")
    return value


def _record(executable) -> bytes:
    exe = gisvis_executable() if executable is None else str(executable)
    if not exe.strip():
        raise ParameterError("executable must be a path to the gisvis command, got ''")
    return (json.dumps({"executable": exe}, indent=2) + "\n").encode()


def _plugin_files(src: Path):
    """``(relative path, absolute path)`` of every file of the plugin to ship."""
    for p in sorted(src.rglob("*")):
        rel = p.relative_to(src)
        if p.is_file() and not any(part.endswith(_SKIP) for part in rel.parts):
            yield rel, p


def enable_plugin(ini_path, name: str = PLUGIN_NAME) -> Path:
    """Set ``[PythonPlugins] <name>=true`` in a QGIS settings file, keeping the rest.

    A line edit (QGIS's INI dialect has escapes a generic INI writer would
    rewrite): the key goes first in its section, replacing any old value, or
    the section is appended.  Written atomically.

    Parameters
    ----------
    ini_path : path-like
        A profile's ``QGIS/QGIS3.ini``; created (with its folder) when missing.
    name : str
        The plugin's folder name.

    Returns
    -------
    pathlib.Path
        ``ini_path``.
    """
    ini = Path(ini_path)
    lines = ini.read_text(encoding="utf-8").splitlines() if ini.is_file() else []
    key = f"{name}=true"
    out, section, done = [], None, False
    for line in lines:
        s = line.strip()
        if s.startswith("[") and s.endswith("]"):
            section = s
            out.append(line)
            if s == "[PythonPlugins]" and not done:
                out.append(key)  # first in its section
                done = True
            continue
        if section == "[PythonPlugins]" and s.split("=", 1)[0].strip() == name:
            continue  # the old value (or a duplicate)
        out.append(line)
    if not done:
        if out and out[-1].strip():
            out.append("")
        out += ["[PythonPlugins]", key]
    ini.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(ini, overwrite=True) as tmp:
        tmp.write_text("\n".join(out) + "\n", encoding="utf-8")
    return ini


def install_plugin(profile: str = "default", *, profiles_dir=None, executable=None) -> Path:
    """Copy the gisvis Processing plugin into a QGIS profile and enable it.

    A plugin already there is replaced (the new copy is made beside it and
    swapped in, so a failed copy leaves the old one).  Restart QGIS (or run
    ``qgis_process``) to load it; its algorithms are ``gisvis:dembuild``,
    ``gisvis:skymask``, ``gisvis:position`` and ``gisvis:shadowmatch``.

    Parameters
    ----------
    profile : str
        QGIS user profile name (a folder of ``profiles_dir``).
    profiles_dir : path-like, optional
        QGIS's profiles folder (default :func:`default_profiles_dir`).
    executable : path-like, optional
        The gisvis command the plugin runs (default :func:`gisvis_executable`,
        this environment's); changeable later in Processing's options.

    Returns
    -------
    pathlib.Path
        The installed plugin folder.

    Raises
    ------
    ParameterError
        ``profile`` is not a plain folder name.
    OutputWriteError
        The profile folder cannot be written.
    """
    _check_name(profile, "profile")
    record = _record(executable)
    src = plugin_source()
    root = Path(default_profiles_dir() if profiles_dir is None else profiles_dir) / profile
    plugins = root / "python" / "plugins"
    dest = plugins / PLUGIN_NAME
    try:
        plugins.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{PLUGIN_NAME}.", suffix=".partial", dir=plugins))
    except OSError as exc:
        raise OutputWriteError(f"{plugins}: cannot write the QGIS profile ({exc}); "
                               "check --profiles-dir / --profile") from None
    old = None
    try:
        for rel, p in _plugin_files(src):
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(p, tmp / rel)
        (tmp / RECORD_NAME).write_bytes(record)
        if dest.exists() or dest.is_symlink():
            old = dest.with_name(f".{PLUGIN_NAME}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(dest, old)
        os.replace(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None and old.exists() and not dest.exists():
            os.replace(old, dest)  # put the previous plugin back
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    enable_plugin(root / "QGIS" / "QGIS3.ini")
    return dest


def package_plugin(output, *, executable=None, overwrite: bool = False) -> Path:
    """Write the plugin as a zip for QGIS's *Plugins > Install from ZIP*.

    The zip holds one folder, ``gisvis_processing/``, with the plugin's files
    and ``gisvis.json`` recording ``executable`` (on another machine, set the
    path in *Settings > Options > Processing > Providers > gisvis*).

    Parameters
    ----------
    output : path-like
        The ``.zip`` to write.
    executable : path-like, optional
        The gisvis command recorded (default :func:`gisvis_executable`).
    overwrite : bool
        Replace an existing ``output``.

    Returns
    -------
    pathlib.Path
        ``output``.

    Raises
    ------
    ParameterError
        ``output`` does not end in ``.zip``.
    """
    output = Path(output)
    if output.suffix.lower() != ".zip":
        raise ParameterError(f"{output}: output must end in .zip")
    record = _record(executable)
    src = plugin_source()
    with atomic_output(output, overwrite=overwrite) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for rel, p in _plugin_files(src):
                zf.write(p, f"{PLUGIN_NAME}/{rel.as_posix()}")
            zf.writestr(f"{PLUGIN_NAME}/{RECORD_NAME}", record)
    return output
