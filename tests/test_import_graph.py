"""No import cycle among the project's modules, read from every import statement of bench/,
methods/, metrics/, csrc/ and benchmarks/ (top-level or inside a function: a lazy import is
still a dependency); and the leaf modules that several layers share import nothing of the
project (methods/scene.py, methods/names.py, methods/specs.py, methods/config_tree.py)."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("bench", "methods", "metrics", "csrc", "benchmarks")
LEAVES = ("methods.scene", "methods.names", "methods.specs", "methods.config_tree")


def project_modules(root: Path = ROOT) -> dict[str, str]:
    """Dotted module name -> source of every module of the project's packages."""
    out = {}
    for top in PACKAGES:
        for path in sorted((root / top).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path.read_text()
    return out


def import_graph(modules: dict[str, str]) -> dict[str, set[str]]:
    """Module -> the project modules it imports (``from pkg import mod`` counts as ``pkg.mod``
    when that is a module; a package's own ``__init__`` is not followed)."""
    graph = {}
    for name, source in modules.items():
        is_pkg = name in {m.rsplit(".", 1)[0] for m in modules if "." in m}
        here = name.split(".") if is_pkg else name.split(".")[:-1]
        deps = set()
        for node in ast.walk(ast.parse(source, name)):
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(here[:len(here) - node.level + 1] + ([base] if base else []))
                for a in node.names:
                    deps.add(f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base)
        graph[name] = {d for d in deps if d in modules and d != name}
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
    planted["methods.validation"] += "\nfrom methods.registry import get\n"
    assert ["methods.base", "methods.registry", "methods.validation"] in cycles(
        import_graph(planted))
    lazy = dict(modules)  # an import inside a function counts too
    lazy["metrics.scores"] += "\ndef f():\n    from . import evaluate\n"
    assert any("metrics.scores" in c for c in cycles(import_graph(lazy)))


def test_shared_leaf_modules_import_nothing_of_the_project():
    modules = project_modules()
    graph = import_graph(modules)
    for leaf in LEAVES:
        assert graph[leaf] == set(), (leaf, graph[leaf])
        assert not any(top in modules[leaf] for top in ("import bench", "from bench")), leaf
