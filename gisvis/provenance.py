"""Provenance records and atomic, no-clobber output writing.

Every output records the gisvis version, the parameters and the input file names
and hashes (as richdem does).  Every write goes to a temporary file in the
target folder and is renamed into place only when complete, so a partial result
never looks finished.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from pathlib import Path

from gisvis.errors import OutputExistsError, OutputWriteError

__all__ = ["file_sha256", "provenance", "provenance_json", "atomic_output", "check_output"]


def file_sha256(path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def provenance(params: dict, inputs=()) -> dict:
    """A provenance record.

    Parameters
    ----------
    params : dict
        Parameters of the step (JSON-serialisable values; others are ``str``-ed).
    inputs : iterable of path-like
        Input files; each is recorded by name and SHA-256.

    Returns
    -------
    dict
        ``{"software": "gisvis X.Y.Z", "params": {...}, "inputs": [...]}``.
    """
    from gisvis import __version__

    rec_inputs = []
    for p in inputs:
        p = Path(p)
        rec_inputs.append({"name": p.name, "sha256": file_sha256(p) if p.is_file() else None})
    return {
        "software": f"gisvis {__version__}",
        "params": json.loads(json.dumps(params, default=str)),
        "inputs": rec_inputs,
    }


def provenance_json(params: dict, inputs=()) -> str:
    """:func:`provenance` as a compact JSON string (for tags and metadata)."""
    return json.dumps(provenance(params, inputs), sort_keys=True)


def check_output(path, overwrite: bool = False) -> Path:
    """Fail early if ``path`` exists (without ``overwrite``) or its folder is unwritable.

    Raises
    ------
    OutputExistsError, OutputWriteError
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise OutputExistsError(f"{path} exists; pass overwrite=True (--overwrite) to replace it")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise OutputWriteError(f"cannot write {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise OutputWriteError(f"cannot write {path}: folder {parent} is not writable")
    return path


@contextlib.contextmanager
def atomic_output(path, overwrite: bool = False):
    """Yield a temporary path beside ``path``; rename it to ``path`` on success.

    On any exception the temporary file is removed and ``path`` is untouched.
    The temporary name keeps the suffix so drivers chosen by extension work.

    Parameters
    ----------
    path : path-like
        Final output path.
    overwrite : bool
        Replace an existing file.
    """
    path = check_output(path, overwrite)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".partial{path.suffix}",
                               dir=path.parent if str(path.parent) else ".")
    os.close(fd)
    os.unlink(tmp)  # drivers such as GPKG refuse to open an existing empty file
    tmp = Path(tmp)
    try:
        yield tmp
        if not tmp.exists():
            raise OutputWriteError(f"writer produced no file for {path}")
        os.replace(tmp, path)
    except BaseException:
        for p in tmp.parent.glob(tmp.name + "*"):  # sidecars like .aux.xml
            with contextlib.suppress(OSError):
                p.unlink()
        raise
