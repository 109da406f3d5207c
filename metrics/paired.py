"""Paired comparison of two methods' error maps with a bootstrap over seeds and spatial blocks.

Input, per AOI: one ``(baseline_error, candidate_error)`` pair per training seed, both signed
error maps on the AOI's truth grid (``Evaluation.error``: NaN outside the evaluated cells). The
same seed trained both methods, so the pair is the unit of pairing.

* **Cells**: per seed, the strict common mask (cells finite in both maps).
* **Difference**: ``metric(candidate) - metric(baseline)`` over those cells, for MAE, RMSE and
  PAG_tau (:mod:`metrics.scores`); per AOI the mean over seeds; pooled, the mean over AOIs.
  Negative is better for MAE / RMSE, positive for PAG.
* **Interval**: a percentile bootstrap. Cells are spatially correlated, so they are resampled
  in square blocks (``block`` x ``block`` cells, tiled from the grid's corner; edge blocks are
  smaller). One replicate of an AOI draws the seeds with replacement and, independently, the
  blocks with replacement, and evaluates every drawn seed on the drawn blocks: the same blocks
  for both methods and for every seed (a crossed, "pigeonhole" bootstrap over the two sources
  of variation, training randomness and scene content; it errs on the wide side). The pooled
  replicate is the mean over AOIs of the AOIs' replicates, each AOI resampled on its own.
* **Sign**: the share of seeds (pooled: of (AOI, seed) runs) whose own difference has the sign
  of the estimate.
* **Reproducible**: each AOI's draws come from ``SeedSequence([rng_seed, crc32(AOI name)])``,
  so an AOI's interval does not depend on which other AOIs are compared.

Every metric is a ratio of per-block sums (count, sum |e|, sum e^2, count |e| <= tau), so a
replicate is a weighted sum of the blocks' sums with the draw counts as weights.
A block is in the population when it holds a common cell in at least one seed; a replicate in
which a seed's drawn blocks hold none of its cells leaves that seed out of the replicate's mean.
"""
from __future__ import annotations

import math
import warnings
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from metrics.errors import EvaluationError
from metrics.scores import pag_key

METRICS = ("mae", "rmse", "pag_2.5", "pag_7.5")
DEFAULT_BLOCK = 16
DEFAULT_BOOT = 2000
DEFAULT_RNG_SEED = 0
CHUNK_DRAWS = 1 << 18  # block draws per resampling pass (a few MiB of temporaries)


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


@dataclass(frozen=True)
class Difference:
    """``candidate - baseline`` of one metric, with its bootstrap interval."""

    metric: str
    estimate: float
    lo: float
    hi: float
    runs: tuple[float, ...]  # each seed's (pooled: each (AOI, seed) run's) own difference
    level: float = 0.95
    baseline: float = math.nan  # the baseline's metric on the same cells (mean like estimate)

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


@dataclass
class PairedComparison:
    """Per AOI and pooled differences, metric -> :class:`Difference`."""

    per_aoi: dict[str, dict[str, Difference]]
    pooled: dict[str, Difference]
    seeds: dict[str, int]  # AOI -> number of seed pairs
    block: int
    n_boot: int
    rng_seed: int
    level: float
    metrics: tuple[str, ...] = field(default=METRICS)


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
    values [S, M]) of one AOI."""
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
    return per_seed, reps, base


def _interval(reps: np.ndarray, level: float) -> tuple[float, float]:
    r = reps[np.isfinite(reps)]
    if r.size == 0:
        return math.nan, math.nan
    alpha = 1.0 - level
    lo, hi = np.quantile(r, [alpha / 2, 1.0 - alpha / 2])
    return float(lo), float(hi)


def paired_bootstrap(pairs: Mapping[str, Sequence[tuple[np.ndarray, np.ndarray]]],
                     metrics: Sequence[str] = METRICS, block: int = DEFAULT_BLOCK,
                     n_boot: int = DEFAULT_BOOT, level: float = 0.95,
                     rng_seed: int = DEFAULT_RNG_SEED) -> PairedComparison:
    """``candidate - baseline`` per AOI and pooled, with ``level`` percentile intervals (see the
    module docstring). ``pairs``: AOI -> [(baseline_error, candidate_error), one per seed]."""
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
    per_aoi, seeds, all_reps, all_runs = {}, {}, [], []
    for aoi, aoi_pairs in pairs.items():
        checked = _check_pairs(aoi, aoi_pairs)
        per_seed, reps, base = _aoi_bootstrap(aoi, checked, metrics, taus, int(block),
                                              int(n_boot), int(rng_seed))
        est, ref = per_seed.mean(axis=0), base.mean(axis=0)
        per_aoi[aoi] = {m: Difference(m, float(est[j]), *_interval(reps[:, j], level),
                                      tuple(float(x) for x in per_seed[:, j]), level,
                                      float(ref[j]))
                        for j, m in enumerate(metrics)}
        seeds[aoi] = len(checked)
        all_reps.append(reps)
        all_runs.append(per_seed)
    pooled_reps = np.mean(np.stack(all_reps), axis=0)  # [B, M]: mean over AOIs
    runs = np.concatenate(all_runs)
    pooled = {}
    for j, m in enumerate(metrics):
        est = float(np.mean([per_aoi[a][m].estimate for a in per_aoi]))
        ref = float(np.mean([per_aoi[a][m].baseline for a in per_aoi]))
        pooled[m] = Difference(m, est, *_interval(pooled_reps[:, j], level),
                               tuple(float(x) for x in runs[:, j]), level, ref)
    return PairedComparison(per_aoi, pooled, seeds, int(block), int(n_boot), int(rng_seed),
                            level, metrics)


__all__ = ["Difference", "PairedComparison", "paired_bootstrap", "block_sums", "METRICS",
           "DEFAULT_BLOCK", "DEFAULT_BOOT", "DEFAULT_RNG_SEED", "higher_is_better"]
