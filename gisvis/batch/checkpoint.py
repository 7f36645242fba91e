"""Crash-safe checkpoint of a partitioned batch: part files + a hashed, journaled manifest.

A batch writing ``output`` keeps its work in ``<output>.work/``:

* one part file per finished partition (``<prefix><name><suffix>``, e.g.
  ``chunk_00007.npz``), written atomically (temporary file, fsync, rename) by
  whichever process computed it;
* ``manifest.json``, the *base* state, atomically replaced only when the
  checkpoint is created or compacted:

  - ``run_key``: SHA-256 of the parameters, the input's identity and the
    software version; a checkpoint with another key is refused
    (:class:`CheckpointError`) unless the caller starts afresh;
  - ``chunks``: partition name -> list of its item (station) ids;
  - ``hashes``: partition name -> SHA-256 of its part file;
  - ``stations``: item id -> a key (e.g. its coordinates) to detect items
    that changed since the checkpoint;
  - ``generation``: which journal belongs to this base;

* ``journal.<generation>.jsonl``, an append-only journal: one line per
  finished partition (its name, ids, item keys and part hash) or per drop,
  each line carrying a checksum and fsync'd before the partition counts as
  done.  Recording a partition therefore costs one short append, not a
  rewrite of the whole manifest (which made a 100k-station batch quadratic).

The state is the base with the journal replayed on top.  A torn last line (a
kill in the middle of an append) or any damaged line fails its checksum; it
and everything after it are ignored (those partitions are simply computed
again) and cut off before the next append.  :meth:`Checkpoint.compact` folds
the journal into a new base (new generation, then the old journal is
deleted; a crash in between leaves the new base and a stale journal that is
ignored).  It runs when a checkpoint is resumed, and when a session batch
ends with failed sessions and keeps its work folder; after a successful final
merge the whole work folder is deleted.  :meth:`Checkpoint.state` /
:func:`read_state` give the replayed state without touching the files.

Only the manifest + journal say what is done.  A part file written but not
yet recorded (a kill between the two) is simply overwritten later; a recorded
part whose file is missing, truncated or altered (hash mismatch) is dropped by
:meth:`Checkpoint.verify` / :meth:`Checkpoint.read_part` and its items are
computed again.  So after a kill of the client, of a worker, or of the whole
machine, rerunning the same command loses and duplicates nothing and redoes
only unfinished work.

Every batch of :mod:`gisvis.batch` keeps its checkpoint here
(:func:`~gisvis.batch.horizons.horizon_batch`, the session batches of
:mod:`gisvis.batch.sessions`, :func:`~gisvis.batch.dem_streamed.build_dem_streamed`);
the generic :func:`gisvis.batch.executors.map_partitions` takes one too.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import json
import logging
import os
import shutil
from pathlib import Path

from gisvis.errors import CheckpointError

__all__ = ["Checkpoint", "run_key", "write_json_atomic", "write_part", "sha256_bytes",
           "CorruptPartError", "append_line", "read_state", "work_dir_for"]

logger = logging.getLogger(__name__)

MANIFEST = "manifest.json"
JOURNAL = "journal.{}.jsonl"


class CorruptPartError(CheckpointError):
    """A recorded part file is missing or does not match its recorded hash."""

    def __init__(self, name, msg):
        super().__init__(msg)
        self.name = name


def work_dir_for(output) -> Path:
    """The work folder of a batch writing the file ``output``: ``<output>.work`` beside it."""
    output = Path(output)
    return output.with_name(output.name + ".work")


def sha256_bytes(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def run_key(obj) -> str:
    """SHA-256 of the canonical JSON of ``obj`` (parameters, input identity, version)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def _fsync_dir(path: Path) -> None:
    # make a rename / a new file durable (POSIX); not possible everywhere
    with contextlib.suppress(OSError, AttributeError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def write_json_atomic(path, obj) -> None:
    """Write JSON to ``path`` via a fsynced temporary file and an atomic rename."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(obj, f, sort_keys=True)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def append_line(path, line: bytes) -> None:
    """Append one journal line (bytes ending in ``\\n``) to ``path`` and fsync it."""
    with open(path, "ab") as f:
        f.write(line)
        f.flush()
        os.fsync(f.fileno())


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


# -- journal lines ----------------------------------------------------------------------------
def _encode(entry: dict) -> bytes:
    body = json.dumps(entry, sort_keys=True, separators=(",", ":"))
    crc = hashlib.sha256(body.encode()).hexdigest()[:16]
    return (json.dumps({"c": crc, "e": entry}, sort_keys=True, separators=(",", ":"))
            + "\n").encode()


def _decode(line: bytes):
    """The entry of one complete journal line, or None if it is torn or damaged."""
    try:
        obj = json.loads(line)
        entry = obj["e"]
        body = json.dumps(entry, sort_keys=True, separators=(",", ":"))
        if hashlib.sha256(body.encode()).hexdigest()[:16] != obj["c"]:
            return None
        if entry.get("op") not in ("add", "drop"):
            return None
        return entry
    except (ValueError, TypeError, KeyError, AttributeError):
        return None


def _read_journal(path: Path):
    """(entries, good_bytes, n_bad_lines) of a journal; stops at the first bad line."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return [], 0, 0
    except OSError:
        raise CheckpointError(f"checkpoint journal {path} is unreadable; rerun with "
                              "resume=False (--no-resume) to start over") from None
    entries, pos = [], 0
    while pos < len(data):
        end = data.find(b"\n", pos)
        if end < 0:  # torn last line: no newline yet
            break
        entry = _decode(data[pos:end])
        if entry is None:
            break
        entries.append(entry)
        pos = end + 1
    rest = data[pos:]
    return entries, pos, (rest.count(b"\n") + (0 if rest.endswith(b"\n") or not rest else 1))


def _apply(state: dict, entry: dict) -> None:
    chunks, hashes, stations = state["chunks"], state["hashes"], state["stations"]
    if entry["op"] == "add":
        name = entry["name"]
        if name in chunks:  # replaced: forget the old items first
            for sid in chunks[name]:
                stations.pop(sid, None)
        ids = list(entry["ids"])
        chunks[name] = ids
        hashes[name] = entry["sha256"]
        keys = entry.get("keys")
        for sid, k in zip(ids, keys if keys is not None else [None] * len(ids)):
            stations[sid] = k
    else:
        for name in entry["names"]:
            for sid in chunks.pop(name, []):
                stations.pop(sid, None)
            hashes.pop(name, None)


def _load(work: Path):
    """(state, journal entries, good journal bytes, bad lines) of the checkpoint in ``work``."""
    man_path = work / MANIFEST
    try:
        state = json.loads(man_path.read_text())
        if not isinstance(state, dict):
            raise ValueError("not an object")
    except (OSError, ValueError):
        raise CheckpointError(f"checkpoint {man_path} is unreadable; rerun with "
                              "resume=False (--no-resume) to start over") from None
    for k in ("chunks", "hashes", "stations"):
        state.setdefault(k, {})
    gen = int(state.setdefault("generation", 0))
    entries, good, bad = _read_journal(work / JOURNAL.format(gen))
    for e in entries:
        _apply(state, e)
    return state, entries, good, bad


def read_state(work) -> dict:
    """The replayed checkpoint state in ``work`` (manifest + journal), read only.

    A dict like the manifest: ``run_key``, ``chunks``, ``hashes``, ``stations``
    and the stored metadata.  Raises :class:`CheckpointError` when the
    manifest is missing or unreadable.
    """
    return _load(Path(work))[0]


class Checkpoint:
    """The manifest, journal and part files of one batch (see the module docstring).

    Build it with :meth:`open`.  Not safe for two runs at once.

    Parameters
    ----------
    work : Path
        The work folder.
    manifest : dict
        The state as loaded or created.
    writer : callable, optional
        ``writer(path, obj)`` replacing :func:`write_json_atomic` for the base
        manifest (tests inject crashes here).
    appender : callable, optional
        ``appender(path, line_bytes)`` replacing :func:`append_line` for the
        journal (tests inject crashes here).
    prefix, suffix : str
        Part file name around the partition name.
    """

    def __init__(self, work, manifest: dict, *, writer=None, appender=None,
                 prefix: str = "chunk_", suffix: str = ".npz"):
        self.work = Path(work)
        self.manifest = manifest
        self._writer = writer or write_json_atomic
        self._appender = appender or append_line
        self.prefix = prefix
        self.suffix = suffix
        manifest.setdefault("hashes", {})
        manifest.setdefault("chunks", {})
        manifest.setdefault("stations", {})
        manifest.setdefault("generation", 0)
        self.n_journal = 0  # lines in the current journal

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def open(cls, work, *, key: str, meta: dict | None = None, resume: bool = True,
             overwrite: bool = False, version: int = 2, what: str = "input", writer=None,
             appender=None, prefix: str = "chunk_", suffix: str = ".npz") -> "Checkpoint":
        """Load the checkpoint in ``work`` or start a fresh one.

        A resumed checkpoint is compacted (journal folded into the manifest)
        and a torn journal tail is dropped.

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
        writer, appender : callable, optional
            See the class.

        Raises
        ------
        CheckpointError
            Unreadable manifest, or a checkpoint made with another key while
            ``resume`` and not ``overwrite``.
        """
        work = Path(work)
        meta = dict(meta or {})
        manifest = None
        bad = 0
        if work.exists() and (work / MANIFEST).is_file() and resume:
            manifest, _, _, bad = _load(work)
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
                        "version": version, "generation": 0}
        ck = cls(work, manifest, writer=writer, appender=appender, prefix=prefix, suffix=suffix)
        if fresh:
            ck.save()
        else:
            if bad:
                logger.warning("checkpoint journal in %s: %d torn or damaged line(s) ignored; "
                               "their partitions will be recomputed", work, bad)
            ck.compact()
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

    @property
    def journal_path(self) -> Path:
        """The journal of the current generation."""
        return self.work / JOURNAL.format(int(self.manifest["generation"]))

    def state(self) -> dict:
        """A copy of the current state (as :func:`read_state` would replay it)."""
        return copy.deepcopy(self.manifest)

    def part_path(self, name: str) -> Path:
        """Path of the part file of partition ``name``."""
        return self.work / f"{self.prefix}{name}{self.suffix}"

    def next_index(self) -> int:
        """One past the highest recorded numeric partition name (0 when none)."""
        return 1 + max((int(k) for k in self.chunks if str(k).isdigit()), default=-1)

    def save(self) -> None:
        """Atomically replace the base manifest on disk (the journal is left alone)."""
        self._writer(self.manifest_path, self.manifest)

    def compact(self) -> None:
        """Fold the journal into a new base manifest and start an empty journal.

        Crash-safe: the new base (next generation) is renamed into place first;
        the old journal, no longer referenced, is deleted after.
        """
        old = self.journal_path
        self.manifest["generation"] = int(self.manifest["generation"]) + 1
        self.save()
        self.n_journal = 0
        for p in self.work.glob(JOURNAL.format("*")):
            if p != self.journal_path:
                with contextlib.suppress(OSError):
                    p.unlink()
        with contextlib.suppress(OSError):
            old.unlink()

    def _append(self, entry: dict) -> None:
        self._appender(self.journal_path, _encode(entry))
        self.n_journal += 1

    # -- updates --------------------------------------------------------------------------
    def record(self, name: str, ids, sha256: str, keys=None) -> None:
        """Mark partition ``name`` finished (its part file already written): one journal line.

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
        keys = None if keys is None else list(keys)
        if keys is not None and len(keys) != len(ids):
            raise ValueError(f"{len(keys)} keys for {len(ids)} ids")
        entry = {"op": "add", "name": str(name), "ids": ids, "sha256": sha256, "keys": keys}
        # round-trip through JSON first, so memory holds exactly what a replay gives
        entry = json.loads(json.dumps(entry, default=str))
        self._append(entry)
        _apply(self.manifest, entry)

    def drop(self, names) -> None:
        """Forget partitions (their items become unfinished): one journal line."""
        names = [str(n) for n in names if n in self.chunks]
        if not names:
            return
        self._append({"op": "drop", "names": names})
        _apply(self.manifest, {"op": "drop", "names": names})
        for n in names:
            with contextlib.suppress(OSError):
                self.part_path(n).unlink()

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
