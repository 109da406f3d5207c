"""Reconstruction methods behind one Method interface (methods/base.py)."""
from methods.machine import quiet_openmp_waits as _quiet_openmp_waits

_quiet_openmp_waits()  # before torch loads libgomp
