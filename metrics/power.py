"""How many scenes and training seeds a paired comparison needs to detect a given difference,
from the spread of the runs already made.

**Model.** A run's paired difference (candidate - baseline on one scene s and seed k, as
:func:`metrics.paired.paired_bootstrap` computes it) is

    d_sk = delta + u_s + e_sk,   u_s ~ (0, var_scene),   e_sk ~ (0, var_seed),

a scene effect shared by the scene's seeds (its content: which roofs and edges it has) and the
seed's own noise (training randomness). The pooled estimate, the mean over n scenes of each
scene's mean over m seeds, has the variance

    V(n, m) = var_scene / n + var_seed / (n m).                                       (1)

**Power.** A two-sided test at alpha = 1 - level detects a true difference delta with
probability

    power = Phi(|delta| / sqrt(V) - z_{1 - alpha/2})                                   (2)

(normal approximation, the far tail ignored), so 80 % power needs |delta| >=
(z_{1-alpha/2} + z_power) sqrt(V), i.e. with m seeds per scene

    n(m) = ceil((z_{1-alpha/2} + z_power)^2 (var_scene + var_seed / m) / delta^2)       (3)

scenes. It is the minimum-detectable-effect formula of :func:`metrics.paired.detectable_change`
solved for the design instead of read off the replicates; with under about ten scenes a t test
on the scene means (n - 1 degrees of freedom) would need one or two scenes more.

**Variance components** (method of moments, one-way nested ANOVA): ``var_seed`` is the pooled
within-scene variance, sum_s sum_k (d_sk - mean_s)^2 / sum_s (m_s - 1) over the scenes with at
least two seeds; ``var_scene = max(0, S^2 - var_seed * mean_s(1 / m_s))`` with S^2 the sample
variance (ddof 1) of the scene means, whose expectation is var_scene + var_seed / m in a
balanced design. Both need replication at their level: two scenes, and a scene with two seeds.

Cells play no part here: a run's difference is over the whole scene, and what varies between
scenes of one style (their content) is the scene level. The bootstrap's blocks stand in for
that level within one scene; a design needs it measured between scenes.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

from metrics.errors import EvaluationError
from metrics.paired import DEFAULT_POWER, power_quantiles

# the relative differences (of the baseline's metric) a design is sized for: the paper claims
# HLC-GS about 10 % below EOGS; 5 % is the smallest gain worth a claim
RELATIVE_DIFFERENCES = (0.05, 0.10)


@dataclass(frozen=True)
class VarianceComponents:
    """``scene_var`` and ``seed_var`` of eq. (1), estimated from ``scenes`` scenes of
    ``seeds_min``-``seeds_max`` seeds."""

    scene_var: float
    seed_var: float
    scenes: int
    seeds_min: int
    seeds_max: int

    def variance(self, scenes: int, seeds: int) -> float:
        """Eq. (1): the variance of the pooled mean over ``scenes`` scenes of ``seeds``
        seeds each."""
        return self.scene_var / scenes + self.seed_var / (scenes * seeds)


def variance_components(runs: Mapping[str, Sequence[float]]) -> VarianceComponents:
    """The components of eq. (1) from ``runs``: scene -> its runs' differences, one per seed
    (a :class:`metrics.paired.Difference`'s ``runs`` of each scene). One-line
    :class:`EvaluationError` without two scenes or without a scene of two seeds."""
    per = {s: np.asarray([float(x) for x in v], np.float64) for s, v in runs.items()}
    per = {s: v[np.isfinite(v)] for s, v in per.items()}
    per = {s: v for s, v in per.items() if v.size}
    if len(per) < 2:
        raise EvaluationError(f"variance components: {len(per)} scene(s) with a difference; "
                              "the scene level needs at least 2")
    within = [v for v in per.values() if v.size > 1]
    if not within:
        raise EvaluationError("variance components: no scene with 2 seeds; the seed level "
                              "needs one")
    seed_var = (sum(float(((v - v.mean()) ** 2).sum()) for v in within)
                / sum(v.size - 1 for v in within))
    means = np.array([v.mean() for v in per.values()])
    inv_m = float(np.mean([1.0 / v.size for v in per.values()]))
    scene_var = max(0.0, float(np.var(means, ddof=1)) - seed_var * inv_m)
    sizes = [v.size for v in per.values()]
    return VarianceComponents(scene_var, seed_var, len(per), min(sizes), max(sizes))


def _check(delta: float, scenes: int | None = None, seeds: int = 1) -> None:
    if not (math.isfinite(delta) and delta != 0):
        raise EvaluationError(f"design: the difference to detect must be finite and non-zero, "
                              f"got {delta}")
    if seeds < 1 or (scenes is not None and scenes < 1):
        raise EvaluationError(f"design: needs at least 1 scene and 1 seed, got {scenes} "
                              f"scene(s), {seeds} seed(s)")


def power_of(vc: VarianceComponents, delta: float, scenes: int, seeds: int,
             level: float = 0.95) -> float:
    """Eq. (2): the probability that ``scenes`` x ``seeds`` runs detect ``delta`` (two-sided,
    ``1 - level``)."""
    _check(delta, scenes, seeds)
    z_level, _ = power_quantiles(level)
    sd = math.sqrt(vc.variance(scenes, seeds))
    if sd == 0.0:
        return 1.0
    return NormalDist().cdf(abs(delta) / sd - z_level)


def scenes_needed(vc: VarianceComponents, delta: float, seeds: int, level: float = 0.95,
                  power: float = DEFAULT_POWER) -> int:
    """Eq. (3): the fewest scenes of ``seeds`` seeds each that detect ``delta`` with
    probability ``power`` (two-sided, ``1 - level``); at least 1."""
    _check(delta, None, seeds)
    z_level, z_power = power_quantiles(level, power)
    need = (z_level + z_power) ** 2 * (vc.scene_var + vc.seed_var / seeds) / delta ** 2
    # a hair below an integer is that integer (floating point), not one scene more
    return max(1, math.ceil(need - 1e-9))


@dataclass(frozen=True)
class Design:
    """``scenes`` x ``seeds`` runs detect ``delta`` (``relative`` x the baseline) with the
    asked power."""

    relative: float
    delta: float
    seeds: int
    scenes: int


def designs(vc: VarianceComponents, baseline: float, seeds: Sequence[int] = (2, 3),
            relative: Sequence[float] = RELATIVE_DIFFERENCES, level: float = 0.95,
            power: float = DEFAULT_POWER) -> list[Design]:
    """For each relative difference (of ``baseline``, e.g. EOGS's MAE) and each seed count:
    the scenes it needs (eq. 3)."""
    if not (math.isfinite(baseline) and baseline != 0):
        raise EvaluationError(f"design: the baseline must be finite and non-zero, got {baseline}")
    return [Design(r, r * abs(baseline), m, scenes_needed(vc, r * abs(baseline), m, level, power))
            for r in relative for m in seeds]


__all__ = ["VarianceComponents", "variance_components", "power_of", "scenes_needed", "Design",
           "designs", "RELATIVE_DIFFERENCES"]
