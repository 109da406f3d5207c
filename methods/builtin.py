"""Imports every built-in method module so that each registers itself."""
import methods.eogs.method  # noqa: F401  (eogs, eogs-fixed)
