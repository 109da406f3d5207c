"""Content hashes of jobs: a config's canonical JSON and its hash, the sha256 of an AOI's input
files and their fingerprint.

``config_hash`` is the sha256 of the config's canonical JSON without its ``device`` field (where
to run is not what to compute); a job's ``run_hash`` (:func:`bench.jobs.expand_jobs`) also
covers the method name, the evaluation protocol and the fingerprint of the AOI's input files, so
the same AOI name from two data roots never shares a run folder.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

from methods.config_tree import RUNTIME_FIELDS, to_plain


def canonical_json(obj) -> str:
    return json.dumps(to_plain(obj), sort_keys=True, separators=(",", ":"), allow_nan=True)


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def config_hash(config_dict: dict) -> str:
    """sha256 of the canonical config JSON, without the
    :data:`~methods.config_tree.RUNTIME_FIELDS` (where to run is not what to compute)."""
    return sha256_text(canonical_json({k: v for k, v in config_dict.items()
                                       if k not in RUNTIME_FIELDS}))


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
