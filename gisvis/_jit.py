"""The one place that configures numba: where compiled kernels are cached, how one is declared.

Layer 1 (core).  Every ``_kernels.py`` module declares its kernels with :func:`jit` instead
of ``numba.njit(cache=True)``, so that

- the on-disk cache of compiled kernels goes to a per-user folder, :func:`cache_dir`
  (``$NUMBA_CACHE_DIR`` when set, else ``$XDG_CACHE_HOME/gisvis/numba`` or
  ``~/.cache/gisvis/numba``), never into the source tree or site-packages, which is where
  numba's own ``cache=True`` writes (the ``__pycache__`` folder beside the module);
- a kernel compiles lazily, at its first call, for the argument types of that call, and is
  loaded from the cache in later processes: a command compiles only the kernels it runs;
- a kernel called both on a few hundred values (one station, one session) and on millions
  (a candidate grid) can be a serial/parallel twin (``serial_below``): each variant is
  compiled only when a call needs it, so a small command never pays for the parallel
  compile (two to three times the serial one's CPU time, measured) nor starts a thread
  pool;
- the CLI can say once that a run is compiling (:func:`compile_notice`): a first run takes
  seconds, a warm one loads the kernels in a fraction of a second, and a silent
  wait looks like a hang.

Why not ``numba.config.CACHE_DIR``: that setting is global, so importing gisvis would move
the cache of every other numba function of the process (a notebook's own
``@njit(cache=True)``).  Each gisvis dispatcher gets its own cache object instead, numba's
``FunctionCache`` with a locator that points at :func:`cache_dir`; nothing else of numba
changes.  The folder is resolved when a kernel module is imported (set ``NUMBA_CACHE_DIR``
before that).  Inside it numba keeps one sub-folder per source folder
(``<package>_<sha1 of its path>``), so two checkouts or installs never share entries, and an
entry is keyed by the source file's hash, so an edited kernel recompiles.

Importing this module imports nothing of numba; numba is imported by the first :func:`jit`.
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
import types
import warnings
from pathlib import Path

__all__ = ["cache_dir", "compile_notice", "jit"]


def _user_cache_root() -> Path:
    """The per-user cache root of the platform (platformdirs' ``user_cache_dir`` rule)."""
    home = Path.home()
    if sys.platform == "win32":
        return Path(os.environ.get("LOCALAPPDATA") or home / "AppData" / "Local")
    if sys.platform == "darwin":
        return home / "Library" / "Caches"
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    return Path(xdg) if os.path.isabs(xdg) else home / ".cache"  # XDG: relative is invalid


def cache_dir() -> Path:
    """The folder that holds gisvis' compiled numba kernels.

    ``$NUMBA_CACHE_DIR`` when set (numba's own variable; also ``numba.config.CACHE_DIR``
    when numba is imported and it is set there), else ``gisvis/numba`` in the user's cache
    folder: ``$XDG_CACHE_HOME`` or ``~/.cache`` on Linux, ``~/Library/Caches`` on macOS,
    ``%LOCALAPPDATA%`` on Windows.  Deleting the folder is safe: the next run compiles again.

    Returns
    -------
    pathlib.Path
        The folder (it may not exist yet).
    """
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        return Path(env)
    numba = sys.modules.get("numba")
    configured = getattr(getattr(numba, "config", None), "CACHE_DIR", "") if numba else ""
    if configured:
        return Path(configured)
    return _user_cache_root() / "gisvis" / "numba"


_CACHE_CLASS = []  # the FunctionCache subclass, made once numba is imported


def _cache_class():
    """numba's ``FunctionCache`` with a locator for :func:`cache_dir` (built on first use)."""
    if _CACHE_CLASS:
        return _CACHE_CLASS[0]
    from numba.core import caching

    class _Locator(caching.UserProvidedCacheLocator):
        """``UserProvidedCacheLocator`` with :func:`cache_dir` for ``config.CACHE_DIR``."""

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = os.path.join(cache_dir(), self.get_suitable_cache_subpath(py_file))

        @classmethod
        def from_function(cls, py_func, py_file):
            # Skip UserProvidedCacheLocator's "is config.CACHE_DIR set" test: the source
            # file must exist and the folder be writable, else no locator (None).
            return super(caching.UserProvidedCacheLocator, cls).from_function(py_func, py_file)

    class _Impl(caching.CompileResultCacheImpl):
        _locator_classes = (_Locator,)  # no fallback into __pycache__ or numba's user folder

    class _Cache(caching.FunctionCache):
        _impl_class = _Impl

    _CACHE_CLASS.append(_Cache)
    return _Cache


def jit(func=None, *, parallel: bool = False, inline: str = "never", cache: bool = True,
        serial_below: tuple[int, int] | None = None):
    """Declare a numba ``nopython`` kernel: ``@jit``, ``@jit(parallel=True)``, ``@jit(inline="always")``.

    The kernel compiles at its first call for that call's argument types (nothing at
    import) and is cached on disk in :func:`cache_dir`.

    Parameters
    ----------
    func : callable, optional
        The Python function (when used as a bare ``@jit``).
    parallel : bool, default False
        numba's ``parallel`` (``prange`` loops run on threads).  Parallel kernels cost
        two to three times as long to compile as serial ones and start a thread pool, so a kernel
        is parallel only where a command calls it on large arrays.
    inline : {"never", "always"}, default "never"
        numba's IR-level inlining into jitted callers.
    cache : bool, default True
        Keep compiled code on disk.  Where :func:`cache_dir` cannot be created or written,
        a :class:`~gisvis.errors.GisvisWarning` says so and the kernel compiles in every
        process (it is never cached beside the source instead).
    serial_below : (int, int), optional
        With ``parallel=True``: ``(i, n)`` runs calls whose argument ``i`` has fewer than
        ``n`` rows (``len``) through a serial compile of the same function, the others
        through the parallel one; each is compiled at its first use.  A command on a
        5-minute session or one station then never compiles the parallel variant (two to
        three times the compile time of the serial one, and a thread pool to start), and a large
        grid still runs on every core.  Only for kernels called from Python whose ``prange``
        iterations are independent (the two give the same bits).

    Returns
    -------
    numba.core.registry.CPUDispatcher or callable
        The dispatcher (a :class:`_Twin` of two with ``serial_below``), or a decorator that
        makes one.
    """
    def decorate(f):
        if serial_below is not None:
            if not parallel:
                raise ValueError("serial_below needs parallel=True")
            return _Twin(f, serial_below, inline=inline, cache=cache)
        return _dispatcher(f, parallel=parallel, inline=inline, cache=cache)

    return decorate(func) if func is not None else decorate


def _dispatcher(f, *, parallel, inline, cache):
    """A lazy numba dispatcher of ``f`` with the cache of :func:`cache_dir`."""
    import numba

    disp = numba.njit(parallel=parallel, inline=inline)(f)  # lazy: no signature
    if cache:
        try:
            disp._cache = _cache_class()(disp.py_func)  # what enable_caching() sets
        except RuntimeError:  # no locator: the folder cannot be made or written
            from gisvis.errors import GisvisWarning
            warnings.warn(f"numba cache folder {cache_dir()} is not writable; numerical "
                          "kernels compile in every run (set NUMBA_CACHE_DIR to a "
                          "writable folder)", GisvisWarning, stacklevel=3)
    if _NOTICES:
        _ensure_listener()
    return disp


class _Twin:
    """A serial and a parallel compile of one kernel, chosen per call by an argument's length.

    Both dispatchers are made (and compiled) only when first needed.  The serial one is
    compiled from a copy of the function named ``<name>_serial``, so the two keep separate
    cache entries (numba names an entry after the function, not after its options).
    """

    def __init__(self, f, serial_below, *, inline, cache):
        self.py_func = f
        self._arg, self._n = serial_below
        self._opts = {"inline": inline, "cache": cache}
        self._serial = self._parallel = None
        functools.update_wrapper(self, f)

    def serial(self):
        """The serial dispatcher (made on first use)."""
        if self._serial is None:
            f = self.py_func
            g = types.FunctionType(f.__code__, f.__globals__, f.__name__ + "_serial",
                                   f.__defaults__, f.__closure__)
            g.__qualname__ = f.__qualname__ + "_serial"
            g.__module__ = f.__module__
            g.__doc__ = f.__doc__
            self._serial = _dispatcher(g, parallel=False, **self._opts)
        return self._serial

    def parallel(self):
        """The parallel dispatcher (made on first use)."""
        if self._parallel is None:
            self._parallel = _dispatcher(self.py_func, parallel=True, **self._opts)
        return self._parallel

    def __call__(self, *args):
        small = len(args[self._arg]) < self._n
        return (self.serial() if small else self.parallel())(*args)

    def __reduce__(self):
        # By reference, like a module-level function: a worker process imports the kernel
        # module and gets its own twin with the same cache (numba pickles a dispatcher by
        # value, and the copy would have no cache).
        return _module_attr, (self.py_func.__module__, self.py_func.__qualname__)


def _module_attr(module: str, qualname: str):
    """``module.qualname``, imported (the unpickler of :class:`_Twin`)."""
    import importlib

    return getattr(importlib.import_module(module), qualname)


# -- the "compiling" notice -----------------------------------------------------------------
# The active notices, innermost last: [callback, fired].  Module state because numba's
# compile events are process-wide; compile_notice() scopes it to a with-block.
_NOTICES: list = []
_LISTENER: list = []


def _message() -> str:
    return (f"compiling numerical kernels (first run only; a few seconds per command, "
            f"cached afterwards in {cache_dir()})")


def _ensure_listener():
    """Register, once per process, the numba listener that feeds :func:`compile_notice`."""
    if _LISTENER:
        return
    from numba.core import event

    class _FirstCompile(event.Listener):
        def on_start(self, ev):
            if not _NOTICES or _NOTICES[-1][1]:
                return
            disp = ev.data.get("dispatcher")
            mod = getattr(getattr(disp, "py_func", None), "__module__", "") or ""
            if mod.startswith("gisvis."):  # a cache miss of one of ours: a real compile
                _NOTICES[-1][1] = True
                _NOTICES[-1][0](_message())

        def on_end(self, ev):
            pass

    listener = _FirstCompile()
    event.register("numba:compile", listener)
    _LISTENER.append(listener)


@contextlib.contextmanager
def compile_notice(callback):
    """While the block runs, the first compile of a gisvis kernel calls ``callback(message)`` once.

    A kernel loaded from the cache is no compile; only a cache miss (a first run, a new
    argument type, an edited kernel) is.  The CLI passes a function that prints the message
    on stderr unless ``--quiet``.

    Parameters
    ----------
    callback : callable
        Called with one str, ``"compiling numerical kernels (... cached afterwards in DIR)"``.

    Yields
    ------
    None
    """
    entry = [callback, False]
    _NOTICES.append(entry)
    if "numba" in sys.modules:  # kernels may already be declared; else jit() registers it
        _ensure_listener()
    try:
        yield
    finally:
        _NOTICES.remove(entry)
