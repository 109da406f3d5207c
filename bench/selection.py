"""Which AOIs and methods a command works on: a names argument ("all" or a comma list) checked
against what exists, the AOIs of a data root, the built-in synthetic scenes (``STYLE``,
``STYLE@N``, ``dev`` / ``test`` and ``--data-seeds``; :mod:`bench.scenes`,
:mod:`bench.scene_sets`), and the data source of ``bench run`` (a data root or the built-in
synthetic scenes of a data preset). Errors are one-line UsageErrors (exit 2)."""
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


def synthetic_scenes(aois_arg: str, data_seeds_arg: str | None = None) -> list[str]:
    """The built-in synthetic scenes ``--aois`` and ``--data-seeds`` select, by canonical name
    (:func:`bench.scenes.canonical_scene`): ``all`` (every style), style names and
    ``STYLE@N``; ``dev`` / ``test``, every style with the set's default seeds; ``--data-seeds``
    draws each selected style with those seeds (:func:`bench.scene_sets.parse_data_seeds`)."""
    from bench.scene_sets import DEFAULT_SEEDS, expand_styles, parse_data_seeds
    from bench.scenes import SEED_MARK, builtin_styles, canonical_scene

    text = aois_arg.strip()
    if text in DEFAULT_SEEDS:
        if data_seeds_arg is not None:
            raise UsageError(f"--aois {text} picks the data seeds itself; drop --data-seeds")
        return expand_styles(list(builtin_styles()), list(DEFAULT_SEEDS[text]))
    names = list(builtin_styles()) if text == "all" else \
        [n.strip() for n in text.split(",") if n.strip()]
    try:
        seeds = None if data_seeds_arg is None else parse_data_seeds(data_seeds_arg)
        seeded = [n for n in names if SEED_MARK in n]
        names = [canonical_scene(n) for n in names]
    except ValueError as exc:
        raise UsageError(str(exc) if str(exc).startswith("--") else f"--aois: {exc}") from None
    if seeds is not None:
        if seeded:
            raise UsageError(f"--data-seeds: --aois {seeded[0]} names its data seed already; "
                             "give the style alone or drop --data-seeds")
        names = expand_styles(names, seeds)
    return list(dict.fromkeys(names))


def data_source(args):
    """(data root or None for the built-in AOIs, selected AOI names, data preset)."""
    data_seeds = getattr(args, "data_seeds", None)
    if args.data_root is not None:
        for given, flag in ((args.data_preset, "--data-preset"), (data_seeds, "--data-seeds")):
            if given is not None:
                raise UsageError(f"{flag} applies to the built-in synthetic AOIs, not to "
                                 "--data-root")
        root = args.data_root
        return root, select_names(args.aois, data_root_aois(root), "AOI"), None
    from bench.synthetic import DATA_PRESETS

    preset = args.data_preset or "small"
    if preset not in DATA_PRESETS:
        raise UsageError(f"--data-preset {preset!r}: choose from {', '.join(DATA_PRESETS)}")
    return None, synthetic_scenes(args.aois, data_seeds), preset
