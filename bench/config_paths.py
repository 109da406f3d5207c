"""Dotted paths into a method's (possibly nested) config dataclass: listing the leaves, resolving
a key (a full path or the unambiguous tail of one), the type hint of a field, a copy with one
field changed, and the fields where two configs differ."""
from __future__ import annotations

import dataclasses
import typing
from typing import Any

from bench.errors import JobError
from methods.config_tree import RUNTIME_FIELDS, key_matches, leaf_paths, to_plain


def resolve_key(config, key: str) -> str | None:
    """The full dotted path that ``key`` names in ``config``, or None; raises on ambiguity."""
    tails = key_matches(leaf_paths(config), key)
    if len(tails) > 1:
        raise JobError(f"--set {key}: ambiguous, matches {', '.join(sorted(tails))}")
    return tails[0] if tails else None


def field_hint(config, path: str):
    obj = config
    parts = path.split(".")
    for name in parts[:-1]:
        obj = getattr(obj, name)
    hints = typing.get_type_hints(type(obj))
    return hints.get(parts[-1], Any)


def with_value(config, path: str, value):
    """A copy of ``config`` with the field at dotted ``path`` set (nested dataclasses replaced,
    so each one's ``__post_init__`` validation runs again)."""
    head, _, rest = path.partition(".")
    if not rest:
        return dataclasses.replace(config, **{head: value})
    return dataclasses.replace(config, **{head: with_value(getattr(config, head), rest, value)})


def config_diff(config, base) -> dict[str, Any]:
    """Dotted path -> value of the fields where ``config`` differs from ``base`` (device aside)."""
    a, b = leaf_paths(config), leaf_paths(base)
    return {p: to_plain(v) for p, v in a.items()
            if p not in RUNTIME_FIELDS and to_plain(v) != to_plain(b.get(p, object()))}
