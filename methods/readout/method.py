"""``eogs-eq1``: EOGS with the same training as ``eogs``, its DSM exported with the HLC-GS
paper's eq. 1 readout, the altitude divided by the accumulated opacity (EOGS's own code blends
the background altitude ``min_alt`` in, docs/eogs.md 3.3). Like ``eogs-replacement`` it reuses
a finished ``eogs`` run's checkpoint through the harness (``checkpoint_source``) and only
re-exports; without one it trains as ``eogs``.

With ``hlcgs-eq1`` (the same on ``hlcgs``) the report splits a difference between HLC-GS and
EOGS into the readout's share and the HLC terms' share.
"""
from __future__ import annotations

from methods.eogs.eq1_readout import Eq1Readout
from methods.eogs.method import EOGSMethod


class EOGSEq1Method(Eq1Readout, EOGSMethod):
    name = "eogs-eq1"
    checkpoint_source = "eogs"
