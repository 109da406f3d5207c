"""Which AOIs and methods a command works on: a names argument ("all" or a comma list) checked
against what exists, the AOIs of a data root, and the data source of ``bench run`` (a data root
or the built-in synthetic AOIs of a data preset). Errors are one-line UsageErrors (exit 2)."""
from __future__ import annotations

from pathlib import Path

from bench.dataset import list_aois
from bench.errors import UsageError


def select_names(names_arg: str, available: list[str], what: str) -> list[str]:
    """``names_arg`` ("all" or comma-separated names) checked against ``available``; a one-line
    UsageError naming the unknown ones."""
    if names_arg == "all":
        return list(available)
    names = [n.strip() for n in names_arg.split(",") if n.strip()]
    unknown = [n for n in names if n not in available]
    if unknown:
        raise UsageError(f"unknown {what} {', '.join(unknown)}; available: {', '.join(available)}")
    return names


def data_root_aois(root: Path) -> list[str]:
    """The AOIs under ``--data-root``; a one-line UsageError (exit 2) when there are none or a
    folder name breaks the name rule (:func:`methods.names.name_problem`)."""
    if not root.is_dir():
        raise UsageError(f"--data-root {root}: not a folder")
    aois = list_aois(root)
    if not aois:
        raise UsageError(f"{root}: no AOIs found (expected rpcs/<AOI>/*.json)")
    from methods.names import name_problem  # not at import: `bench --help` loads no methods.*

    for aoi in aois:
        if name_problem(aoi) is not None:
            raise UsageError(f"{root / 'rpcs' / aoi}: AOI folder {name_problem(aoi)}")
    return aois


def data_source(args):
    """(data root or None for the built-in AOIs, selected AOI names, data preset)."""
    if args.data_root is not None:
        if args.data_preset is not None:
            raise UsageError("--data-preset applies to the built-in synthetic AOIs, not to "
                             "--data-root")
        root = args.data_root
        return root, select_names(args.aois, data_root_aois(root), "AOI"), None
    from bench.synthetic import BUILTIN_AOIS, DATA_PRESETS

    preset = args.data_preset or "small"
    if preset not in DATA_PRESETS:
        raise UsageError(f"--data-preset {preset!r}: choose from {', '.join(DATA_PRESETS)}")
    return None, select_names(args.aois, list(BUILTIN_AOIS), "AOI"), preset
