"""The paper's eq. 1 readout as a method variant, in one place: a mixin for any EOGS-based
method whose DSM is to be exported with the altitude divided by the accumulated opacity
(``normalised`` in :func:`methods.eogs.altitude.composite_altitude`) instead of EOGS's background
blend (docs/eogs.md 3.3), training unchanged, and ``eogs-eq1`` (EOGS so exported; ``hlcgs-eq1``
in methods/hlcgs/method.py is the same mixin on HLC-GS). A variant names the method it
re-exports (``checkpoint_source``); the harness then reuses a finished run of it, the readout
field being the one config field allowed to differ (``checkpoint_ignores``,
:class:`methods.base.Method`); without one it trains as that method. With both variants the
report splits a difference between HLC-GS and EOGS into the readout's share and the HLC terms'.
"""
from __future__ import annotations

import dataclasses

from methods.eogs.method import EOGSMethod

EQ1_READOUT = "export.normalise_altitude"  # the config field that picks the export readout


def with_eq1_readout(config):
    """``config`` (an EOGS config) exporting with eq. 1; the shadow and consistency terms keep
    ``fixes.normalised_altitude``."""
    return dataclasses.replace(config, export=dataclasses.replace(config.export,
                                                                  normalise_altitude=True))


class Eq1Readout:
    """Mixin, listed before the method class: ``class V(Eq1Readout, EOGSMethod)``."""

    checkpoint_ignores = (EQ1_READOUT,)

    @classmethod
    def default_config(cls, preset: str = "cpu"):
        return with_eq1_readout(super().default_config(preset))


class EOGSEq1Method(Eq1Readout, EOGSMethod):
    """``eogs`` trained as it is, its DSM exported with eq. 1."""

    name = "eogs-eq1"
    checkpoint_source = "eogs"
