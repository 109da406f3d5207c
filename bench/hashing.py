"""Content hashes of jobs: a config's canonical JSON and its hash, the sha256 of an AOI's input
files and their fingerprint.

``config_hash`` is the sha256 of the config's canonical JSON without its ``device`` field (where
to run is not what to compute) and without the fields added later that still hold their
default (:data:`methods.config_tree.HASH_NEUTRAL`: earlier records keep their hashes); a job's ``run_hash`` (:func:`bench.jobs.expand_jobs`) also
covers the method name, the evaluation protocol and the fingerprint of the AOI's input files, so
the same AOI name from two data roots never shares a run folder.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

from typing import Any

from methods.config_tree import RUNTIME_FIELDS, to_plain


def canonical_json(obj) -> str:
    return json.dumps(to_plain(obj), sort_keys=True, separators=(",", ":"), allow_nan=True)


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def config_hash(config_dict: dict, neutral: dict[str, Any] | None = None) -> str:
    """sha256 of the canonical config JSON, without the
    :data:`~methods.config_tree.RUNTIME_FIELDS` (where to run is not what to compute) and
    without each dotted path of ``neutral`` whose value equals the one given there
    (:func:`methods.config_tree.hash_neutral_defaults` of the config)."""
    tree = {k: v for k, v in config_dict.items() if k not in RUNTIME_FIELDS}
    for path, default in (neutral or {}).items():
        tree = _without(tree, path.split("."), to_plain(default))
    return sha256_text(canonical_json(tree))


def _without(tree: dict, path: list[str], default) -> dict:
    """``tree`` without the leaf at ``path`` when it holds ``default`` (copied, not changed)."""
    head, *rest = path
    if head not in tree:
        return tree
    if rest:
        if not isinstance(tree[head], dict):
            return tree
        return {**tree, head: _without(tree[head], rest, default)}
    if to_plain(tree[head]) != default:
        return tree
    return {k: v for k, v in tree.items() if k != head}


def input_digests(data_root, aoi: str) -> dict[str, str]:
    """sha256 of each input file of an AOI (images, RPC JSONs and splits, truth, masks), keyed
    by its path relative to the data root."""
    from metrics.layout import AOI_FOLDERS, AOIPaths
    from metrics.truth import file_digest

    root = Path(data_root)
    paths = AOIPaths(root, aoi)
    files = []
    for kind in AOI_FOLDERS:
        d = paths.folder(kind)
        if d.is_dir():
            files += [p for p in d.rglob("*") if p.is_file() and not p.name.startswith(".")]
    files += [p for p in (paths.tree_mask, paths.vis_mask) if p.is_file()]
    return {str(p.relative_to(root)): file_digest(p) for p in sorted(files)}


def fingerprint(inputs: dict[str, str]) -> str:
    return sha256_text(canonical_json(inputs))
