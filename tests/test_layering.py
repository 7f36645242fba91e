"""Layering rules read from the source with ``ast``, beside the import-linter contracts.

``lint-imports`` (contracts in ``pyproject.toml``) enforces the layer order of
``ARCHITECTURE.md``, that private *modules* stay in their package and that no two sibling
modules or packages import each other both ways.  Here, from the source itself:

* **No private name crosses a package.**  ``from gisvis.viz._figure import save_figure`` and
  ``from gisvis.method.classify import _sorted`` are both private imports; they are fine
  inside ``gisvis.viz`` (resp. ``gisvis.method``) and a failure from anywhere else.  A private
  thing belongs to the top-level package of gisvis that holds it (``gisvis.gnss`` for
  ``gisvis.gnss.readers._text``); the private modules of the root (``gisvis._validate``,
  ``gisvis._lazy``) belong to the whole package.  Attribute access through an imported
  module (``sweep._fill``) counts too, and so do the notebooks and the benchmarks, which
  use public names only (two benchmarks time a private kernel on purpose, listed here).
* **No import cycle between modules**, counting the imports inside functions.  The
  ``acyclic_siblings`` contract forbids these too, but reports packages; this test names
  the modules and the imports that close each cycle.

* **The lazy names are true**: every name in a package's ``__all__`` resolves, and
  ``import gisvis`` loads no submodule.

Each test lists every offender, so one run shows the whole work.
"""

from __future__ import annotations

import ast
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "gisvis"
NOTEBOOKS = ROOT / "notebooks"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


MODULES = _modules()


def _is_private(part: str) -> bool:
    return part.startswith("_") and not (part.startswith("__") and part.endswith("__"))


def _owner(module: str) -> str:
    """The top-level package of gisvis a module belongs to (``gisvis.gnss``), or ``gisvis``."""
    parts = module.split(".")
    return ".".join(parts[:2]) if len(parts) > 1 else parts[0]


def _private_owner(target: str) -> str | None:
    """The package a private dotted name belongs to, or None when it is public.

    ``gisvis.viz._figure.save_figure`` -> ``gisvis.viz``; ``gisvis._validate`` -> ``gisvis``.
    """
    parts = target.split(".")
    for i, part in enumerate(parts):
        if _is_private(part):
            return _owner(".".join(parts[:i])) if i > 1 else parts[0]
    return None


def _resolve(importer: str, is_package: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = importer.split(".")
    base = base if is_package else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str, tree: ast.AST, is_package: bool):
    """Yield ``(lineno, dotted target, bound name or None)`` for every gisvis import in a tree.

    The target is the full dotted name (a module, or a module plus the name taken from it);
    the bound name is the local name when the import binds a gisvis module (for the
    attribute check).
    """
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "gisvis":
                    # `import a.b` binds `a`; `import a.b as c` binds the module a.b.
                    bound = alias.asname or alias.name.split(".")[0]
                    yield node.lineno, alias.name, (bound, alias.name if alias.asname
                                                    else alias.name.split(".")[0])
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(module, is_package, node)
            if base.split(".")[0] != "gisvis":
                continue
            for alias in node.names:
                target = f"{base}.{alias.name}"
                bound = (alias.asname or alias.name, target) if target in MODULES else None
                yield node.lineno, target, bound


def _parse(path: Path) -> ast.AST:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def _private_crossings(importer: str, tree: ast.AST, is_package: bool, where: str):
    owner = _owner(importer)
    bound_modules = {}
    for lineno, target, bound in _imports(importer, tree, is_package):
        priv = _private_owner(target)
        if priv is not None and not (owner == priv or owner.startswith(priv + ".")):
            yield f"{where}:{lineno} imports {target} (private to {priv})"
        if bound is not None:
            bound_modules[bound[0]] = bound[1]
    # `from gisvis.horizon import sweep` then `sweep._fill(...)`
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id in bound_modules and _is_private(node.attr)):
            target = f"{bound_modules[node.value.id]}.{node.attr}"
            priv = _private_owner(target)
            if priv is not None and not (owner == priv or owner.startswith(priv + ".")):
                yield f"{where}:{node.lineno} uses {target} (private to {priv})"


def test_private_check_on_known_cases():
    src = """
from gisvis.viz.figure import save_figure          # public: fine
from gisvis._validate import finite                 # root-private: every gisvis module
from gisvis.viz._figure import new_figure           # private module of viz
from gisvis.method.classify import _sorted          # private name of method
from gisvis.horizon import sweep
def f():
    from gisvis.gnss import _kernels as K           # inside a function: still counted
    return sweep._fill, sweep.compute_horizon
"""
    found = list(_private_crossings("gisvis.report", ast.parse(src), False, "x"))
    assert found == ["x:4 imports gisvis.viz._figure.new_figure (private to gisvis.viz)",
                     "x:5 imports gisvis.method.classify._sorted (private to gisvis.method)",
                     "x:8 imports gisvis.gnss._kernels (private to gisvis.gnss)",
                     "x:9 uses gisvis.horizon.sweep._fill (private to gisvis.horizon)"]
    # the same imports from inside their own packages are fine
    assert not list(_private_crossings("gisvis.viz.mapfig", ast.parse(
        "from gisvis.viz._figure import new_figure"), False, "x"))
    assert not list(_private_crossings("gisvis.method.uncertainty", ast.parse(
        "from gisvis.method.classify import _sorted"), False, "x"))
    assert not list(_private_crossings("gisvis.gnss.observables", ast.parse(
        "from gisvis.gnss.readers._text import read_bytes"), False, "x"))


def test_no_private_name_crosses_a_package():
    offenders = []
    for module, path in MODULES.items():
        offenders += _private_crossings(module, _parse(path), path.name == "__init__.py",
                                        str(path.relative_to(ROOT)))
    offenders = sorted(set(offenders))
    assert not offenders, "private imports across packages:\n" + "\n".join(offenders)


def test_notebooks_use_public_names_only():
    offenders = []
    for nb_path in sorted(NOTEBOOKS.glob("*.ipynb")):
        cells = json.loads(nb_path.read_text(encoding="utf-8"))["cells"]
        for i, cell in enumerate(cells):
            if cell["cell_type"] != "code":
                continue
            source = "".join(cell["source"])
            # IPython magics and shell escapes are not Python
            source = "\n".join("" if ln.lstrip().startswith(("%", "!")) else ln
                               for ln in source.splitlines())
            offenders += _private_crossings("notebook", ast.parse(source), False,
                                            f"{nb_path.name} cell {i}")
    offenders = sorted(set(offenders))
    assert not offenders, "private names in notebooks:\n" + "\n".join(offenders)


#: Benchmarks that time a private kernel or compare with the private brute-force reference
#: on purpose (README, "Pipeline and modules"); every other private name is an offender.
KERNEL_BENCHMARKS = {
    "bench_wls.py": {"gisvis.gnss._wls_kernels"},
    "bench_horizon.py": {"gisvis.horizon._reference"},
}


def test_benchmarks_use_public_names_only():
    offenders = []
    for path in sorted((ROOT / "benchmarks").glob("*.py")):
        allowed = KERNEL_BENCHMARKS.get(path.name, set())
        tree = _parse(path)
        for line in _private_crossings("benchmark", tree, False, f"benchmarks/{path.name}"):
            target = line.split(" ")[2]
            if target not in allowed:
                offenders.append(line)
    offenders = sorted(set(offenders))
    assert not offenders, "private names in benchmarks:\n" + "\n".join(offenders)


def import_graph() -> dict[str, set[str]]:
    """Module -> the gisvis modules it imports (module level and inside functions)."""
    graph = {}
    for module, path in MODULES.items():
        edges = set()
        for _, target, _ in _imports(module, _parse(path), path.name == "__init__.py"):
            # `from pkg import name`: the module `pkg.name` if there is one, else `pkg`
            while target not in MODULES and "." in target:
                target = target.rsplit(".", 1)[0]
            if target in MODULES and target != module:
                edges.add(target)
        graph[module] = edges
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components with more than one module, each sorted."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    parent = work[-1][0]
                    low[parent] = min(low[parent], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        out.append(sorted(component))
    return out


def test_strongly_connected_finds_a_known_cycle():
    # a -> b -> c -> a is one component; d hangs off it; e -> e alone is no cycle here
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": set()}
    assert strongly_connected(graph) == [["a", "b", "c"]]
    assert strongly_connected({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_between_modules():
    graph = import_graph()
    cycles = strongly_connected(graph)
    lines = []
    for component in cycles:
        members = set(component)
        edges = [f"    {m} -> {t}" for m in component for t in sorted(graph[m] & members)]
        lines.append(" <-> ".join(component) + "\n" + "\n".join(edges))
    assert not cycles, "import cycles:\n" + "\n".join(lines)


def _packages():
    return sorted(m for m, p in MODULES.items() if p.name == "__init__.py")


def test_every_public_name_of_a_package_resolves():
    # The package __init__s load their names lazily (gisvis._lazy.attach): a name whose
    # module moved or lost it would only fail when a user reaches for it.
    import importlib

    missing = []
    for package in _packages():
        mod = importlib.import_module(package)
        for name in getattr(mod, "__all__", ()):
            try:
                getattr(mod, name)
            except (AttributeError, ImportError) as exc:
                missing.append(f"{package}.{name}: {exc}")
    assert not missing, "public names that do not resolve:\n" + "\n".join(missing)


def test_import_gisvis_imports_no_subpackage():
    # `import gisvis` stays cheap: a fresh interpreter has no gisvis submodule loaded
    import subprocess
    import sys

    code = ("import sys, gisvis; "
            "print(sorted(m for m in sys.modules if m.startswith('gisvis.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout.strip()
    assert out == "[]"


def test_test_file_basenames_are_unique():
    """pytest imports test modules by basename (no packages under tests/): two
    ``test_x.py`` in different folders would stop the whole collection."""
    from collections import Counter

    root = Path(__file__).resolve().parent
    names = Counter(p.name for p in root.rglob("test_*.py"))
    assert not [n for n, c in names.items() if c > 1]
