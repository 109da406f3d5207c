"""The command line's messages on stderr, through :mod:`logging` (logger ``bench``): results go
to stdout, everything else (plans, progress, notes, warnings) is a log record, so ``-q`` keeps
only warnings and errors and ``-v`` adds debug detail. Warnings read ``warning: ...``; info
lines are printed as they are."""
from __future__ import annotations

import logging
import sys

LOGGER = "bench"
log = logging.getLogger(LOGGER)


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at the time (a test's capture, a redirect)."""

    def __init__(self):
        super().__init__()

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value):
        pass


class _Format(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        msg = record.getMessage()
        if record.levelno >= logging.ERROR:
            return f"error: {msg}"
        if record.levelno >= logging.WARNING:
            return f"warning: {msg}"
        return msg


def setup(verbosity: int = 0) -> None:
    """Log level from ``-q`` (verbosity < 0: warnings) / ``-v`` (> 0: debug); idempotent."""
    log.setLevel(logging.WARNING if verbosity < 0 else logging.DEBUG if verbosity > 0
                 else logging.INFO)
    if not any(isinstance(h, _StderrHandler) for h in log.handlers):
        handler = _StderrHandler()
        handler.setFormatter(_Format())
        log.addHandler(handler)
    log.propagate = False


def quiet() -> bool:
    """True after ``-q`` (progress lines and notes are off); False when logging was never set
    up (library use, Dask workers: progress lines go to stderr as they are)."""
    return log.level != logging.NOTSET and log.level > logging.INFO
