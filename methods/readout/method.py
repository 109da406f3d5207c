"""``eogs-eq1``: EOGS with the same training as ``eogs``, its DSM exported with the HLC-GS
paper's eq. 1 readout, the altitude divided by the accumulated opacity (EOGS's own code blends
the background altitude ``min_alt`` in, docs/eogs.md 3.3). Like ``eogs-replacement`` it reuses
a finished ``eogs`` run's checkpoint through the harness (``checkpoint_source``) and only
re-exports; without one it trains as ``eogs``. The readout field is the one config field
allowed to differ from the source run's (``checkpoint_ignores``).

With ``hlcgs-eq1`` (the same on ``hlcgs``) the report splits a difference between HLC-GS and
EOGS into the readout's share and the HLC terms' share.
"""
from __future__ import annotations

from methods.eogs.altitude import EQ1_READOUT, with_eq1_readout
from methods.eogs.method import EOGSMethod


class EOGSEq1Method(EOGSMethod):
    name = "eogs-eq1"
    checkpoint_source = "eogs"
    checkpoint_ignores = (EQ1_READOUT,)

    @classmethod
    def default_config(cls, preset: str = "cpu"):
        return with_eq1_readout(super().default_config(preset))
