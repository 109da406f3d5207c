"""The command line's error types, in a leaf module so that ``bench.cli`` and its sub-command
modules (and the job planning they call) share them without importing each other."""


class UsageError(Exception):
    """A bad command-line value; printed as one line, exit code 2."""


class JobError(ValueError):
    """A bad method / AOI / override / preset; one line."""
