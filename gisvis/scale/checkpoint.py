"""Crash-safe checkpoint of a partitioned batch: part files + a hashed manifest.

A batch writing ``output`` keeps its work in ``<output>.work/``:

* one part file per finished partition (``<prefix><name><suffix>``, e.g.
  ``chunk_00007.npz``), written atomically (temporary file, fsync, rename) by
  whichever process computed it;
* ``manifest.json``, atomically replaced after each finished partition, with

  - ``run_key``: SHA-256 of the parameters, the input's identity and the
    software version; a checkpoint with another key is refused
    (:class:`CheckpointError`) unless the caller starts afresh;
  - ``chunks``: partition name -> list of its item (station) ids;
  - ``hashes``: partition name -> SHA-256 of its part file;
  - ``stations``: item id -> a key (e.g. its coordinates) to detect items
    that changed since the checkpoint.

Only the manifest says what is done.  A part file written but not yet
recorded (a kill between the two) is simply overwritten later; a recorded part
whose file is missing, truncated or altered (hash mismatch) is dropped by
:meth:`Checkpoint.verify` / :meth:`Checkpoint.read_part` and its items are
computed again.  So after a kill of the client, of a worker, or of the whole
machine, rerunning the same command loses and duplicates nothing and redoes
only unfinished work.

:class:`gisvis.horizon.batch.horizon_batch` keeps its checkpoint here; the
generic :func:`gisvis.scale.executors.map_partitions` takes one too.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import shutil
from pathlib import Path

from ..errors import CheckpointError

__all__ = ["Checkpoint", "run_key", "write_json_atomic", "write_part", "sha256_bytes",
           "CorruptPartError"]

logger = logging.getLogger(__name__)

MANIFEST = "manifest.json"


class CorruptPartError(CheckpointError):
    """A recorded part file is missing or does not match its recorded hash."""

    def __init__(self, name, msg):
        super().__init__(msg)
        self.name = name


def sha256_bytes(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def run_key(obj) -> str:
    """SHA-256 of the canonical JSON of ``obj`` (parameters, input identity, version)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def write_json_atomic(path, obj) -> None:
    """Write JSON to ``path`` via a fsynced temporary file and an atomic rename."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(obj, f, sort_keys=True)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_part(path, data: bytes) -> str:
    """Write ``data`` to ``path`` atomically (fsync + rename); return its SHA-256.

    The temporary name is unique per process, so two processes writing the
    same part (a zombie task of a killed run and its replacement) never
    interleave bytes: the file is always one whole writer's output.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{os.urandom(4).hex()}.partial")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return sha256_bytes(data)


class Checkpoint:
    """The manifest and part files of one batch (see the module docstring).

    Build it with :meth:`open`.  Not safe for two runs at once.

    Parameters
    ----------
    work : Path
        The work folder.
    manifest : dict
        The manifest as loaded or created.
    writer : callable, optional
        ``writer(path, obj)`` replacing :func:`write_json_atomic` (tests inject
        crashes here).
    prefix, suffix : str
        Part file name around the partition name.
    """

    def __init__(self, work, manifest: dict, *, writer=None, prefix: str = "chunk_",
                 suffix: str = ".npz"):
        self.work = Path(work)
        self.manifest = manifest
        self._writer = writer or write_json_atomic
        self.prefix = prefix
        self.suffix = suffix
        manifest.setdefault("hashes", {})
        manifest.setdefault("chunks", {})
        manifest.setdefault("stations", {})

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def open(cls, work, *, key: str, meta: dict | None = None, resume: bool = True,
             overwrite: bool = False, version: int = 2, what: str = "input", writer=None,
             prefix: str = "chunk_", suffix: str = ".npz") -> "Checkpoint":
        """Load the checkpoint in ``work`` or start a fresh one.

        Parameters
        ----------
        work : path-like
            Work folder (created if needed).
        key : str
            Run key (:func:`run_key` of parameters and input identity).
        meta : dict, optional
            Stored in the manifest (e.g. ``{"params": ..., "dsm": ...}``) and
            quoted in the error when the key differs.
        resume : bool
            Reuse a checkpoint with the same key; False discards any.
        overwrite : bool
            Discard a checkpoint with another key instead of raising.
        version : int
            Manifest layout version (part of the stored data).
        what : str
            Name of the input in messages ("DSM", "point cloud").

        Raises
        ------
        CheckpointError
            Unreadable manifest, or a checkpoint made with another key while
            ``resume`` and not ``overwrite``.
        """
        work = Path(work)
        meta = dict(meta or {})
        man_path = work / MANIFEST
        manifest = None
        if work.exists() and man_path.is_file() and resume:
            try:
                manifest = json.loads(man_path.read_text())
                if not isinstance(manifest, dict):
                    raise ValueError("not an object")
            except (OSError, ValueError):
                raise CheckpointError(f"checkpoint {man_path} is unreadable; rerun with "
                                      "resume=False (--no-resume) to start over") from None
            if manifest.get("run_key") != key:
                if not overwrite:
                    src = manifest.get("dsm") or manifest.get("input") or {}
                    raise CheckpointError(
                        f"checkpoint {work} was made with other parameters or another {what} "
                        f"(was {manifest.get('params')}, {what} "
                        f"{src.get('name') if isinstance(src, dict) else src}); rerun with the "
                        "same ones, or with overwrite=True / resume=False "
                        "(--overwrite / --no-resume) to start over")
                manifest = None
        fresh = manifest is None
        if fresh:
            if work.exists():
                shutil.rmtree(work)
            work.mkdir(parents=True)
            manifest = {"run_key": key, **meta, "chunks": {}, "hashes": {}, "stations": {},
                        "version": version}
        ck = cls(work, manifest, writer=writer, prefix=prefix, suffix=suffix)
        if fresh:
            ck.save()
        return ck

    # -- state ----------------------------------------------------------------------------
    @property
    def chunks(self) -> dict:
        """Finished partitions: name -> list of item ids."""
        return self.manifest["chunks"]

    @property
    def hashes(self) -> dict:
        """Finished partitions: name -> SHA-256 of the part file."""
        return self.manifest["hashes"]

    @property
    def stations(self) -> dict:
        """Finished items: id -> key."""
        return self.manifest["stations"]

    @property
    def manifest_path(self) -> Path:
        return self.work / MANIFEST

    def part_path(self, name: str) -> Path:
        """Path of the part file of partition ``name``."""
        return self.work / f"{self.prefix}{name}{self.suffix}"

    def next_index(self) -> int:
        """One past the highest recorded numeric partition name (0 when none)."""
        return 1 + max((int(k) for k in self.chunks if str(k).isdigit()), default=-1)

    def save(self) -> None:
        """Atomically replace the manifest on disk."""
        self._writer(self.manifest_path, self.manifest)

    # -- updates --------------------------------------------------------------------------
    def record(self, name: str, ids, sha256: str, keys=None) -> None:
        """Mark partition ``name`` finished (its part file already written) and save.

        Parameters
        ----------
        name : str
        ids : sequence of str
            The items the part holds.
        sha256 : str
            Hash of the part file's bytes.
        keys : sequence, optional
            One key per id (stored in ``stations``); default None each.
        """
        ids = [str(i) for i in ids]
        keys = [None] * len(ids) if keys is None else list(keys)
        self.chunks[name] = ids
        self.hashes[name] = sha256
        for sid, k in zip(ids, keys):
            self.stations[sid] = k
        self.save()

    def drop(self, names) -> None:
        """Forget partitions (their items become unfinished) and save."""
        names = [n for n in names if n in self.chunks]
        if not names:
            return
        for n in names:
            for sid in self.chunks.pop(n):
                self.stations.pop(sid, None)
            self.hashes.pop(n, None)
            with contextlib.suppress(OSError):
                self.part_path(n).unlink()
        self.save()

    # -- integrity ------------------------------------------------------------------------
    def _check(self, name: str) -> bytes:
        path = self.part_path(name)
        want = self.hashes.get(name)
        try:
            data = path.read_bytes()
        except OSError:
            raise CorruptPartError(name, f"part {path.name} of the checkpoint is missing") \
                from None
        if want is None or sha256_bytes(data) != want:
            raise CorruptPartError(name, f"part {path.name} of the checkpoint is corrupt "
                                         "(hash mismatch)")
        return data

    def read_part(self, name: str) -> bytes:
        """The bytes of a recorded part, checked against its hash.

        Raises
        ------
        CorruptPartError
            The file is missing or its SHA-256 differs from the manifest's.
        """
        return self._check(name)

    def verify(self) -> list[str]:
        """Check every recorded part's hash; drop (and log) the bad ones.

        Returns
        -------
        list of str
            Names of the partitions dropped (to be recomputed).
        """
        bad = []
        for name in sorted(self.chunks):
            try:
                self._check(name)
            except CorruptPartError as exc:
                logger.warning("%s; its %d item(s) will be recomputed", exc,
                               len(self.chunks[name]))
                bad.append(name)
        self.drop(bad)
        return bad

    def remove(self) -> None:
        """Delete the work folder."""
        with contextlib.suppress(OSError):
            shutil.rmtree(self.work)
