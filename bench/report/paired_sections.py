"""The report's paired-statistics sections: paired comparisons of every method pair the report
compares, the claim check (does HLC-GS beat EOGS?) with its block-size sensitivity, the readout
decomposition and the error near truth height edges. Built from run records and their error
maps only, like every section (:mod:`bench.report.sections`); each builder takes ``(sel,
cache)`` and returns a list of :class:`~bench.report.tables.Table` (numbers: the estimate and
the interval's ends as columns) and note strings. :data:`PAIRED_SECTIONS` is what the report adds (``bench.report.document``).

Differences are ``candidate - baseline`` from :func:`metrics.paired.paired_bootstrap`: per AOI
(scene) and seed on the strict common mask, the mean over seeds; per style (``STYLE@N`` AOIs,
:mod:`metrics.scenes`) the mean over its scenes, pooled the mean over all scenes; each with a
95 % interval from a hierarchical paired bootstrap over scenes, seeds and blocks of cells, and
the replicates it had. A verdict needs :data:`MIN_SCENES` scenes and :data:`MIN_SEEDS` seeds in
every scene; with fewer the claim check says so instead of naming a winner.
"""
from __future__ import annotations

import math

import numpy as np

from bench.report.maps import RasterCache
from bench.report.method_names import display_name
from bench.report.runs import Selection
from bench.report.scene_groups import groups_note, scene_groups
from bench.report.tables import Col, Table, fmt
from metrics.paired import DEFAULT_POWER, detectable_change, power_quantiles

# (candidate, baseline): every pair the report's tables compare -- HLC-GS over EOGS; removing
# RM, DRC, SLS; the dispersion baseline and the post-hoc replacement over EOGS; the eq. 1
# readout on EOGS and on HLC-GS; HLC-GS over EOGS with the eq. 1 readout for both; the
# post-hoc replacement on HLC-GS (a control) over HLC-GS
PAIRS = (("hlcgs", "eogs"), ("hlcgs-no-rm", "hlcgs"), ("hlcgs-no-drc", "hlcgs"),
         ("hlcgs-no-sls", "hlcgs"), ("dispersion-reg", "eogs"), ("eogs-replacement", "eogs"),
         ("eogs-eq1", "eogs"), ("hlcgs-eq1", "hlcgs"), ("hlcgs-eq1", "eogs-eq1"),
         ("hlcgs-replacement", "hlcgs"))
# rows of the readout decomposition: (what changes, candidate, baseline); a row's label is
# "what: candidate - baseline" in display names
READOUT_ROWS = (("Readout on EOGS", "eogs-eq1", "eogs"),
                ("Readout on HLC-GS", "hlcgs-eq1", "hlcgs"),
                ("HLC terms, blended readout", "hlcgs", "eogs"),
                ("HLC terms, eq. 1 readout", "hlcgs-eq1", "eogs-eq1"),
                ("Both", "hlcgs-eq1", "eogs"))
METRICS = (("mae", "ΔMAE (m)", 2), ("rmse", "ΔRMSE (m)", 2),
           ("pag_2.5", "ΔPAG_2.5 (pts)", 1), ("pag_7.5", "ΔPAG_7.5 (pts)", 1))
EDGE_K, EDGE_STEP_M = 2, 2.0
# a verdict ("HLC-GS beats EOGS") needs this many scenes and this many seeds in every scene
MIN_SCENES, MIN_SEEDS = 3, 2
BLOCK_SIZES = (16, 32, 48)  # cells per block side in the block-size sensitivity table


def paired_errors(sel: Selection, cache: RasterCache, candidate: str, baseline: str,
                  left_out: list | None = None) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """AOI -> [(baseline error, candidate error)] for every seed both ran with error maps; a
    seed whose two maps cannot be paired (another shape, no common cell) is named in
    ``left_out``."""
    out = {}
    aois = sorted(set(sel.by_aoi(candidate)) & set(sel.by_aoi(baseline)))
    for aoi in aois:
        pairs = []
        for seed, (b, c) in sel.pairs([baseline, candidate], aoi):
            eb, ec = cache.error(b), cache.error(c)
            if eb is None or ec is None:
                continue
            if eb.shape != ec.shape or not (np.isfinite(eb) & np.isfinite(ec)).any():
                if left_out is not None:
                    left_out.append(f"{display_name(candidate)} vs {display_name(baseline)} on "
                                    f"{aoi} seed {seed} (error maps "
                                    f"{eb.shape} / {ec.shape} share no cell)")
                continue
            pairs.append((eb, ec))
        if pairs:
            out[aoi] = pairs
    return out


def compare(sel: Selection, cache: RasterCache, candidate: str, baseline: str,
            left_out: list | None = None, **kw):
    """:class:`metrics.paired.PairedComparison` of ``candidate - baseline``, or None when the
    two share no AOI and seed with error maps (``kw``: block, n_boot, rng_seed, level)."""
    from metrics.paired import paired_bootstrap

    pairs = paired_errors(sel, cache, candidate, baseline, left_out)
    return paired_bootstrap(pairs, **kw) if pairs else None


def _groups_note(t, aois, per_scene: bool) -> None:
    styled = groups_note(aois, per_scene)
    if styled:
        t.notes.append(styled)


def _left_out_note(t, left_out: list) -> None:
    if left_out:
        t.notes.append("Left out: " + "; ".join(left_out) + ".")


def interval_text(d, digits: int = 2) -> str:
    """``estimate [lo, hi] k/n`` (k of n seeds with the estimate's sign), for one-line messages."""
    return (f"{fmt(d.estimate, digits)} [{fmt(d.lo, digits)}, {fmt(d.hi, digits)}] "
            f"{d.sign_count}/{len(d.runs)}")


def _interval_cols(group: str, digits: int = 2) -> list[Col]:
    return [Col("Δ", group, digits), Col("2.5 %", group, digits), Col("97.5 %", group, digits),
            Col("sign", group, None)]


def _interval_values(d) -> list:
    return [d.estimate, d.lo, d.hi, f"{d.sign_count}/{len(d.runs)}"]


def _replicate_cols() -> list[Col]:
    return [Col("Scenes", digits=0), Col("Seeds", digits=None), Col("Blocks", digits=0)]


def _replicate_values(d) -> list:
    r = d.replicates
    seeds = str(r.seeds_min) if r.seeds_min == r.seeds_max else f"{r.seeds_min}-{r.seeds_max}"
    return [r.scenes, seeds, r.blocks]


def comparison_rows(res, per_scene: bool = False) -> list[tuple[str, dict]]:
    """(label, metric -> Difference) of a comparison's rows, styles in name order: a style of
    several scenes one row (``style STYLE``, its scenes' interval), a style of one scene that
    scene's row (:func:`bench.report.scene_groups.scene_groups`); with ``per_scene`` every
    scene's row and then each style of several scenes; Pooled last when there is more than one
    scene."""
    rows = [(g.label, res.per_style[g.style] if g.is_style else res.per_aoi[g.scenes[0]])
            for g in scene_groups(res.per_aoi, per_scene)]
    if per_scene:
        rows += [(g.label, res.per_style[g.style]) for g in scene_groups(res.per_aoi)
                 if g.is_style]
    if len(res.per_aoi) > 1:
        rows.append(("Pooled", res.pooled))
    return rows


def _settings_note(res) -> str:
    return (f"Δ = candidate - baseline per scene (AOI) and seed on the strict common mask, mean "
            "over seeds; style STYLE = mean over its scenes (STYLE, STYLE@N); Pooled = mean over "
            f"all scenes. 2.5 % / 97.5 %: the {100 * res.level:g} % hierarchical paired "
            "bootstrap interval: scenes with replacement, then each drawn scene's seeds, then "
            f"its {res.block} x {res.block}-cell blocks ({res.n_boot} resamples, RNG seed "
            f"{res.rng_seed}; blocks drawn once per scene for all its seeds); it excludes 0 "
            "where both ends have one sign. sign k/n: runs whose own Δ has the sign of the "
            "mean. Scenes, Seeds (per scene, min-max), Blocks (summed over the scenes): what "
            "the interval was resampled from.")


def paired_tables(sel: Selection, cache: RasterCache, per_scene: bool = False) -> list:
    """One row per compared pair and AOI or style (:func:`comparison_rows`), and a Pooled row
    per pair."""
    cols = ([Col("Candidate", digits=None), Col("Baseline", digits=None), Col("AOI", digits=None),
             Col("Runs", digits=0)] + _replicate_cols()
            + [c for key, label, digits in METRICS for c in _interval_cols(label, digits)])
    rows, blocks, missing, left_out, last, aois = [], [], [], [], None, set()
    for cand, base in PAIRS:
        res = compare(sel, cache, cand, base, left_out)
        if res is None:
            missing.append(f"{display_name(cand)} vs {display_name(base)}")
            continue
        last = res
        aois |= set(res.per_aoi)
        blocks.append(len(rows))
        for aoi, diffs in comparison_rows(res, per_scene):
            d = diffs[METRICS[0][0]]
            rows.append([display_name(cand), display_name(base), aoi, len(d.runs)]
                        + _replicate_values(d)
                        + [v for key, _, _ in METRICS for v in _interval_values(diffs[key])])
    if last is None:
        return ["Paired comparisons: omitted — no compared pair (e.g. hlcgs and eogs) shares an "
                "AOI and seed with error maps"]
    t = Table.build("Paired differences (candidate - baseline)", "paired_differences", cols,
                    rows, blocks=blocks, wide=True)
    t.notes.append(_settings_note(last))
    _groups_note(t, aois, per_scene)
    if missing:
        t.notes.append(f"Not run together: {', '.join(missing)}.")
    _left_out_note(t, left_out)
    return [t]


def enough_replicates(d) -> bool:
    """At least :data:`MIN_SCENES` scenes and :data:`MIN_SEEDS` seeds in every scene."""
    r = d.replicates
    return r is not None and r.scenes >= MIN_SCENES and r.seeds_min >= MIN_SEEDS


def verdict(d) -> str:
    """The claim check's words for ``hlcgs - eogs``: a winner only when the interval excludes 0
    and the comparison had enough replicates; the interval is shown either way."""
    if not enough_replicates(d):
        r = d.replicates
        return ("not enough replicates ("
                + ("counts unknown" if r is None else r.scenes_seeds_text()) + ")")
    if d.improves:
        return "HLC-GS beats EOGS"
    if d.worsens:
        return "EOGS beats HLC-GS"
    return "no difference shown (interval contains 0)"


def power_text(d, power: float = DEFAULT_POWER) -> str:
    """The power line under the claim table: the smallest relative MAE change the design
    detects (:func:`metrics.paired.detectable_change`), with the numbers of its formula."""
    alpha = 1.0 - d.level
    za, zp = power_quantiles(d.level, power)
    rel = detectable_change(d, power) / d.baseline if d.baseline else float("nan")
    return (f"Power: the smallest relative MAE change this design detects with "
            f"{100 * power:g} % power (two-sided {100 * alpha:g} %) is {100 * rel:.1f} % of "
            f"EOGS's MAE: (z_{1 - alpha / 2:g} + z_{power:g}) x sd / EOGS MAE = ({za:.3f} + "
            f"{zp:.3f}) x {d.sd:.3g} m / {d.baseline:.3g} m, sd = the standard deviation of the "
            f"ΔMAE bootstrap replicates ({d.replicates.text()}).")


def design_text(res, power: float = DEFAULT_POWER) -> str:
    """The design line under the claim table: how many scenes (at :data:`MIN_SEEDS` and one
    more seed per scene) a 5 % and a 10 % MAE difference (of EOGS's pooled MAE) need for
    ``power`` at the comparison's level, from the scene-level and seed-level variance of the
    runs' own ΔMAE (:mod:`metrics.power`), and the power of the runs at hand."""
    from metrics.errors import EvaluationError
    from metrics.power import designs, power_of, variance_components

    pooled = res.pooled["mae"]
    try:
        vc = variance_components({a: diffs["mae"].runs for a, diffs in res.per_aoi.items()})
    except EvaluationError as exc:
        return f"Design: not estimable from these runs ({exc})."
    from metrics.paired import Replicates

    alpha = 1.0 - res.level
    plans = designs(vc, pooled.baseline, seeds=(MIN_SEEDS, MIN_SEEDS + 1), level=res.level,
                    power=power)
    needs = []
    for r in sorted({p.relative for p in plans}, reverse=True):
        ps = [p for p in plans if p.relative == r]
        needs.append(f"a {100 * r:g} % difference ({ps[0].delta:.3g} m) needs "
                     + " or ".join(f"{p.scenes} scene{'s' * (p.scenes != 1)} at {p.seeds} seeds"
                                   for p in ps))
    n, m = vc.scenes, vc.seeds_min
    have = [f"{100 * power_of(vc, p.delta, n, m, res.level):.0f} % for {100 * p.relative:g} %"
            for p in plans if p.seeds == MIN_SEEDS]
    counts = Replicates(vc.scenes, vc.seeds_min, vc.seeds_max, 0).scenes_seeds_text()
    return (f"Design for {100 * power:g} % power (two-sided {100 * alpha:g} %, metrics/power.py): "
            f"these runs' ΔMAE varies by sd {math.sqrt(vc.scene_var):.3g} m between scenes and "
            f"{math.sqrt(vc.seed_var):.3g} m between seeds ({counts}); " + "; ".join(needs)
            + f"; a verdict also needs at least {MIN_SCENES} scenes of {MIN_SEEDS} seeds. These "
            f"runs ({n} scenes x {m} seeds) have a power of " + " and ".join(have) + ".")


def claim_check(sel: Selection, cache: RasterCache, per_scene: bool = False) -> list:
    """One line per style of several scenes, scene of a style of its own (``per_scene``: per
    scene, then per style; :func:`comparison_rows`) and pooled: does HLC-GS beat EOGS in MAE
    with the interval excluding 0 and enough replicates? The power line is of the last row."""
    left_out = []
    res = compare(sel, cache, "hlcgs", "eogs", left_out)
    if res is None:
        return ["Claim check: omitted — needs hlcgs and eogs runs on the same AOI and seed"]
    per = [(label, diffs["mae"]) for label, diffs in comparison_rows(res, per_scene)]
    cols = ([Col("AOI", digits=None), Col("Verdict", digits=None)] + _replicate_cols()
            + _interval_cols("ΔMAE (m)") + [Col("EOGS MAE (m)"), Col("Relative (%)", digits=1)])
    rows = [[aoi, verdict(d)] + _replicate_values(d) + _interval_values(d)
            + [d.baseline, 100 * d.relative] for aoi, d in per]
    t = Table.build("Claim check: does HLC-GS beat EOGS (MAE, strict common mask)?",
                    "claim_check", cols, rows)
    t.notes.append(_settings_note(res) + " Relative = ΔMAE / EOGS MAE on the same cells; the "
                   "paper's claim is HLC-GS at least 10 % below EOGS. A verdict needs "
                   f"{MIN_SCENES} scenes and {MIN_SEEDS} seeds in every scene; with fewer the "
                   "row says \"not enough replicates\".")
    t.notes.append(power_text(per[-1][1]))
    t.notes.append(design_text(res))
    _groups_note(t, res.per_aoi, per_scene)
    _left_out_note(t, left_out)
    return [t]


def block_size_table(sel: Selection, cache: RasterCache) -> list:
    """The pooled ΔMAE of HLC-GS over EOGS with blocks of each of :data:`BLOCK_SIZES` cells:
    how much the interval depends on the block size."""
    rows, last = [], None
    for b in BLOCK_SIZES:
        res = compare(sel, cache, "hlcgs", "eogs", metrics=("mae",), block=b)
        if res is None:
            return ["Block-size sensitivity: omitted — needs hlcgs and eogs runs on the same AOI "
                    "and seed"]
        d, last = res.pooled["mae"], res
        rows.append([b, d.replicates.scenes, d.replicates.blocks, d.estimate, d.lo, d.hi, d.sd,
                     verdict(d)])
    cols = [Col("Block (cells)", digits=0), Col("Scenes", digits=0), Col("Blocks", digits=0),
            Col("Δ", "ΔMAE (m)"), Col("2.5 %", "ΔMAE (m)"), Col("97.5 %", "ΔMAE (m)"),
            Col("sd", "ΔMAE (m)", 3), Col("Verdict", digits=None)]
    t = Table.build("Block-size sensitivity: pooled ΔMAE (HLC-GS - EOGS) by block size",
                    "block_sensitivity", cols, rows)
    t.notes.append(f"The claim check's pooled interval ({100 * last.level:g} %, {last.n_boot} "
                   f"resamples, RNG seed {last.rng_seed}) with square blocks of each side (at "
                   "0.5 m cells 16 / 32 / 48 cells are 8 / 16 / 24 m); Blocks: summed over the "
                   "scenes. Errors correlate along building edges tens of metres long, so an "
                   "interval that widens with the block size was too narrow at the small one.")
    return [t]


def _readout_cell(res, block, aois):
    """The ΔMAE of one readout change in one column block: Pooled only when the change ran on
    every AOI, a style only when it ran on every scene of the style."""
    if block == "Pooled":
        return res.pooled["mae"] if set(res.per_aoi) == set(aois) else None
    if block.is_style:
        ran = tuple(res.styles.get(block.style, ())) == block.scenes
        return res.per_style[block.style]["mae"] if ran else None
    return res.per_aoi.get(block.scenes[0], {}).get("mae")


def readout_table(sel: Selection, cache: RasterCache, per_scene: bool = False) -> list:
    """How much of a difference comes from the readout and how much from the HLC terms: a
    column block per scene or style (:mod:`bench.report.scene_groups`) and Pooled."""
    if not (sel.by_aoi("eogs-eq1") or sel.by_aoi("hlcgs-eq1")):
        return ["Readout decomposition: omitted — no runs of eogs-eq1 or hlcgs-eq1"]
    results = [(f"{what}: {display_name(c)} - {display_name(b)}", compare(sel, cache, c, b))
               for what, c, b in READOUT_ROWS]
    aois = sorted({a for _, r in results if r is not None for a in r.per_aoi})
    if not aois:
        return ["Readout decomposition: omitted — the readout variants share no AOI and seed "
                "with error maps with eogs / hlcgs"]
    blocks = scene_groups(aois, per_scene)
    names = [b.label for b in blocks] + (["Pooled"] if len(aois) > 1 else [])
    cols = ([Col("Change", digits=None)] + [c for g in names for c in _interval_cols(g)]
            + [Col("Replicates (pooled)", digits=None)])
    pooled = len(names) > len(blocks)
    rows, last = [], None
    for lbl, res in results:
        row = [lbl]
        for b in blocks + ["Pooled"] * pooled:
            d = None if res is None else _readout_cell(res, b, aois)
            row += [None, None, None, ""] if d is None else _interval_values(d)
        row.append("" if res is None else res.pooled["mae"].replicates.text())
        last = res or last
        rows.append(row)
    t = Table.build("Readout decomposition: ΔMAE (m) of each change", "readout_decomposition",
                    cols, rows, wide=True)
    t.notes.append(_settings_note(last) + " The blend is EOGS's readout (background altitude "
                   "composited in, no division); eq. 1 divides by the accumulated opacity. "
                   "Pooled only for changes run on every AOI, a style only for changes run on "
                   "every scene of it.")
    _groups_note(t, aois, per_scene)
    return [t]


def edge_error_tables(sel: Selection, cache: RasterCache, per_scene: bool = False) -> list:
    """Per AOI or style (:mod:`bench.report.scene_groups`) and method: the share of |error|
    within EDGE_K cells of a truth height edge."""
    from bench.report.inputs import verified_truth
    from metrics.analyses import edge_error_share

    keys = ("error_share", "cell_share", "mae_near", "mae_far")
    per_aoi: dict[str, dict[str, tuple[int, dict]]] = {}  # AOI -> method -> (runs, means)
    problems = set()
    for aoi in sel.aois():
        runs = {m: sel.by_aoi(m).get(aoi, []) for m in sel.methods}
        truth, why = verified_truth(aoi, [r for rs in runs.values() for r in rs])
        if truth is None:
            problems.add(f"{aoi}: {why}")
            continue
        for m, rs in runs.items():
            vals = []
            for r in rs:
                err = cache.error(r)
                if err is None:
                    continue
                if err.shape != truth.data.shape:
                    problems.add(f"{aoi}: {display_name(m)}'s error map {err.shape} is not on "
                                 f"the truth grid {truth.data.shape}")
                    continue
                valid = np.isfinite(err)
                if valid.any():
                    vals.append(edge_error_share(err, truth.data, valid, EDGE_K, EDGE_STEP_M))
            if vals:
                per_aoi.setdefault(aoi, {})[m] = (
                    len(vals), {k: float(np.mean([v[k] for v in vals])) for k in keys})
    rows, blocks = [], []
    groups = scene_groups(per_aoi, per_scene)
    for g in groups:
        block = []
        for m in sel.methods:
            got = [per_aoi[a][m] for a in g.scenes if m in per_aoi[a]]
            if not got or len(got) < len(g.scenes):  # a style: only with every scene
                continue
            mean = {k: float(np.mean([v[k] for _, v in got])) for k in keys}
            block.append([g.label, display_name(m), sum(n for n, _ in got),
                          100 * mean["error_share"], 100 * mean["cell_share"],
                          mean["mae_near"], mean["mae_far"]])
        if block:
            blocks.append(len(rows))
            rows += block
    if not rows:
        why = f" ({'; '.join(sorted(problems))})" if problems else ""
        return [f"Error near height edges: omitted — no run with an error map and its truth "
                f"DSM{why}"]
    cols = [Col("AOI", digits=None), Col("Method", digits=None), Col("Runs", digits=0),
            Col("Share of |error| (%)", digits=1), Col("Share of cells (%)", digits=1),
            Col("MAE near (m)"), Col("MAE far (m)")]
    t = Table.build(f"Error near height discontinuities (within {EDGE_K} cells of a truth step > "
                    f"{EDGE_STEP_M:g} m)", "edge_error", cols, rows, blocks=blocks)
    t.notes.append("Evaluated cells of each run (mean over seeds; a style: mean over its scenes, "
                   "for the methods with runs on every one). A truth edge cell differs "
                   f"from a 4-neighbour by more than {EDGE_STEP_M:g} m; near = Chebyshev "
                   f"distance <= {EDGE_K} cells. Where the share of |error| exceeds the share "
                   "of cells, the error concentrates at height discontinuities.")
    _groups_note(t, per_aoi, per_scene)
    if problems:
        t.notes.append("Left out: " + "; ".join(sorted(problems)) + ".")
    return [t]


# (key, title, builder, what it takes of bench.report.document.Inputs) of the sections this
# module adds to bench.report.document.SECTIONS
_GROUPED = ("sel", "cache", "per_scene")
PAIRED_SECTIONS = (("claim", "Claim check", claim_check, _GROUPED),
                   ("block_sensitivity", "Block-size sensitivity", block_size_table,
                    ("sel", "cache")),
                   ("paired", "Paired comparisons", paired_tables, _GROUPED),
                   ("readout", "Readout decomposition", readout_table, _GROUPED),
                   ("edge_error", "Error near height discontinuities", edge_error_tables,
                    _GROUPED))
