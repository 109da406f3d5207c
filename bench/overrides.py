"""``--set`` overrides: parsing ``[method.]key=value[,value...]`` and resolving them against one
method's config into (dotted path, parsed values), each value checked by the config's own
validation. Every error is a one-line :class:`~bench.errors.JobError` naming the override."""
from __future__ import annotations

import difflib
from dataclasses import dataclass

from bench.coercion import coerce, split_values
from bench.config_paths import field_hint, resolve_key, with_value
from methods.config_tree import leaf_paths
from bench.errors import JobError


@dataclass(frozen=True)
class Override:
    """One ``--set``: ``method`` (None = every method that has the key), key and raw values."""

    method: str | None
    key: str
    values: tuple[str, ...]
    text: str


def parse_sets(items, method_names) -> list[Override]:
    """Parse ``--set`` strings; a first dotted part that is a method name is the prefix."""
    out = []
    for text in items or []:
        key, eq, raw = text.partition("=")
        key = key.strip()
        if not eq or not key or not raw.strip():
            raise JobError(f"--set {text!r}: expected key=value[,value...]")
        head, dot, rest = key.partition(".")
        method = None
        if dot and head in method_names:
            method, key = head, rest
        values = tuple(split_values(raw))
        if any(v == "" for v in values):
            raise JobError(f"--set {text!r}: empty value in the list")
        out.append(Override(method, key, values, text))
    return out


def close_keys(key: str, config) -> str:
    leaves = list(leaf_paths(config))
    tails = sorted({p.rsplit(".", 1)[-1] for p in leaves})
    near = difflib.get_close_matches(key, leaves + tails, n=3)
    return f"; did you mean {', '.join(near)}?" if near else ""


def method_overrides(method: str, config, overrides: list[Override],
                     validate=None) -> list[tuple[str, list]]:
    """(dotted path, parsed values) of the overrides that apply to ``method``'s ``config``;
    ``validate(config)`` (the method's ``validate_config``) checks each overridden config."""
    out = []
    for ov in overrides:
        if ov.method not in (None, method):
            continue
        path = resolve_key(config, ov.key)
        if path is None:
            if ov.method is None:
                continue  # checked across methods by expand_jobs
            raise JobError(f"--set {ov.text}: {method}'s config has no field {ov.key!r}"
                           f"{close_keys(ov.key, config)}")
        hint = field_hint(config, path)
        vals = []
        for raw in ov.values:
            try:
                v = coerce(raw, hint)
                changed = with_value(config, path, v)  # runs the config's own validation
                if validate is not None:
                    validate(changed)
            except (TypeError, ValueError) as exc:
                raise JobError(f"--set {ov.text}: bad value {raw!r} for {method} {path} "
                               f"({str(exc).splitlines()[0]})") from None
            vals.append(v)
        out.append((path, vals))
    return out
