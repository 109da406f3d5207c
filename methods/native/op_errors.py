"""The one conversion of the native ops' input errors into Python exceptions."""
from __future__ import annotations


def clean_errors(fn, *args, prefix: str = "rasterize: "):
    """Run a native op; its input checks (messages starting with ``prefix``) become one-line
    ValueErrors."""
    try:
        return fn(*args)
    except RuntimeError as exc:
        text = str(exc).strip()
        first = text.splitlines()[0] if text else ""
        if first.startswith(prefix):
            raise ValueError(first) from None
        raise
