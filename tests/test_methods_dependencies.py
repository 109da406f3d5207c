"""Dependency rules of ``methods`` (as test_metrics_cli checks that metrics imports neither methods
nor bench), read from every import statement of methods/**/*.py, top-level or inside a function:

* nothing in methods imports bench (the Scene / camera / DSM grid types that both use live in
  the leaf methods/scene.py);
* no method package imports a sibling method: hlcgs, dispersion_reg and replacement build on the
  backbone (eogs) and the shared layer library (layers) only; the libraries import no method
  built on them, and the interface / registry modules at the top import no package at all (the
  registry names the built-ins by strings);
* native code (methods.native, the csrc extension, ``torch.ops.hlc_*``) is reached only through
  the front-ends: the rasterizer (methods/eogs/rasterizer.py), the surfel rasterizer
  (methods/surfels/rasterizer.py) and the layer library's backend (methods/layers/backend.py);
* surfels (2dgs) builds on the backbone's helpers (eogs: cameras, losses, export, model) and the
  native ops, like eogs.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# package under methods/ (None: the modules at the top) -> the other packages it may import
ALLOWED = {
    None: set(),
    "native": set(),
    "eogs": {"native"},
    "layers": {"eogs", "native"},
    "hlcgs": {"eogs", "layers"},
    "dispersion_reg": {"eogs", "layers"},
    "replacement": {"eogs", "layers"},
    "gs3d": {"eogs"},
    "surfels": {"eogs", "native"},
    "cars": set(),  # the classical anchor: no other method package
}
FRONT_ENDS = {"methods/eogs/rasterizer.py", "methods/layers/backend.py",
              "methods/surfels/rasterizer.py"}


def _package(rel: str) -> str | None:
    parts = rel.split("/")
    return parts[1] if len(parts) > 2 else None


def imported_modules(source: str, rel: str) -> set[str]:
    """Absolute names of the modules ``source`` (the file at ``rel``) imports, anywhere in it."""
    here = rel[:-3].split("/")  # (a package's __init__ resolves like a module inside it)
    out = set()
    for node in ast.walk(ast.parse(source, rel)):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = here[:-node.level]
                base = ".".join(pkg + ([base] if base else []))
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)
    return out


def _uses_native_ops(source: str) -> bool:
    """``torch.ops.hlc_*`` anywhere in the source."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Attribute) and node.attr.startswith("hlc_") and \
                isinstance(node.value, ast.Attribute) and node.value.attr == "ops":
            return True
    return False


def violations(rel: str, source: str) -> list[str]:
    """Every rule that the file at ``rel`` (e.g. ``methods/hlcgs/method.py``) breaks."""
    pkg = _package(rel)
    if pkg not in ALLOWED:
        return [f"{rel}: package methods.{pkg} has no dependency rule here (add it to ALLOWED)"]
    out = []
    for name in sorted(imported_modules(source, rel)):
        top, _, rest = name.partition(".")
        if top == "bench":
            out.append(f"{rel} imports {name} (methods import nothing of bench)")
        if top == "csrc" and rel != "methods/native/build.py":
            out.append(f"{rel} imports {name} (only methods/native/build.py builds native code)")
        if top != "methods" or not rest:
            continue
        target = rest.split(".")[0]
        target_pkg = target if target in ALLOWED or (ROOT / "methods" / target).is_dir() else None
        if target_pkg is None or target_pkg == pkg:
            continue
        if target_pkg not in ALLOWED[pkg]:
            out.append(f"{rel} imports {name} (methods.{pkg or '<top>'} may import "
                       f"{sorted(ALLOWED[pkg]) or 'no package'})")
        elif target_pkg == "native" and rel not in FRONT_ENDS:
            out.append(f"{rel} imports {name} (native code only through the front-ends "
                       f"{sorted(FRONT_ENDS)})")
    if pkg != "native" and _uses_native_ops(source):
        out.append(f"{rel} calls torch.ops.hlc_* (only methods/native's op modules do)")
    return out


def test_methods_follow_the_dependency_rules():
    files = sorted(ROOT.glob("methods/**/*.py"))
    assert len(files) > 30
    bad = [v for p in files for v in violations(p.relative_to(ROOT).as_posix(), p.read_text())]
    assert bad == [], "\n".join(bad)


def test_the_rules_catch_planted_violations():
    planted = {
        ("methods/replacement/method.py", "from methods.hlcgs.objective import hlc_losses"):
            "may import ['eogs', 'layers']",
        ("methods/hlcgs/method.py", "def f():\n    from bench.harness import execute"):
            "nothing of bench",
        ("methods/eogs/export.py", "from bench.scene import DSMGrid"): "nothing of bench",
        ("methods/base.py", "import bench"): "nothing of bench",
        ("methods/hlcgs/objective.py", "from methods.native import layer_ops"):
            "may import ['eogs', 'layers']",
        ("methods/layers/statistics.py", "from methods.native import layer_ops"):
            "only through the front-ends",
        ("methods/layers/walk_torch.py", "import torch\ntorch.ops.hlc_layers.forward()"):
            "torch.ops.hlc_",
        ("methods/eogs/model.py", "from ..layers import config"): "may import ['native']",
        ("methods/registry.py", "import methods.eogs.method"): "may import no package",
        ("methods/native/build.py", "from methods.eogs import rasterizer"):
            "may import no package",
        ("methods/newpkg/x.py", "import numpy"): "has no dependency rule",
    }
    for (rel, source), message in planted.items():
        found = violations(rel, source)
        assert any(message in v for v in found), (rel, source, found)
    assert violations("methods/hlcgs/method.py",
                      "from methods.scene import DSMGrid\nfrom ..layers.backbone import X\n"
                      "from methods.eogs.method import EOGSMethod\nfrom . import objective") == []
