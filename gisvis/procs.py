"""Forked worker processes that stream results back: the one process pool of gisvis's engines.

Layer 1 (core).  :func:`fork_map` runs ``fn(item, *args)`` for every item in ``n``
child processes and yields ``(index, result)`` as each finishes:

* children get every ``n``-th item (item ``i`` goes to child ``i % n``) and send one
  result at a time through a pipe, so finished results never pile up (the pipe gives
  back-pressure) and nothing but the results is pickled: with ``"fork"`` the children
  share the parent's memory (points, engines, shared output buffers) without copying;
* an exception in a child is re-raised in the parent; a child that dies without a word
  (killed, out of memory) is a ``RuntimeError`` naming ``what``;
* on any exit every child is stopped and joined.

Callers choose the start method: ``"fork"`` shares memory (the single-threaded kernels
only: OpenMP is not fork-safe), ``"spawn"`` for children that open files whose readers
keep thread pools (the LAZ decompressor's does not survive a fork).
"""

from __future__ import annotations

__all__ = ["fork_map"]


def fork_map(fn, items, n: int, *, args=(), start_method: str = "fork", what: str = "worker"):
    """Yield ``(index, fn(items[index], *args))`` for every item, computed in ``n`` processes.

    Parameters
    ----------
    fn : callable
        Module-level function (``"spawn"`` pickles it), ``fn(item, *args)``.
    items : sequence
        The work; ``items[i]`` goes to child ``i % n``.
    n : int
        Child processes (at most ``len(items)`` are started).
    args : tuple
        Extra arguments of ``fn``, the same for every item.
    start_method : {"fork", "spawn"}
    what : str
        Names the children in the error of one that died.

    Yields
    ------
    (int, object)
        The item's index and its result, in the order they finish.

    Raises
    ------
    RuntimeError
        A child died without sending its results.
    Exception
        What ``fn`` raised in a child.
    """
    import multiprocessing as mp
    from multiprocessing.connection import wait

    items = list(items)
    ctx = mp.get_context(start_method)
    procs = {}
    try:
        for i in range(min(int(n), len(items))):
            rd, wr = ctx.Pipe(duplex=False)
            p = ctx.Process(target=_child, args=(fn, items, range(i, len(items), int(n)), args,
                                                 wr), daemon=True)
            p.start()
            wr.close()
            procs[rd] = p
        pending = set(procs)
        while pending:
            for rd in wait(list(pending)):
                try:
                    status, k, payload = rd.recv()
                except EOFError:
                    raise RuntimeError(f"a {what} process died") from None
                if status == "item":
                    yield k, payload
                elif status == "done":
                    pending.discard(rd)
                else:
                    raise payload
    finally:
        for rd, p in procs.items():
            rd.close()
            if p.is_alive():
                p.terminate()
            p.join()


def _child(fn, items, indices, args, conn):
    try:
        for k in indices:
            conn.send(("item", k, fn(items[k], *args)))
        conn.send(("done", -1, None))
    except BaseException as exc:  # re-raised in the parent
        conn.send(("error", -1, exc))
    finally:
        conn.close()
