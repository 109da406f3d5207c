"""The benchmark harness: data, runs, evaluation, reports (python -m bench)."""
from methods.machine import quiet_openmp_waits as _quiet_openmp_waits

_quiet_openmp_waits()  # before torch loads libgomp
