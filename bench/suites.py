"""Named job lists for ``bench run --suite NAME``: a suite sets the methods, seeds, method preset
and AOIs of a protocol; ``--seeds``, ``--preset`` and ``--aois`` given on the command line win,
and every other flag (``--data-preset``, ``--set``, ``--out``, ``--dry-run``...) combines as
usual. Jobs run in the order :func:`bench.jobs.expand_jobs` gives (per AOI, a method whose
checkpoint another one reuses comes first), and finished jobs are skipped, so a suite resumes.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Suite:
    methods: tuple[str, ...]
    seeds: str
    preset: str
    aois: str
    description: str


SUITES = {
    "paper": Suite(
        methods=("eogs", "hlcgs", "hlcgs-no-rm", "hlcgs-no-drc", "hlcgs-no-sls",
                 "dispersion-reg", "eogs-replacement", "eogs-eq1", "hlcgs-eq1"),
        seeds="0,1,2", preset="cpu", aois="all",
        description="the HLC-GS paper's protocol: EOGS, HLC-GS, the three ablations, the "
                    "height-dispersion baseline, the post-hoc replacement and the eq. 1 readout "
                    "variants, seeds 0-2, every AOI, preset cpu"),
    "claim": Suite(
        methods=("eogs", "hlcgs", "hlcgs-no-rm", "hlcgs-no-drc", "hlcgs-no-sls",
                 "dispersion-reg", "eogs-replacement", "hlcgs-replacement"),
        seeds="0,1", preset="cpu", aois="test",
        description="the claim on test scenes (bench/scene_sets.py: 3 data seeds of each built-in "
                    "style that no choice was tuned on), 2 training seeds each: EOGS, HLC-GS, the "
                    "three ablations, the height-dispersion baseline and the post-hoc replacement "
                    "of EOGS and of HLC-GS, preset cpu; 144 trained jobs and 48 re-exports"),
}
