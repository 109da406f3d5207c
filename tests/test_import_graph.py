"""No import cycle among the project's modules, read from every import statement of bench/,
methods/, metrics/, csrc/ and benchmarks/ (top-level or inside a function: a lazy import is
still a dependency); and the leaf modules that several layers share import nothing of the
project (methods/scene.py, methods/names.py, methods/specs.py, methods/config_tree.py)."""
from __future__ import annotations

from pathlib import Path

from test_methods_dependencies import imported_modules

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("bench", "methods", "metrics", "csrc", "benchmarks")
LEAVES = ("methods.scene", "methods.names", "methods.specs", "methods.config_tree")


def project_modules(root: Path = ROOT) -> dict[str, tuple[str, str]]:
    """Dotted module name -> (path relative to the root, source) of every module of the
    project's packages."""
    out = {}
    for top in PACKAGES:
        for path in sorted((root / top).rglob("*.py")):
            rel = path.relative_to(root)
            parts = rel.with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = (rel.as_posix(), path.read_text())
    return out


def import_graph(modules: dict[str, tuple[str, str]]) -> dict[str, set[str]]:
    """Module -> the project modules it imports (the names of
    :func:`test_methods_dependencies.imported_modules` that are modules; ``from pkg import mod``
    counts as ``pkg.mod``, not as the package's ``__init__``)."""
    graph = {}
    for name, (rel, source) in modules.items():
        deps = {d for d in imported_modules(source, rel) if d in modules and d != name}
        graph[name] = {d for d in deps if not any(o.startswith(d + ".") for o in deps)}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle_among_the_project_modules():
    modules = project_modules()
    assert {"bench.harness", "methods.base", "metrics.evaluate"} <= set(modules)
    assert cycles(import_graph(modules)) == []


def test_the_cycle_check_finds_a_planted_cycle():
    modules = project_modules()
    # the cycle this project had: methods.base -> validation -> registry -> base
    planted = dict(modules)
    rel, source = planted["methods.validation"]
    planted["methods.validation"] = (rel, source + "\nfrom methods.registry import get\n")
    assert ["methods.base", "methods.registry", "methods.validation"] in cycles(
        import_graph(planted))
    lazy = dict(modules)  # an import inside a function counts too
    rel, source = lazy["metrics.scores"]
    lazy["metrics.scores"] = (rel, source + "\ndef f():\n    from . import evaluate\n")
    assert any("metrics.scores" in c for c in cycles(import_graph(lazy)))


def test_shared_leaf_modules_import_nothing_of_the_project():
    modules = project_modules()
    graph = import_graph(modules)
    for leaf in LEAVES:
        assert graph[leaf] == set(), (leaf, graph[leaf])
        assert not any(top in modules[leaf][1] for top in ("import bench", "from bench")), leaf
