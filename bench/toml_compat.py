"""TOML reading on every supported Python: the standard library's ``tomllib`` (3.11+), else the
``tomli`` package it came from. A leaf with no import of this project (the GPU-check scripts use
it too)."""
from __future__ import annotations


def toml_module():
    """The standard library's ``tomllib`` (Python 3.11+), else the ``tomli`` package it came
    from (a dependency on Python 3.10); both raise a ValueError subclass on bad TOML."""
    try:
        import tomllib
    except ModuleNotFoundError:
        import tomli as tomllib
    return tomllib
