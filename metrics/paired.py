"""Paired comparison of two methods' error maps with a hierarchical bootstrap over scenes,
training seeds and spatial blocks.

Input, per AOI (a *scene*): one ``(baseline_error, candidate_error)`` pair per training seed,
both signed error maps on the AOI's truth grid (``Evaluation.error``: NaN outside the evaluated
cells). The same seed trained both methods, so the pair is the unit of pairing. Scenes are
grouped into *styles* by name (:mod:`metrics.scenes`: ``SYN_DOWNTOWN@3`` is data seed 3 of style
``SYN_DOWNTOWN``, a plain ``SYN_DOWNTOWN`` its data seed 0).

* **Cells**: per seed, the strict common mask (cells finite in both maps).
* **Difference**: ``metric(candidate) - metric(baseline)`` over those cells, for MAE, RMSE and
  PAG_tau (:mod:`metrics.scores`); per scene the mean over its seeds; per style the mean over
  its scenes; pooled the mean over all scenes. Negative is better for MAE / RMSE, positive for
  PAG.
* **Scene interval** (``per_aoi``): a percentile bootstrap. Cells are spatially correlated, so
  they are resampled in square blocks (``block`` x ``block`` cells, tiled from the grid's
  corner; edge blocks are smaller). One replicate of a scene draws its seeds with replacement
  and, once for the scene, its blocks with replacement, and evaluates every drawn seed on the
  drawn blocks: the same blocks for both methods and for every seed. The blocks are drawn once
  per scene, not once per seed, because a block is a piece of scene content that every seed
  reconstructs: drawing them afresh per seed would average the block-level variation over
  independent draws and narrow the interval by up to the number of seeds, although the seeds'
  errors at one place are correlated (they share the place's buildings and edges). This is a
  crossed bootstrap over the two sources of variation, training randomness and scene content;
  it errs on the wide side.
* **Style and pooled intervals** (``per_style``, ``pooled``): one replicate draws the group's
  scenes with replacement and gives every drawn scene its own scene replicate (above), drawn
  at random from that scene's ``n_boot`` replicates, independently for each drawing of a scene
  (a scene drawn twice gets two independent inner draws; the first slot of replicate ``r``
  takes the scene's replicate ``r``, so a group of one scene reproduces that scene's interval
  exactly). The replicate is the mean over the drawn scenes. Resampling at every level counts
  the within-scene noise once in the between-scene spread and once more inside: with few
  scenes the interval is therefore wide, never too narrow.
* **Pooled is over all scenes, not over styles.** The scene is the unit of replication: a
  claim is about scenes like these, and a style's mean is only as good as its scenes. A
  stratified pooled interval (scenes resampled within styles, the styles' means averaged)
  would give a style with one scene no scene-level variation at all, so the built-in suite of
  four one-scene styles would get an interval as narrow as if the styles were fixed and
  perfectly known. Resampling all scenes together lets the spread between styles count as
  spread between scenes (wider when the styles disagree). The price: a style with more data
  seeds weighs more in the pooled mean (each scene counts once).
* **Replicates**: every :class:`Difference` states what it was resampled from
  (:class:`Replicates`: scenes, seeds per scene min / max, blocks), so a reader (and the
  report's verdict) can see that three seeds on one scene are not a replication.
* **Sign**: the share of seeds (style / pooled: of (scene, seed) runs) whose own difference has
  the sign of the estimate.
* **Spread and power**: ``Difference.sd`` is the standard deviation of the finite bootstrap
  replicates; :func:`detectable_change` turns it into the smallest difference the design
  detects at a given power (see there).
* **Reproducible**: each scene's draws come from ``SeedSequence([rng_seed, crc32(scene)])``, so
  a scene's interval does not depend on which other scenes are compared; a style's scene draws
  from ``SeedSequence([rng_seed, crc32(style), 1])``, the pooled ones from
  ``SeedSequence([rng_seed, 2])`` (scenes in style, then data-seed order).

Every metric is a ratio of per-block sums (count, sum |e|, sum e^2, count |e| <= tau), so a
replicate is a weighted sum of the blocks' sums with the draw counts as weights.
A block is in the population when it holds a common cell in at least one seed; a replicate in
which a seed's drawn blocks hold none of its cells leaves that seed out of the replicate's mean
(and a scene replicate left empty so leaves that scene out of its group's replicate).
"""
from __future__ import annotations

import math
import warnings
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from statistics import NormalDist

import numpy as np

from metrics.errors import EvaluationError
from metrics.scenes import group_by_style
from metrics.scores import pag_key

METRICS = ("mae", "rmse", "pag_2.5", "pag_7.5")
DEFAULT_BLOCK = 16
DEFAULT_BOOT = 2000
DEFAULT_RNG_SEED = 0
DEFAULT_POWER = 0.8
CHUNK_DRAWS = 1 << 18  # block draws per resampling pass (a few MiB of temporaries)
STYLE_STREAM, POOLED_STREAM = 1, 2  # SeedSequence tags of the scene-level draws


def higher_is_better(metric: str) -> bool:
    return metric.startswith("pag_")


def _tau(metric: str) -> float | None:
    if metric in ("mae", "rmse"):
        return None
    if metric.startswith("pag_"):
        try:
            tau = float(metric[4:])
        except ValueError:
            tau = math.nan
        if math.isfinite(tau) and tau >= 0 and pag_key(tau) == metric:
            return tau
    raise EvaluationError(f"paired comparison: unknown metric {metric!r} (mae, rmse or "
                          "pag_<tau>, e.g. pag_2.5)")


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


@dataclass(frozen=True)
class Replicates:
    """What an interval was resampled from: ``scenes``, the fewest and most training seeds of
    one scene, and the blocks in the population summed over the scenes."""

    scenes: int
    seeds_min: int
    seeds_max: int
    blocks: int

    def seeds_text(self) -> str:
        """``"3 seeds"``, or ``"2-3 seeds"`` when the scenes have different counts."""
        if self.seeds_min == self.seeds_max:
            return _plural(self.seeds_min, "seed")
        return f"{self.seeds_min}-{self.seeds_max} seeds"

    def scenes_seeds_text(self) -> str:
        """e.g. ``"1 scene, 3 seeds"``."""
        return f"{_plural(self.scenes, 'scene')}, {self.seeds_text()}"

    def text(self) -> str:
        """e.g. ``"4 scenes, 3 seeds, 324 blocks"``."""
        return f"{self.scenes_seeds_text()}, {_plural(self.blocks, 'block')}"


@dataclass(frozen=True)
class Difference:
    """``candidate - baseline`` of one metric, with its bootstrap interval."""

    metric: str
    estimate: float
    lo: float
    hi: float
    runs: tuple[float, ...]  # each seed's (style / pooled: each (scene, seed) run's) difference
    level: float = 0.95
    baseline: float = math.nan  # the baseline's metric on the same cells (mean like estimate)
    sd: float = math.nan  # standard deviation of the bootstrap replicates
    replicates: Replicates | None = None

    @property
    def relative(self) -> float:
        """``estimate / baseline`` (NaN for a zero baseline)."""
        return self.estimate / self.baseline if self.baseline else math.nan

    @property
    def higher_better(self) -> bool:
        return higher_is_better(self.metric)

    @property
    def excludes_zero(self) -> bool:
        return self.lo > 0.0 or self.hi < 0.0

    @property
    def improves(self) -> bool:
        """The candidate is better and the interval excludes 0."""
        return self.excludes_zero and ((self.estimate > 0) if self.higher_better
                                       else (self.estimate < 0))

    @property
    def worsens(self) -> bool:
        return self.excludes_zero and not self.improves

    @property
    def sign_count(self) -> int:
        """Runs whose own difference has the estimate's sign (0 counts as its own sign)."""
        s = np.sign(self.estimate)
        return int(sum(1 for d in self.runs if np.sign(d) == s))

    @property
    def sign_share(self) -> float:
        return self.sign_count / len(self.runs) if self.runs else math.nan


def detectable_change(d: Difference, power: float = DEFAULT_POWER) -> float:
    """The smallest ``|candidate - baseline|`` that this design detects with probability
    ``power`` in a two-sided test at ``1 - d.level`` (95 %: 5 %):

        (z_{1 - (1 - level) / 2} + z_power) x d.sd

    with ``z_p`` the standard normal quantile (95 % and 80 %: (1.960 + 0.842) x sd) and ``d.sd``
    the standard deviation of ``d``'s bootstrap replicates, taken as the standard error of the
    estimate. Divide by ``d.baseline`` for the relative change. It is the usual normal-theory
    minimum detectable effect; the observed replicates stand in for the design's variance, so
    it describes this many scenes, seeds and blocks, not a planned experiment."""
    z_level, z_power = power_quantiles(d.level, power)
    return (z_level + z_power) * d.sd


def power_quantiles(level: float, power: float = DEFAULT_POWER) -> tuple[float, float]:
    """``(z_{1 - (1 - level) / 2}, z_power)`` of :func:`detectable_change`'s formula."""
    if not 0.0 < power < 1.0:
        raise EvaluationError(f"detectable change: power must be in (0, 1), got {power}")
    if not 0.0 < level < 1.0:
        raise EvaluationError(f"detectable change: level must be in (0, 1), got {level}")
    z = NormalDist()
    return z.inv_cdf(1.0 - (1.0 - level) / 2.0), z.inv_cdf(power)


@dataclass
class PairedComparison:
    """Per scene (``per_aoi``), per style and pooled differences, metric ->
    :class:`Difference`; ``styles``: style -> its scenes."""

    per_aoi: dict[str, dict[str, Difference]]
    pooled: dict[str, Difference]
    seeds: dict[str, int]  # AOI -> number of seed pairs
    block: int
    n_boot: int
    rng_seed: int
    level: float
    metrics: tuple[str, ...] = field(default=METRICS)
    per_style: dict[str, dict[str, Difference]] = field(default_factory=dict)
    styles: dict[str, list[str]] = field(default_factory=dict)


def block_sums(error: np.ndarray, valid: np.ndarray, block: int,
               taus: Sequence[float]) -> np.ndarray:
    """Per block of ``block`` x ``block`` cells (row-major over the block grid): the count of
    ``valid`` cells, sum |e|, sum e^2 and, per tau, the count of |e| <= tau; shape
    ``[n_blocks, 3 + len(taus)]``, float64."""
    e = np.asarray(error, np.float64)
    h, w = e.shape
    rows, cols = np.nonzero(valid)
    ids = (rows // block) * (-(-w // block)) + cols // block
    n_blocks = (-(-h // block)) * (-(-w // block))
    a = np.abs(e[rows, cols])
    parts = [np.ones_like(a), a, a * a] + [(a <= t).astype(np.float64) for t in taus]
    return np.stack([np.bincount(ids, weights=p, minlength=n_blocks) for p in parts], axis=1)


def _statistics(sums: np.ndarray, metrics: Sequence[str], taus: Sequence[float]) -> np.ndarray:
    """Metric values [..., n_metrics] from summed block statistics [..., 3 + len(taus)]; NaN
    where the count is 0."""
    n = sums[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = []
        for m in metrics:
            if m == "mae":
                v = sums[..., 1] / n
            elif m == "rmse":
                v = np.sqrt(sums[..., 2] / n)
            else:
                v = 100.0 * sums[..., 3 + list(taus).index(_tau(m))] / n
            out.append(np.where(n > 0, v, np.nan))
    return np.stack(out, axis=-1)


def _check_pairs(aoi: str, pairs) -> list[tuple[np.ndarray, np.ndarray]]:
    if not pairs:
        raise EvaluationError(f"paired comparison: {aoi}: no seed pair")
    out, shape = [], None
    for k, pair in enumerate(pairs):
        if len(pair) != 2:
            raise EvaluationError(f"paired comparison: {aoi}: pair #{k} is not (baseline, "
                                  "candidate)")
        b, c = (np.asarray(x, np.float64) for x in pair)
        if b.ndim != 2 or b.shape != c.shape:
            raise EvaluationError(f"paired comparison: {aoi}: pair #{k}: error maps of shapes "
                                  f"{b.shape} and {c.shape} (need the same 2-D shape)")
        if shape is not None and b.shape != shape:
            raise EvaluationError(f"paired comparison: {aoi}: pair #{k} has shape {b.shape}, "
                                  f"pair #0 {shape} (one truth grid per AOI)")
        shape = b.shape
        if not (np.isfinite(b) & np.isfinite(c)).any():
            raise EvaluationError(f"paired comparison: {aoi}: pair #{k}: no cell where both "
                                  "error maps are finite")
        out.append((b, c))
    return out


def _aoi_bootstrap(aoi: str, pairs, metrics, taus, block: int, n_boot: int, rng_seed: int):
    """(per-seed differences [S, M], replicate differences [n_boot, M], per-seed baseline
    values [S, M], blocks in the population) of one AOI."""
    sums = []  # per seed: (baseline sums, candidate sums), each [n_blocks, K]
    for b, c in pairs:
        valid = np.isfinite(b) & np.isfinite(c)
        sums.append((block_sums(b, valid, block, taus), block_sums(c, valid, block, taus)))
    sb = np.stack([s[0] for s in sums])  # [S, n_blocks, K]
    sc = np.stack([s[1] for s in sums])
    used = sb[..., 0].sum(axis=0) > 0  # blocks holding a common cell in some seed
    sb, sc = sb[:, used], sc[:, used]
    n_seeds, n_blocks = sb.shape[:2]
    base = _statistics(sb.sum(axis=1), metrics, taus)  # [S, M]
    per_seed = _statistics(sc.sum(axis=1), metrics, taus) - base
    rng = np.random.default_rng(np.random.SeedSequence([rng_seed, zlib.crc32(aoi.encode())]))
    seed_draw = rng.integers(0, n_seeds, size=(n_boot, n_seeds))
    rep_b = np.empty((n_seeds, n_boot, sb.shape[2]))  # [S, B, K] block sums of each replicate
    rep_c = np.empty_like(rep_b)
    chunk = max(1, CHUNK_DRAWS // n_blocks)  # replicates per pass: bounded temporary memory
    for b0 in range(0, n_boot, chunk):
        n = min(chunk, n_boot - b0)
        drawn = rng.integers(0, n_blocks, size=(n, n_blocks))
        weights = np.bincount((np.arange(n)[:, None] * n_blocks + drawn).ravel(),
                              minlength=n * n_blocks).reshape(n, n_blocks).astype(np.float64)
        rep_b[:, b0:b0 + n] = np.einsum("bn,snk->sbk", weights, sb)  # draw counts x block sums
        rep_c[:, b0:b0 + n] = np.einsum("bn,snk->sbk", weights, sc)
    diff = _statistics(rep_c, metrics, taus) - _statistics(rep_b, metrics, taus)  # [S, B, M]
    picked = diff[seed_draw, np.arange(n_boot)[:, None]]  # [B, S, M]
    with warnings.catch_warnings():  # an all-NaN replicate stays NaN ("mean of empty slice")
        warnings.simplefilter("ignore", RuntimeWarning)
        reps = np.nanmean(picked, axis=1)  # [B, M]
    return per_seed, reps, base, n_blocks


def _interval(reps: np.ndarray, level: float) -> tuple[float, float, float]:
    """(lo, hi, sd) of the finite replicates."""
    r = reps[np.isfinite(reps)]
    if r.size == 0:
        return math.nan, math.nan, math.nan
    alpha = 1.0 - level
    lo, hi = np.quantile(r, [alpha / 2, 1.0 - alpha / 2])
    sd = float(np.std(r, ddof=1)) if r.size > 1 else 0.0
    return float(lo), float(hi), sd


@dataclass
class _Scene:
    """One scene's bootstrap: per-seed differences [S, M], replicates [B, M], per-seed baselines
    [S, M], blocks in the population."""

    runs: np.ndarray
    reps: np.ndarray
    base: np.ndarray
    blocks: int


def _differences(metrics, est, ref, runs, reps, level, replicates) -> dict[str, Difference]:
    out = {}
    for j, m in enumerate(metrics):
        lo, hi, sd = _interval(reps[:, j], level)
        out[m] = Difference(m, float(est[j]), lo, hi, tuple(float(x) for x in runs[:, j]),
                            level, float(ref[j]), sd, replicates)
    return out


def _group(scenes: list[_Scene], metrics, level: float, n_boot: int,
           rng: np.random.Generator) -> dict[str, Difference]:
    """Differences of a group of scenes: mean over scenes, interval over scene draws each
    with its own inner replicate (see the module docstring)."""
    n = len(scenes)
    stack = np.stack([s.reps for s in scenes])  # [n, B, M]
    drawn = rng.integers(0, n, size=(n_boot, n))
    inner = rng.integers(0, n_boot, size=(n_boot, n))
    inner[:, 0] = np.arange(n_boot)  # a group of one scene keeps that scene's replicates
    with warnings.catch_warnings():  # an all-NaN replicate stays NaN ("mean of empty slice")
        warnings.simplefilter("ignore", RuntimeWarning)
        reps = np.nanmean(stack[drawn, inner], axis=1)  # [B, M]
    est = np.mean([s.runs.mean(axis=0) for s in scenes], axis=0)
    ref = np.mean([s.base.mean(axis=0) for s in scenes], axis=0)
    seeds = [len(s.runs) for s in scenes]
    counts = Replicates(n, min(seeds), max(seeds), sum(s.blocks for s in scenes))
    return _differences(metrics, est, ref, np.concatenate([s.runs for s in scenes]), reps,
                        level, counts)


def paired_bootstrap(pairs: Mapping[str, Sequence[tuple[np.ndarray, np.ndarray]]],
                     metrics: Sequence[str] = METRICS, block: int = DEFAULT_BLOCK,
                     n_boot: int = DEFAULT_BOOT, level: float = 0.95,
                     rng_seed: int = DEFAULT_RNG_SEED) -> PairedComparison:
    """``candidate - baseline`` per scene, per style and pooled, with ``level`` percentile
    intervals (see the module docstring). ``pairs``: AOI -> [(baseline_error,
    candidate_error), one per seed]; AOI names ``STYLE@N`` are grouped by style
    (:mod:`metrics.scenes`)."""
    metrics = tuple(metrics)
    if not metrics:
        raise EvaluationError("paired comparison: no metric")
    taus = sorted({t for t in (_tau(m) for m in metrics) if t is not None})
    if isinstance(block, bool) or not isinstance(block, (int, np.integer)) or block < 1:
        raise EvaluationError(f"paired comparison: block must be a whole number of cells >= 1, "
                              f"got {block!r}")
    if isinstance(n_boot, bool) or not isinstance(n_boot, (int, np.integer)) or n_boot < 1:
        raise EvaluationError(f"paired comparison: n_boot must be an integer >= 1, got {n_boot!r}")
    if not 0.0 < level < 1.0:
        raise EvaluationError(f"paired comparison: level must be in (0, 1), got {level}")
    if not pairs:
        raise EvaluationError("paired comparison: no AOI")
    styles = group_by_style(pairs)
    per_aoi, seeds, scenes = {}, {}, {}
    for aoi, aoi_pairs in pairs.items():
        checked = _check_pairs(aoi, aoi_pairs)
        scene = _Scene(*_aoi_bootstrap(aoi, checked, metrics, taus, int(block), int(n_boot),
                                       int(rng_seed)))
        n = len(checked)
        per_aoi[aoi] = _differences(metrics, scene.runs.mean(axis=0), scene.base.mean(axis=0),
                                    scene.runs, scene.reps, level,
                                    Replicates(1, n, n, scene.blocks))
        seeds[aoi] = n
        scenes[aoi] = scene
    per_style = {}
    for style, names in styles.items():
        rng = np.random.default_rng(np.random.SeedSequence(
            [int(rng_seed), zlib.crc32(style.encode()), STYLE_STREAM]))
        per_style[style] = _group([scenes[a] for a in names], metrics, level, int(n_boot), rng)
    rng = np.random.default_rng(np.random.SeedSequence([int(rng_seed), POOLED_STREAM]))
    pooled = _group([scenes[a] for names in styles.values() for a in names], metrics, level,
                    int(n_boot), rng)
    return PairedComparison(per_aoi, pooled, seeds, int(block), int(n_boot), int(rng_seed),
                            level, metrics, per_style, styles)


__all__ = ["Difference", "PairedComparison", "Replicates", "paired_bootstrap", "block_sums",
           "detectable_change", "power_quantiles", "METRICS", "DEFAULT_BLOCK", "DEFAULT_BOOT", "DEFAULT_RNG_SEED",
           "DEFAULT_POWER", "higher_is_better"]
