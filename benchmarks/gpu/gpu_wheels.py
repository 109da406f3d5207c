"""The wheels the GPU device check carries (issue 18): what the package needs beyond the device
image, fetched here, checked here and on the device.

The device image (Python 3.12, manylinux x86_64; its packages in ``image_packages.txt``) reaches
no registry, so every requirement of pyproject.toml (dependencies and the ``test`` and ``gsplat``
extras) that the image lacks travels as a wheel, with the requirements of those wheels in turn.

* ``download DEST``: fetch that closure with ``pip download --no-deps`` one requirement at a
  time (so nothing the image already has is fetched), at the versions constraints.txt pins (the
  ones CI tests), into a fresh folder moved onto DEST;
* ``verify DIR``: every wheel installs on cp312 manylinux x86_64, one version per project (the
  pinned one), every requirement met by the folder or the image, the folder within
  :data:`LIMIT_MIB`;
* ``requirements``: the requirement lines ``pip install -r`` takes on the device.

    python benchmarks/gpu/gpu_wheels.py download .cache/gpu_wheels
    python benchmarks/gpu/gpu_wheels.py verify .cache/gpu_wheels [--json]
"""
from __future__ import annotations

import argparse
import email.parser
import json
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet
from packaging.tags import compatible_tags, cpython_tags
from packaging.utils import canonicalize_name, parse_wheel_filename

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from bench.toml_compat import toml_module  # noqa: E402  (stdlib only)
PYPROJECT = REPO / "pyproject.toml"
IMAGE_LIST = HERE / "image_packages.txt"
CONSTRAINTS = REPO / "constraints.txt"  # the versions CI tests with: the carried ones too
EXTRAS = ("test", "gsplat")
PYTHON = (3, 12)
# what pip download is told to accept, and so what the device must install (the device tool's
# own list; manylinux2014 = manylinux_2_17, manylinux1 = manylinux_2_5)
PLATFORMS = ("manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_17_x86_64",
             "manylinux2014_x86_64", "manylinux1_x86_64")
# the working tree that travels to the device is at most 64 MiB; the repo's files take ~1 MiB
LIMIT_MIB = 60.0


def device_environment() -> dict[str, str]:
    """PEP 508 marker values of the device's interpreter (CPython 3.12 on Linux x86_64)."""
    env = default_environment()
    env.update(implementation_name="cpython", platform_python_implementation="CPython",
               python_version="%d.%d" % PYTHON, python_full_version="%d.%d.3" % PYTHON,
               implementation_version="%d.%d.3" % PYTHON, sys_platform="linux",
               platform_system="Linux", platform_machine="x86_64", os_name="posix")
    return env


def applies(req: Requirement, extras: frozenset[str] = frozenset()) -> bool:
    """Whether ``req`` is needed on the device when the extras ``extras`` are asked for."""
    if req.marker is None:
        return True
    env = device_environment()
    return any(req.marker.evaluate(dict(env, extra=e)) for e in (extras or {""}))


def project_requirements(pyproject: Path = PYPROJECT, extras=EXTRAS) -> list[Requirement]:
    """The package's dependencies and those of ``extras``, as in pyproject.toml."""
    toml = toml_module()
    try:
        project = toml.loads(pyproject.read_text())["project"]
    except (OSError, KeyError, toml.TOMLDecodeError) as exc:
        raise SystemExit(f"{pyproject}: cannot read [project] ({exc})") from None
    lines = list(project.get("dependencies", []))
    optional = project.get("optional-dependencies", {})
    for e in extras:
        if e not in optional:
            raise SystemExit(f"{pyproject}: no optional-dependencies extra {e!r}")
        lines += optional[e]
    return [Requirement(s) for s in lines]


def image_packages(path: Path = IMAGE_LIST) -> dict[str, str | None]:
    """Canonical name -> version (None where not known) of the device image's packages."""
    out: dict[str, str | None] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        name, _, version = line.partition("==")
        if not name.strip() or (_ and not version.strip()):
            raise SystemExit(f"{path}:{n}: expected NAME or NAME==VERSION, got {line!r}")
        out[canonicalize_name(name)] = version.strip() or None
    return out


def constraint_pins(path: Path = CONSTRAINTS) -> dict[str, str]:
    """Canonical name -> pinned version of constraints.txt (empty without the file)."""
    if not path.is_file():
        return {}
    out = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if line:
            name, eq, version = line.partition("==")
            if not eq or not version.strip():
                raise SystemExit(f"{path}:{n}: expected NAME==VERSION, got {line!r}")
            out[canonicalize_name(name)] = version.strip()
    return out


@dataclass
class Wheel:
    path: Path
    name: str  # canonical
    version: str
    requires: list[Requirement] = field(default_factory=list)
    requires_python: str | None = None

    @property
    def size(self) -> int:
        return self.path.stat().st_size


def read_wheel(path: Path) -> Wheel:
    """Name, version and Requires-Dist of a wheel file (its METADATA)."""
    name, version, _, _ = parse_wheel_filename(path.name)
    try:
        with zipfile.ZipFile(path) as z:
            meta = next((n for n in z.namelist()
                         if n.endswith(".dist-info/METADATA") and n.count("/") == 1), None)
            if meta is None:
                raise SystemExit(f"{path}: no .dist-info/METADATA in the wheel")
            msg = email.parser.Parser().parsestr(z.read(meta).decode("utf-8", "replace"))
    except zipfile.BadZipFile:
        raise SystemExit(f"{path}: not a wheel (bad zip file)") from None
    reqs = [Requirement(r) for r in msg.get_all("Requires-Dist") or []]
    return Wheel(path, canonicalize_name(name), str(version), reqs, msg.get("Requires-Python"))


def device_tags() -> set:
    """Every wheel tag the device's pip accepts (CPython 3.12, the platforms above)."""
    platforms = list(PLATFORMS) + ["manylinux_2_5_x86_64", "linux_x86_64"]
    return set(cpython_tags(PYTHON, platforms=platforms)) | \
        set(compatible_tags(PYTHON, "cp312", platforms=platforms))


def installable(path: Path) -> bool:
    return bool(parse_wheel_filename(path.name)[3] & device_tags())


def folder_wheels(folder: Path) -> list[Wheel]:
    return [read_wheel(p) for p in sorted(folder.glob("*.whl"))]


def check_closure(reqs: list[Requirement], wheels: dict[str, Wheel],
                  image: dict[str, str | None]) -> tuple[list[str], set[str]]:
    """(problems, names of the carried wheels that are needed) for ``reqs``, resolved against
    the carried ``wheels`` first and the image second, following the wheels' own requirements
    (with the extras asked of them)."""
    problems, used = [], set()
    seen: set[tuple[str, frozenset]] = set()
    todo = [(r, "pyproject.toml") for r in reqs if applies(r)]
    while todo:
        req, by = todo.pop(0)
        name, extras = canonicalize_name(req.name), frozenset(req.extras)
        w = wheels.get(name)
        if w is not None:
            if not req.specifier.contains(w.version, prereleases=True):
                problems.append(f"{w.path.name} does not satisfy {req} (needed by {by})")
                continue
            used.add(name)
            if (name, extras) in seen:
                continue
            seen.add((name, extras))
            todo += [(r, w.path.name) for r in w.requires if applies(r, extras)]
        elif name in image:
            have = image[name]
            if have is not None and not req.specifier.contains(have, prereleases=True):
                problems.append(f"the image's {name} {have} does not satisfy {req} "
                                f"(needed by {by})")
        else:
            problems.append(f"missing: {req} (needed by {by}), neither in the image nor carried")
    return problems, used


def verify(folder: Path, pyproject: Path = PYPROJECT, image_list: Path = IMAGE_LIST,
           limit_mib: float = LIMIT_MIB, constraints: Path = CONSTRAINTS) -> dict:
    """The folder's report: wheels (name, version, MiB), total MiB, problems, ok."""
    folder = Path(folder)
    if not folder.is_dir():
        return {"folder": str(folder), "ok": False, "wheels": [], "total_mib": 0.0,
                "problems": [f"{folder}: no such folder (run benchmarks/gpu/prepare_wheels.sh)"]}
    found = folder_wheels(folder)
    pins = constraint_pins(constraints)
    problems = [f"{w.path.name}: {constraints.name} pins {w.name}=={pins[w.name]}"
                for w in found if w.name in pins and w.version != pins[w.name]]
    by_name: dict[str, Wheel] = {}
    for w in found:
        if not installable(w.path):
            problems.append(f"{w.path.name}: not installable on CPython 3.12 manylinux x86_64")
        py = device_environment()["python_full_version"]
        if w.requires_python and not SpecifierSet(w.requires_python).contains(py):
            problems.append(f"{w.path.name}: Requires-Python {w.requires_python} excludes {py}")
        if w.name in by_name:
            problems.append(f"two versions of {w.name}: {by_name[w.name].path.name} and "
                            f"{w.path.name}")
        by_name[w.name] = w
    missing, used = check_closure(project_requirements(pyproject), by_name,
                                  image_packages(image_list))
    problems += missing
    unused = sorted(set(by_name) - used)
    problems += [f"{by_name[n].path.name}: carried but not needed" for n in unused]
    total = sum(w.size for w in found) / 2**20
    if total > limit_mib:
        problems.append(f"{folder}: {total:.1f} MiB of wheels, over the {limit_mib:g} MiB limit")
    return {"folder": str(folder), "ok": not problems, "total_mib": round(total, 2),
            "limit_mib": limit_mib, "problems": problems,
            "wheels": [{"name": w.name, "version": w.version, "file": w.path.name,
                        "mib": round(w.size / 2**20, 2)} for w in found]}


def _pip_download(spec: str, dest: Path) -> None:
    cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
           "--python-version", "%d.%d" % PYTHON, "--implementation", "cp", "-d", str(dest)]
    for p in PLATFORMS:
        cmd += ["--platform", p]
    p = subprocess.run(cmd + [spec], capture_output=True, text=True)
    if p.returncode != 0:
        tail = (p.stderr or p.stdout).strip().splitlines()[-3:]
        raise SystemExit(f"pip download {spec} failed: {' / '.join(tail)}")


def download(dest: Path, pyproject: Path = PYPROJECT, image_list: Path = IMAGE_LIST,
             constraints: Path = CONSTRAINTS) -> dict:
    """Fetch the closure (at constraints.txt's versions where it pins them) into a fresh
    folder, verify it, and move it onto ``dest``."""
    dest = Path(dest)
    image = image_packages(image_list)
    pins = constraint_pins(constraints)
    dest.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    try:
        have: dict[str, Wheel] = {}
        todo = [(r, frozenset(r.extras)) for r in project_requirements(pyproject) if applies(r)]
        while todo:
            req, extras = todo.pop(0)
            name = canonicalize_name(req.name)
            if name in image and name not in have:
                continue
            if name not in have:
                before = set(stage.glob("*.whl"))
                if name in pins and not req.specifier.contains(pins[name], prereleases=True):
                    raise SystemExit(f"{constraints}: {name}=={pins[name]} does not satisfy "
                                     f"{req}")
                _pip_download(f"{req.name}=={pins[name]}" if name in pins
                              else f"{req.name}{req.specifier}", stage)
                new = [read_wheel(p) for p in set(stage.glob("*.whl")) - before]
                w = next((w for w in new if w.name == name), None)
                if w is None:
                    raise SystemExit(f"pip download {req}: no wheel of {name} appeared")
                have[name] = w
                print(f"  {w.path.name} ({w.size / 2**20:.1f} MiB)", file=sys.stderr)
            todo += [(r, frozenset(r.extras)) for r in have[name].requires if applies(r, extras)]
        report = verify(stage, pyproject, image_list, constraints=constraints)
        if not report["ok"]:
            raise SystemExit("the downloaded wheels do not verify:\n  " +
                             "\n  ".join(report["problems"]))
        if dest.exists():
            shutil.rmtree(dest)
        stage.rename(dest)
        report["folder"] = str(dest)
        return report
    finally:
        if stage.exists():
            shutil.rmtree(stage)


def requirement_lines(pyproject: Path = PYPROJECT) -> list[str]:
    """The pyproject requirements that apply on the device, one ``pip install -r`` line each."""
    return [str(r) for r in project_requirements(pyproject) if applies(r)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("download", help="fetch the wheels the device lacks into DEST")
    d.add_argument("dest", type=Path)
    v = sub.add_parser("verify", help="check a wheel folder against pyproject.toml and the image")
    v.add_argument("folder", type=Path)
    v.add_argument("--json", action="store_true")
    sub.add_parser("requirements", help="print the requirement lines for pip install -r")
    args = ap.parse_args(argv)
    if args.cmd == "requirements":
        print("\n".join(requirement_lines()))
        return 0
    report = download(args.dest) if args.cmd == "download" else verify(args.folder)
    if getattr(args, "json", False):
        print(json.dumps(report, indent=1))
    else:
        for w in report["wheels"]:
            print(f"{w['mib']:7.2f} MiB  {w['file']}")
        print(f"{report['total_mib']:7.2f} MiB in {len(report['wheels'])} wheels "
              f"(limit {report.get('limit_mib', LIMIT_MIB):g} MiB): "
              + ("ok" if report["ok"] else "PROBLEMS"))
        for p in report["problems"]:
            print(f"  {p}")
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
