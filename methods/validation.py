"""Checks of a method's config before any job runs (``bench run`` plans every job's config
through :meth:`methods.base.Method.validate_config`): one ValueError naming the first bad field
by its dotted path, e.g. ``schedule.iterations must be >= 1, got -5``.

:func:`validate_config` applies, in order:

1. the rule for every config: each float leaf (also inside tuples) is finite;
2. the ``validate()`` method of every dataclass in the config that has one (e.g. ``HLCConfig``);
3. the validators that :data:`methods.builtin.CONFIG_VALIDATORS` lists for a class in the
   config's MRO (``"module:Class"`` -> ``"module:function"``, imported on use, like the methods),
   e.g. :func:`methods.eogs.validation.validate` for every config built on ``EOGSConfig``.
"""
from __future__ import annotations

import dataclasses
import math

from methods.builtin import CONFIG_VALIDATORS
from methods.config_tree import leaves, nodes
from methods.specs import import_spec, spec_of


def check_finite(config) -> None:
    for path, value in leaves(config):
        items = value if isinstance(value, (tuple, list)) else (value,)
        for v in items:
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError(f"{path} must be finite, got {value!r}")


def validate_config(config) -> None:
    """Raise ValueError naming the first bad field (see the module docstring)."""
    if not (dataclasses.is_dataclass(config) and not isinstance(config, type)):
        return  # a method with a non-dataclass config validates it itself
    check_finite(config)
    for path, node in nodes(config):
        own = getattr(node, "validate", None)
        if callable(own):
            try:
                own()
            except ValueError as exc:
                raise ValueError(f"{path + ': ' if path else ''}{exc}") from None
    specs = {spec_of(c) for c in type(config).__mro__}
    for type_spec, fn_spec in CONFIG_VALIDATORS.items():
        if type_spec in specs:
            import_spec(fn_spec)(config)
