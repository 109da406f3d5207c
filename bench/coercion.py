"""Command-line values as config values: splitting a sweep at its top-level commas, and parsing
one value by a field's type hint (bool, int, float, str, None, tuples, Literal, unions)."""
from __future__ import annotations

import ast
import types
import typing
from typing import Any


def split_values(raw: str) -> list[str]:
    """Split a sweep ``a,b,(c,d)`` at top-level commas."""
    out, depth, cur = [], 0, []
    for ch in raw:
        if ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth -= 1
        if ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
        else:
            cur.append(ch)
    out.append("".join(cur).strip())
    return out


_TRUE, _FALSE = {"true", "yes", "on", "1"}, {"false", "no", "off", "0"}


def coerce(raw, hint) -> Any:
    """``raw`` (a string from the command line, or an already-parsed value) as type ``hint``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any or hint is object:
        if isinstance(raw, str):
            try:
                return ast.literal_eval(raw)
            except (ValueError, SyntaxError):
                return raw
        return raw
    if origin in (typing.Union, types.UnionType):
        if isinstance(raw, str) and raw.strip().lower() in ("none", "null") and type(None) in args:
            return None
        errors = []
        for arm in args:
            if arm is type(None):
                continue
            try:
                return coerce(raw, arm)
            except (TypeError, ValueError) as exc:
                errors.append(str(exc))
        raise ValueError("; ".join(errors) or f"cannot parse {raw!r}")
    if origin is typing.Literal:
        for a in args:
            try:
                v = coerce(raw, type(a))
            except (TypeError, ValueError):
                continue
            if v == a:
                return a
        raise ValueError(f"expected one of {', '.join(map(repr, args))}")
    if origin in (tuple, list):
        val = raw
        if isinstance(raw, str):
            try:
                val = ast.literal_eval(raw)
            except (ValueError, SyntaxError):
                raise ValueError(f"expected a {origin.__name__} like (a, b), got {raw!r}") from None
        if not isinstance(val, (tuple, list)):
            val = (val,)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(val) != len(args):
                raise ValueError(f"expected {len(args)} items, got {len(val)}")
            items = [coerce(v, a) for v, a in zip(val, args)]
        else:
            items = [coerce(v, args[0]) if args else v for v in val]
        return origin(items)
    if hint is bool:
        if isinstance(raw, bool):
            return raw
        s = str(raw).strip().lower()
        if s in _TRUE:
            return True
        if s in _FALSE:
            return False
        raise ValueError(f"expected true or false, got {raw!r}")
    if hint is int:
        if isinstance(raw, bool):
            raise ValueError(f"expected an integer, got {raw!r}")
        try:
            return int(str(raw).strip())
        except ValueError:
            try:
                f = float(str(raw))
            except ValueError:
                raise ValueError(f"expected an integer, got {raw!r}") from None
            if not f.is_integer():
                raise ValueError(f"expected an integer, got {raw!r}") from None
            return int(f)
    if hint is float:
        try:
            return float(str(raw).strip())
        except ValueError:
            raise ValueError(f"expected a number, got {raw!r}") from None
    if hint is str:
        return str(raw)
    if isinstance(hint, type):
        if isinstance(raw, hint):
            return raw
        return hint(raw)
    return raw
