"""The stereo start as registered method variants (docs/stereo.md), in one place: a mixin for
any method on the EOGS backbone's initialisation whose default config starts from the DSM of a
finished ``cars`` run of the same AOI (``init.stereo = "cars"``), training unchanged, and
``eogs-stereo`` (EOGS so started; ``hlcgs-stereo`` in methods/hlcgs/method.py and
``2dgs-stereo`` in methods/surfels/method.py are the same mixin). The harness finds that run and
hands its DSM in (bench/stereo_prior.py); ``--set stereo=PATH.tif`` starts any of them, or the
plain methods, from a DSM GeoTIFF instead.
"""
from __future__ import annotations

from typing import ClassVar

from methods.eogs.method import EOGSMethod
from methods.eogs.stereo_init import with_prior_source

STEREO_SOURCE = "cars"  # the registered variants' source: the classical anchor's DSM


class StereoStart:
    """Mixin, listed before the method class: ``class V(StereoStart, EOGSMethod)``."""

    stereo_default: ClassVar[str] = STEREO_SOURCE

    @classmethod
    def default_config(cls, preset: str = "cpu"):
        return with_prior_source(super().default_config(preset), cls.stereo_default)


class EOGSStereoMethod(StereoStart, EOGSMethod):
    """``eogs`` started from a finished ``cars`` run's DSM."""

    name = "eogs-stereo"
