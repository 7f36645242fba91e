"""Lazy public names of a package (scikit-image's ``lazy_loader`` pattern, in a few lines).

A package lists its public names and the submodule that defines each; nothing is imported
until a name is first used, so ``import gisvis.<package>`` stays cheap and has no side
effects.
"""

from __future__ import annotations

from importlib import import_module


def attach(package: str, names: dict[str, str], submodules=()):
    """Return ``(__getattr__, __dir__, __all__)`` for a package with lazy public names.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    names : dict of str to str
        Public name -> the submodule (relative to `package`) that defines it.
    submodules : iterable of str, optional
        Submodules that may be reached as attributes (``gisvis.gnss.orbits``).

    Returns
    -------
    tuple
        The module-level ``__getattr__`` and ``__dir__`` functions and the ``__all__`` list.
    """
    subs = set(submodules)
    all_ = sorted(names)

    def __getattr__(name):
        if name in names:
            return getattr(import_module(f"{package}.{names[name]}"), name)
        if name in subs:
            return import_module(f"{package}.{name}")
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__():
        return sorted(set(all_) | subs)

    return __getattr__, __dir__, all_
