"""The method registry: names -> :class:`methods.base.Method` subclasses, each imported when it
is first asked for.

Three sources, in this order of precedence:

* the built-ins, ``"module:Class"`` specs in :data:`methods.builtin.BUILTIN`;
* third-party methods, through the ``hlcbench.methods`` entry-point group (an entry point names
  a Method subclass; it is loaded like a spec, on first use);
* classes handed to :func:`register` at run time (tests, notebooks).

:func:`available` lists names without importing any method (so ``bench`` can list and check
them without torch); :func:`get` imports the one asked for and checks that it is a Method.
"""
from __future__ import annotations

from importlib import metadata

from methods.base import Method
from methods.builtin import BUILTIN
from methods.specs import import_spec, spec_of

ENTRY_POINT_GROUP = "hlcbench.methods"

_REGISTRY: dict[str, type[Method]] = {}  # classes loaded so far, and the registered ones


def register(cls: type[Method]) -> type[Method]:
    """Add a Method subclass under ``cls.name`` (also usable as a class decorator)."""
    if not (isinstance(cls, type) and issubclass(cls, Method)):
        raise TypeError(f"register: {cls!r} is not a Method subclass")
    known = _REGISTRY.get(cls.name)
    if (known is not None and known is not cls) or (
            cls.name in BUILTIN and BUILTIN[cls.name] != spec_of(cls)):
        raise ValueError(f"method name {cls.name!r} registered twice")
    _REGISTRY[cls.name] = cls
    return cls


def _entry_points() -> dict:
    return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def available() -> list[str]:
    """Names of every method (built-in, entry point or registered), without importing any."""
    return sorted(set(BUILTIN) | set(_entry_points()) | set(_REGISTRY))


def get(name: str) -> type[Method]:
    """The method class registered as ``name`` (imported on first use)."""
    cls = _REGISTRY.get(name)
    if cls is not None:
        return cls
    if name in BUILTIN:
        cls, where = import_spec(BUILTIN[name]), BUILTIN[name]
    else:
        ep = _entry_points().get(name)
        if ep is None:
            raise KeyError(f"unknown method {name!r}; available: {', '.join(available())}")
        cls, where = ep.load(), f"entry point {name!r} ({ep.value})"
    if not (isinstance(cls, type) and issubclass(cls, Method)):
        raise TypeError(f"{where} is not a Method subclass")
    _REGISTRY[name] = cls
    return cls


def runtime_modules() -> list[str]:
    """The modules of the classes handed to :func:`register` (neither built-in nor entry
    points): what another process must import to know them."""
    specs = set(BUILTIN.values())
    return sorted({cls.__module__ for name, cls in _REGISTRY.items()
                   if spec_of(cls) not in specs and cls.__module__ != "__main__"})


def create(name: str) -> Method:
    return get(name)()
