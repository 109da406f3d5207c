"""The one walker of a method's config tree (a dataclass, possibly nested): its leaves and nodes
by dotted path, a key matched as a full path or as the unique tail of one, plain JSON-able
values, and whether a source run's config agrees with a config (the default checkpoint-reuse
rule of :meth:`methods.base.Method.accepts_checkpoint`).

A leaf: it imports nothing of this project, so the methods' validation, the registry and
``bench`` (overrides, hashes, diffs) share it.
"""
from __future__ import annotations

import dataclasses
from typing import Any

# Config fields that say where to run, not what to compute: left out of the config hash, of
# config diffs and of checkpoint-reuse comparisons.
RUNTIME_FIELDS = ("device",)

# Field metadata key: a field added after run records were written, whose default reproduces
# what those records computed. While it holds its default it is left out of the config hash
# (:func:`hash_neutral_defaults`), so the earlier records keep their hashes; any other value
# enters the hash as usual.
HASH_NEUTRAL = "hash_neutral"


def _is_node(value) -> bool:
    return dataclasses.is_dataclass(value) and not isinstance(value, type)


def leaves(config, prefix: str = ""):
    """``(dotted path, value)`` of every non-dataclass field of a nested dataclass config."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if _is_node(value):
            yield from leaves(value, f"{prefix}{f.name}.")
        else:
            yield f"{prefix}{f.name}", value


def leaf_paths(config) -> dict[str, Any]:
    """Dotted path -> value of every leaf of ``config`` (:func:`leaves` as a dict)."""
    return dict(leaves(config))


def nodes(config, prefix: str = ""):
    """``(dotted path, dataclass)`` of the config and every dataclass inside it."""
    yield prefix.rstrip("."), config
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if _is_node(value):
            yield from nodes(value, f"{prefix}{f.name}.")


def hash_neutral_defaults(config, prefix: str = "") -> dict[str, Any]:
    """Dotted path -> default of every :data:`HASH_NEUTRAL` field of a nested dataclass config."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if _is_node(value):
            out.update(hash_neutral_defaults(value, f"{prefix}{f.name}."))
        elif f.metadata.get(HASH_NEUTRAL):
            if f.default is dataclasses.MISSING:
                raise TypeError(f"{prefix}{f.name}: a {HASH_NEUTRAL} field needs a plain default")
            out[f"{prefix}{f.name}"] = to_plain(f.default)
    return out


def flat_dict(tree: dict, prefix: str = "") -> dict[str, Any]:
    """Dotted path -> value of a config as plain nested dicts (e.g. a run record's ``config``)."""
    out: dict[str, Any] = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            out.update(flat_dict(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def key_matches(paths, key: str) -> list[str]:
    """The dotted paths that ``key`` names: ``[key]`` when it is one of ``paths``, else every
    path ending in ``.key`` (one: an unambiguous tail; several: ambiguous)."""
    paths = list(paths)
    if key in paths:
        return [key]
    return [p for p in paths if p.endswith("." + key)]


def to_plain(obj):
    """JSON-able copy of a config value (dataclasses, tuples, paths, numpy scalars)."""
    if _is_node(obj):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    if hasattr(obj, "item"):  # numpy scalar
        return obj.item()
    return str(obj)


def configs_agree(source_config: dict, config, ignore=()) -> bool:
    """Every field of the source config (plain dicts) that ``config`` also has (by full dotted
    path, or as the unique tail of one of its paths), except :data:`RUNTIME_FIELDS` and the
    dotted paths in ``ignore``, holds the same value; at least one field is shared. A
    :data:`HASH_NEUTRAL` field the source lacks (it predates the field) counts as its default."""
    mine = {p: to_plain(v) for p, v in leaves(config)}
    source = flat_dict(source_config)
    for p, default in hash_neutral_defaults(config).items():
        if not key_matches(source, p) and p not in ignore:
            source[p] = default
    shared = 0
    for p, v in source.items():
        if p in RUNTIME_FIELDS:
            continue
        found = key_matches(mine, p)
        if len(found) != 1 or found[0] in ignore:
            continue
        shared += 1
        if mine[found[0]] != v:
            return False
    return shared > 0
