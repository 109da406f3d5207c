"""Packaging up to the ecosystem's conventions: what the wheel holds and declares, Python 3.10,
the tested constraints, the README's commands, the benchmarks' collection."""
import ast
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("bench", "methods", "metrics", "tests", "benchmarks")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """The wheel built from a copy of the source tree (pip, no build isolation: offline)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".git", ".cache", ".venv", "runs*", "build", "*.egg-info", "__pycache__", ".pytest_cache"))
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                        "--no-build-isolation", "-w", str(tmp / "dist"), str(src)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    (whl,) = (tmp / "dist").glob("hlc_bench-*.whl")
    return zipfile.ZipFile(whl)


def _metadata(wheel) -> str:
    (name,) = [n for n in wheel.namelist() if n.endswith(".dist-info/METADATA")]
    return wheel.read(name).decode()


def test_wheel_installs_only_the_project_packages_and_the_license(wheel):
    tops = {n.split("/")[0] for n in wheel.namelist()}
    assert tops == {"bench", "methods", "metrics", "csrc"} | \
        {t for t in tops if t.endswith(".dist-info")}
    assert any(n.endswith(".dist-info/licenses/LICENSE") or n.endswith(".dist-info/LICENSE")
               for n in wheel.namelist())
    assert "bench/thresholds/synthetic.toml" in wheel.namelist()
    assert "csrc/raster_cpu.h" in wheel.namelist()
    assert "MIT License" in (ROOT / "LICENSE").read_text()


def test_wheel_declares_build_and_platform_dependencies_and_dask_as_an_extra(wheel):
    reqs = [ln.split(":", 1)[1].strip() for ln in _metadata(wheel).splitlines()
            if ln.startswith("Requires-Dist:")]
    names = {re.split(r"[ <>=;\[]", r, maxsplit=1)[0].lower(): r for r in reqs}
    for dep in ("ninja", "platformdirs", "tqdm", "torch", "rasterio"):
        assert dep in names, reqs
    assert re.search(r'python_version\s*<\s*"3\.11"', names["tomli"])
    dask = [r for r in reqs if r.lower().startswith("dask")]
    assert any('extra == "dask"' in r for r in dask) and all("extra ==" in r for r in dask)


def test_the_tomli_path_loads_the_shipped_thresholds(monkeypatch, tmp_path):
    """Python 3.10 has no tomllib: force the fallback to the tomli package."""
    import tomli

    from bench.thresholds import BUILTIN_DIR, ThresholdError, load_thresholds
    from bench.toml_compat import toml_module

    monkeypatch.setitem(sys.modules, "tomllib", None)  # `import tomllib` now fails
    assert toml_module() is tomli
    data = load_thresholds(BUILTIN_DIR / "synthetic.toml")
    assert data["select"]["preset"] == "tiny" and len(data["limit"]) == 4
    bad = tmp_path / "bad.toml"
    bad.write_text("[[x]")
    with pytest.raises(ThresholdError, match="not valid TOML"):
        load_thresholds(bad)


# what Python 3.11+ added that a 3.10 interpreter lacks (modules, names, attributes)
NEWER_MODULES = {"tomllib", "wsgiref.types"}
NEWER_NAMES = {("datetime", "UTC"), ("typing", "Self"), ("typing", "LiteralString"),
               ("typing", "Never"), ("typing", "assert_type"), ("typing", "reveal_type"),
               ("typing", "TypeVarTuple"), ("typing", "Unpack"), ("typing", "Required"),
               ("typing", "NotRequired"), ("enum", "StrEnum"), ("enum", "verify"),
               ("asyncio", "TaskGroup"), ("asyncio", "timeout"), ("contextlib", "chdir"),
               ("hashlib", "file_digest"), ("operator", "call")}
NEWER_BUILTINS = {"ExceptionGroup", "BaseExceptionGroup"}


def _newer_uses(path: Path) -> list[str]:
    src = path.read_text()
    tree = ast.parse(src, str(path), feature_version=(3, 10))  # no except*, no 3.11 grammar
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names if a.name in NEWER_MODULES]
        elif isinstance(node, ast.ImportFrom) and node.module:
            if node.module in NEWER_MODULES:
                out.append(node.module)
            out += [f"{node.module}.{a.name}" for a in node.names
                    if (node.module, a.name) in NEWER_NAMES]
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            if (node.value.id, node.attr) in NEWER_NAMES:
                out.append(f"{node.value.id}.{node.attr}")
        elif isinstance(node, ast.Name) and node.id in NEWER_BUILTINS:
            out.append(node.id)
    return out


def test_no_source_needs_python_311():
    """requires-python is >= 3.10: the only 3.11 module used is tomllib, behind its fallback."""
    found = {}
    for top in SOURCES:
        for path in sorted((ROOT / top).rglob("*.py")):
            uses = _newer_uses(path)
            if uses:
                found[str(path.relative_to(ROOT))] = uses
    assert found == {"bench/toml_compat.py": ["tomllib"]}, found
    text = (ROOT / "bench" / "toml_compat.py").read_text()
    assert "except ModuleNotFoundError:\n        import tomli as tomllib" in text


def test_the_checker_finds_what_310_lacks(tmp_path):
    p = tmp_path / "x.py"
    p.write_text("import tomllib\nfrom datetime import UTC\nfrom typing import Self\n"
                 "import enum\nenum.StrEnum\nraise ExceptionGroup('x', [])\n")
    assert _newer_uses(p) == ["tomllib", "datetime.UTC", "typing.Self", "enum.StrEnum",
                              "ExceptionGroup"]
    p.write_text("try:\n    pass\nexcept* ValueError:\n    pass\n")
    with pytest.raises(SyntaxError):
        _newer_uses(p)


def _pins() -> dict[str, str]:
    out = {}
    for ln in (ROOT / "constraints.txt").read_text().splitlines():
        ln = ln.split("#", 1)[0].strip()
        if ln:
            name, _, version = ln.partition("==")
            assert version, f"constraints.txt: {ln!r} is not a pin"
            out[name.lower().replace("_", "-")] = version
    return out


def test_constraints_pin_every_dependency_within_its_bounds():
    from packaging.requirements import Requirement

    from bench.toml_compat import toml_module

    project = toml_module().loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    for extra in project["optional-dependencies"].values():
        reqs += [Requirement(r) for r in extra]
    pins = _pins()
    for req in reqs:
        if req.marker is not None and not req.marker.evaluate({"extra": ""}):
            continue  # e.g. tomli on Python < 3.11
        name = req.name.lower()
        assert name in pins, f"constraints.txt does not pin {name}"
        assert req.specifier.contains(pins[name], prereleases=True), (name, pins[name])
    ci = (ROOT / ".ci" / "run").read_text()
    assert "-c constraints.txt" in ci and f"torch=={pins['torch']}" in ci


def test_readme_gives_cpu_and_cuda_torch_commands_and_two_quick_start_commands():
    text = (ROOT / "README.md").read_text()
    quick = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    commands = [ln.strip() for ln in quick.splitlines() if ln.startswith("    ")]
    assert len(commands) == 2, commands
    assert "--index-url https://download.pytorch.org/whl/cpu" in commands[0]
    assert "pip install -e '.[test]'" in commands[0] and "python -m bench run" in commands[0]
    assert commands[1] == "python -m pytest -q"
    assert "pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cu" in text
    assert "`spec`" in text.split("## Methods", 1)[1].split("\n## ", 1)[0]


def test_pytest_collects_the_benchmarks():
    r = subprocess.run([sys.executable, "-m", "pytest", "benchmarks", "--collect-only", "-q",
                        "-p", "no:cacheprovider"], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    collected = [ln for ln in r.stdout.splitlines() if "::" in ln]
    files = {ln.split("::", 1)[0] for ln in collected}
    assert {"benchmarks/bench_data.py", "benchmarks/bench_metrics.py",
            "benchmarks/bench_report.py"} <= files, r.stdout[-2000:]
