"""Where partitions run (layer 9): one ``executor=`` argument for every batch.

Every many-item job of :mod:`gisvis.batch` takes the same ``executor=``,
parsed here once (:func:`check_executor`, :func:`get_executor`):

* ``None`` (default): partitions run one after another in the calling
  process; numba kernels use all its threads.
* ``"processes:N"``: a :class:`distributed.LocalCluster` of ``N`` worker
  *processes* with one thread each is started for the call and closed after.
* a :class:`distributed.Client`: its cluster (the client is not closed).
* ``"tcp://host:port"``: connect to a running dask scheduler
  (``dask scheduler`` + ``dask worker ... --nthreads 1``); the workers must
  see the same file paths (shared file system) and have gisvis installed.

All give identical results (each partition is computed by the same function
on the same inputs; only the place differs).  On dask, every task sets
``numba.set_num_threads(1)`` (and a LocalCluster starts its workers with
``NUMBA_NUM_THREADS=1``), so ``N`` workers use ``N`` cores and do not
oversubscribe.

Plugging a batch in
-------------------
:func:`map_partitions` is the generic layer: give it a function, a list of
:class:`~gisvis.batch.partition.Partition` and optionally a
:class:`~gisvis.batch.checkpoint.Checkpoint`.  With a checkpoint the function
must return ``(part_bytes, meta)``: the bytes are written as the partition's
part file *on the worker* (atomically, hashed) and only the hash and ``meta``
travel back; the client records the partition (one fsync'd journal line) as
soon as it arrives.  Partitions already recorded (and verified) are skipped.
:func:`gisvis.batch.horizons.horizon_batch` and
:func:`gisvis.batch.sessions.run_session_batch` are built this way; a new
batch writes a function ``f(partition, *args) -> (bytes, meta)`` and
assembles its output from :meth:`Checkpoint.read_part`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import resource
import sys
import time
from dataclasses import dataclass, field

from gisvis.errors import ParameterError

__all__ = ["InProcessExecutor", "DaskExecutor", "check_executor", "get_executor",
           "map_partitions", "RunSummary", "peak_rss_mb", "reset_peak_rss"]

logger = logging.getLogger(__name__)


def reset_peak_rss() -> bool:
    """Reset this process's resident-memory high-water mark (Linux >= 4.0); False if not possible."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def peak_rss_mb() -> float:
    """Peak resident memory, MiB: since the last :func:`reset_peak_rss` where Linux
    allows it (``VmHWM``), else since the process started (``getrusage``)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


@dataclass
class RunSummary:
    """What a partitioned run did (logged at INFO at the end of a batch).

    :func:`~gisvis.batch.horizons.horizon_batch` and
    :func:`~gisvis.batch.dem_streamed.build_dem_streamed` return one; it is
    path-like (``os.fspath(summary)`` is its ``output``), so
    ``read_skymasks(horizon_batch(...))`` reads the result directly.
    """

    output: object = None
    n_items: int = 0
    n_partitions: int = 0
    n_computed: int = 0
    resumed_partitions: int = 0
    resumed_items: int = 0
    recomputed_partitions: int = 0
    seconds: float = 0.0
    compute_seconds: float = 0.0
    executor: str = "in-process"
    n_workers: int = 1
    dashboard_link: str | None = None
    max_window_cells: int = 0
    worker_peak_rss_mb: dict = field(default_factory=dict)

    def __fspath__(self) -> str:
        return str(self.output)

    @property
    def items_per_s(self) -> float:
        """Computed items per second of compute phase."""
        return self.n_computed / self.compute_seconds if self.compute_seconds > 0 else 0.0

    def ran_on(self, ex) -> None:
        """Record where the run happens: the executor's label, worker count and dashboard."""
        self.executor, self.n_workers = ex.label, ex.n_workers
        self.dashboard_link = ex.dashboard_link

    def line(self, unit: str = "stations") -> str:
        """One human-readable line."""
        mem = (f", worker peak RSS {max(self.worker_peak_rss_mb.values()):.0f} MiB"
               if self.worker_peak_rss_mb else "")
        return (f"{self.n_items} {unit} in {self.n_partitions} partitions "
                f"({self.resumed_partitions} resumed, {self.recomputed_partitions} recomputed) "
                f"on {self.executor} x{self.n_workers}: {self.seconds:.1f} s, "
                f"{self.items_per_s:.1f} {unit}/s{mem}")


# -- task wrapper (runs on the worker) --------------------------------------------------------
def _run_task(func, part, path, single_thread, *args):
    """Run ``func(part, *args)`` on a worker; write its part file when ``path`` is set."""
    t0 = time.perf_counter()
    if single_thread:  # a dask worker: the reported peak is this task's, not an earlier one's
        reset_peak_rss()
        import numba
        numba.set_num_threads(1)
    result = func(part, *args)
    if path is None:
        return result
    from gisvis.batch.checkpoint import write_part
    data, meta = result
    sha = write_part(path, data)
    meta = dict(meta or {})
    meta.setdefault("seconds", time.perf_counter() - t0)
    meta["pid"] = os.getpid()
    meta["peak_rss_mb"] = peak_rss_mb()
    meta["nbytes"] = len(data)
    return sha, meta


class InProcessExecutor:
    """Run tasks one after another in this process."""

    kind = label = "in-process"
    client = None
    dashboard_link = None
    n_workers = 1

    def scatter(self, obj):
        return obj

    def map_unordered(self, fn, items, *args):
        """Yield ``(item, fn(item, *args))`` lazily, in order."""
        for it in items:
            yield it, fn(it, *args)


class DaskExecutor:
    """Run tasks on a dask.distributed cluster through ``client``."""

    kind = "dask"

    def __init__(self, client, label: str = "dask"):
        self.client = client
        self.label = label

    @property
    def dashboard_link(self):
        try:
            return self.client.dashboard_link
        except Exception:  # no dashboard (bokeh missing or disabled)
            return None

    @property
    def n_workers(self) -> int:
        return len(self.client.scheduler_info().get("workers", {})) or 1

    def scatter(self, obj):
        return self.client.scatter(obj, broadcast=True)

    def map_unordered(self, fn, items, *args):
        """Submit every item; yield ``(item, fn(item, *args))`` as they finish.

        The results are small (with a checkpoint, a part's hash and meta: the
        bytes stay on the worker), so all items are queued at once.  A task
        whose worker dies is rescheduled by dask; a task raising an exception
        cancels the rest and re-raises here.
        """
        from distributed import as_completed

        token = os.urandom(4).hex()
        name = getattr(fn, "__name__", "task")
        futs = {}
        for i, it in enumerate(items):
            f = self.client.submit(fn, it, *args, key=f"gisvis-{name}-{token}-{i}", pure=False)
            futs[f.key] = (f, it)
        if not futs:
            return
        try:
            for f in as_completed([f for f, _ in futs.values()]):
                res = f.result()
                _, it = futs.pop(f.key)
                yield it, res
                f.release()
        finally:
            pending = [f for f, _ in futs.values() if not f.done()]
            if pending:
                self.client.cancel(pending)


_SCHEMES = ("tcp", "tls", "ucx", "ws", "wss", "inproc")  # dask.distributed's comm protocols
_FORMS = ("None (in process), 'processes:N' (N >= 1 local worker processes), a "
          "dask.distributed.Client, or a scheduler address 'tcp://HOST:PORT'")


def _is_client(obj) -> bool:
    # no import of distributed here: if it was never imported, obj cannot be a Client
    distributed = sys.modules.get("distributed")
    return distributed is not None and isinstance(obj, distributed.Client)


def check_executor(executor) -> tuple[str, object]:
    """Parse an ``executor=`` argument without starting anything.

    Every batch function calls this before any work, so a bad value fails
    first, with one message listing the accepted forms.

    Parameters
    ----------
    executor : None, str, distributed.Client, InProcessExecutor or DaskExecutor
        ``None``: in process.  ``"processes:N"``: a local pool of ``N``
        single-threaded worker processes (a :class:`distributed.LocalCluster`
        started for the call).  A :class:`distributed.Client`: its cluster
        (left open).  ``"tcp://HOST:PORT"`` (or another dask protocol:
        ``tls://``, ``ucx://``, ``ws://``, ``wss://``, ``inproc://``): a running
        dask scheduler.  An executor yielded by :func:`get_executor` is used
        as it is.

    Returns
    -------
    (kind, value) : (str, object)
        ``("in-process", None)``, ``("processes", N)``, ``("client", Client)``,
        ``("address", str)`` or ``("executor", executor)``.

    Raises
    ------
    ParameterError
        Anything else (``workers=``-style integers, ``"processes:0"``, a bare
        ``"host:port"``...).
    """
    if executor is None:
        return "in-process", None
    if isinstance(executor, (InProcessExecutor, DaskExecutor)):
        return "executor", executor
    if _is_client(executor):
        return "client", executor
    if isinstance(executor, str):
        text = executor.strip()
        head, sep, rest = text.partition(":")
        if head.lower() == "processes" and sep:
            if rest.strip().isdigit() and int(rest) >= 1:
                return "processes", int(rest)
            raise ParameterError(f"executor {executor!r}: the number of processes must be a "
                                 "positive integer, e.g. 'processes:4'")
        if head.lower() in _SCHEMES and rest.startswith("//") and len(rest) > 2:
            return "address", text
    raise ParameterError(f"executor must be {_FORMS}; got {executor!r}")


def _import_distributed():
    try:
        import distributed
    except ImportError:  # pragma: no cover - dask is a dependency
        raise ParameterError("a dask executor needs dask.distributed: "
                             "pip install 'dask[distributed]'") from None
    return distributed


def _logged(ex: DaskExecutor) -> DaskExecutor:
    """``ex``, its dashboard link logged at INFO when it has one."""
    link = ex.dashboard_link
    if link:
        logger.info("dask dashboard: %s", link)
    return ex


@contextlib.contextmanager
def get_executor(executor=None, *, memory_limit="auto"):
    """The executor for an ``executor=`` argument (see :func:`check_executor`).

    Parameters
    ----------
    executor : None, str, distributed.Client or executor
        The forms of :func:`check_executor`.
    memory_limit : str or int
        Per-worker memory limit of a ``"processes:N"`` LocalCluster (dask's
        ``memory_limit``).

    Yields
    ------
    InProcessExecutor or DaskExecutor
        A LocalCluster of ``"processes:N"`` runs one thread and
        ``NUMBA_NUM_THREADS=1`` per worker process; it, and a client
        connected to a scheduler address, are closed on exit (a remote
        cluster itself is left running).  A given Client or executor is not
        closed.  The dashboard link is logged at INFO.

    Raises
    ------
    ParameterError
        A bad ``executor`` (:func:`check_executor`), or an unreachable scheduler.
    """
    kind, value = check_executor(executor)
    if kind == "in-process":
        yield InProcessExecutor()
        return
    if kind == "executor":
        yield value
        return
    if kind == "client":
        yield DaskExecutor(value, "dask client")
        return
    distributed = _import_distributed()
    if kind == "address":
        try:
            client = distributed.Client(value, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise ParameterError(f"cannot connect to dask scheduler {value}: {exc}") from None
        with client:
            yield _logged(DaskExecutor(client, value))
        return
    env = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "OPENBLAS_NUM_THREADS": "1"}
    with contextlib.ExitStack() as stack:
        cluster = stack.enter_context(distributed.LocalCluster(
            n_workers=value, threads_per_worker=1, processes=True, memory_limit=memory_limit,
            dashboard_address=":0", env=env, silence_logs=logging.ERROR))
        client = stack.enter_context(distributed.Client(cluster))
        yield _logged(DaskExecutor(client, "LocalCluster"))


def map_partitions(func, partitions, *, args=(), executor=None, checkpoint=None,
                   keys=None, progress: bool = False, desc: str = "partitions"):
    """Run ``func(partition, *args)`` over partitions, optionally checkpointed.

    Parameters
    ----------
    func : callable
        A module-level function (it is pickled to the workers).  With a
        checkpoint it must return ``(part_bytes, meta_dict)``.
    partitions : sequence of Partition
        Work units (``.name`` and ``.ids`` / ``.data`` as the function needs).
    args : tuple
        Extra arguments; dask futures (e.g. from ``executor.scatter``) are
        resolved on the worker.
    executor : optional
        Where to run: any form of :func:`check_executor` (default in process);
        an executor from an enclosing :func:`get_executor` is reused.
    checkpoint : Checkpoint, optional
        Skip partitions it records; write each result's bytes as a part file
        and record the partition (with ``ids(partition)`` items) on arrival.
    keys : callable, optional
        ``keys(partition) -> (ids, item_keys)`` for the checkpoint record;
        default ``(partition.ids, None)``.
    progress : bool
        tqdm bar over partitions.
    desc : str
        Bar label.

    Yields
    ------
    (Partition, result)
        ``result`` is ``func``'s return value, or with a checkpoint the
        ``meta`` dict (plus ``pid``, ``peak_rss_mb``, ``seconds``,
        ``nbytes``), in completion order.
    """
    from tqdm.auto import tqdm

    with get_executor(executor) as ex:
        todo = [p for p in partitions
                if checkpoint is None or p.name not in checkpoint.chunks]
        single = ex.kind == "dask"

        def path_of(p):
            return None if checkpoint is None else str(checkpoint.part_path(p.name))

        # (partition, path) pairs travel as one item so the wrapper stays generic
        items = [(p, path_of(p)) for p in todo]
        with tqdm(total=len(partitions), initial=len(partitions) - len(todo), desc=desc,
                  unit="part", disable=not progress) as bar:
            for (p, _), res in ex.map_unordered(_run_item, items, func, single, *args):
                if checkpoint is not None:
                    sha, meta = res
                    ids, item_keys = keys(p) if keys else (getattr(p, "ids", None), None)
                    checkpoint.record(p.name, ids or [], sha, item_keys)
                    res = meta
                bar.update(1)
                yield p, res


def _run_item(item, func, single_thread, *args):
    part, path = item
    return _run_task(func, part, path, single_thread, *args)
