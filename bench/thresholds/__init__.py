"""Shipped threshold files for `python -m bench check` (package data: ``*.toml``)."""
