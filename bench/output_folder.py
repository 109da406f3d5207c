"""The check of an output folder option (``--out``, ``--figures``, ...) before any work."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from bench.errors import UsageError


def check_output_folder(folder: Path, option: str, create: bool = True) -> None:
    """A one-line UsageError (exit 2) unless ``folder`` is (or, with ``create``, can be made) a
    folder this process can write into."""
    from metrics.raster_io import output_error

    if folder.exists() and not folder.is_dir():
        raise UsageError(f"{option} {folder}: not a folder")
    if not create and not folder.exists():
        return
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UsageError(f"{option}: {output_error(exc, folder)}") from None
