"""The benchmark harness: data, runs, evaluation, reports (python -m bench)."""
import methods  # noqa: F401  (its package file sets the OpenMP wait policy before torch loads)
