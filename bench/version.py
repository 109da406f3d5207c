"""Versions from installed package metadata: this package's (pyproject.toml's ``version``) and
its dependencies'."""
from __future__ import annotations

DIST = "hlc-bench"


def package_version(dist: str = DIST) -> str | None:
    """The installed version of distribution ``dist`` (default: hlc-bench, editable or not),
    None when it is not installed."""
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None
