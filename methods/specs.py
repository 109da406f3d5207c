"""``"module:attr"`` specs: how the registry names built-in methods and config validators
without importing them (:data:`methods.builtin.BUILTIN`). A leaf: it imports nothing of this
project, so the registry and the config validation both use it without importing each other."""
from __future__ import annotations

import importlib


def spec_of(obj) -> str:
    """The ``"module:Qualified.name"`` spec of a class or function."""
    return f"{obj.__module__}:{obj.__qualname__}"


def import_spec(spec: str):
    """The object a ``"module:attr.attr"`` spec names (the module imported now)."""
    module, _, attr = spec.partition(":")
    obj = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj
