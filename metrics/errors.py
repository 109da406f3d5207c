"""The one error type of the evaluation (a ValueError, so callers may catch either)."""
from __future__ import annotations


class EvaluationError(ValueError):
    """Input that cannot be evaluated; the message names the input and the problem."""


__all__ = ["EvaluationError"]
