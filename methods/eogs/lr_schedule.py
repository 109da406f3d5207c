"""Learning-rate schedule of the Gaussians' and the cameras' Adam (docs/backbone.md).

EOGS trains with constant rates (docs/eogs.md 4.3): with the defaults of
:class:`~methods.eogs.config.OptimConfig` every factor here is 1. The short-run presets use the
two shapes below, both standard in Gaussian splatting:

* a linear warm-up: every rate starts at ``lr_warmup_from`` times its configured value at step 1
  and reaches it at step ``lr_warmup_steps``;
* an exponential decay of the position rate alone (3DGS's ``position_lr_init`` ->
  ``position_lr_final``, which EOGS keeps in its code but switches off): from its value at step 1
  to ``xyz_decay_to`` times it at the last step.
"""
from __future__ import annotations


def rate_factors(optim, step: int, num_steps: int) -> tuple[float, float]:
    """(factor of every rate, extra factor of the position rate) at ``step`` (1-based) of
    ``num_steps``."""
    warmup = int(optim.lr_warmup_steps)
    ramp = 1.0
    if warmup > 1 and step < warmup:
        ramp = optim.lr_warmup_from + (1.0 - optim.lr_warmup_from) * (step - 1) / (warmup - 1)
    t = (step - 1) / max(1, num_steps - 1)
    return ramp, optim.xyz_decay_to ** t


def is_constant(optim) -> bool:
    """True when every factor is 1 at every step (EOGS's constant rates)."""
    return int(optim.lr_warmup_steps) <= 1 and optim.xyz_decay_to == 1.0
