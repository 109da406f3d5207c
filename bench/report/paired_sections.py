"""The report's paired-statistics sections: paired comparisons of every method pair the report
compares, the claim check (does HLC-GS beat EOGS?), the readout decomposition and the error
near truth height edges. Built from run records and their error maps only, like every section
(:mod:`bench.report.sections`); each builder takes ``(sel, cache)`` and returns a list of
:class:`~bench.report.tables.Table` (numbers: the estimate and the interval's ends as columns)
and note strings. :data:`PAIRED_SECTIONS` is what the report adds (``bench.report.document``).

Differences are ``candidate - baseline`` from :func:`metrics.paired.paired_bootstrap`: per AOI
and seed on the strict common mask, the mean over seeds, pooled as the mean over AOIs, with a
95 % interval from a paired bootstrap over seeds and blocks of cells.
"""
from __future__ import annotations

import numpy as np

from bench.report.maps import RasterCache
from bench.report.runs import Selection
from bench.report.tables import Col, Table, fmt

# (candidate, baseline): every pair the report's tables compare -- HLC-GS over EOGS; removing
# RM, DRC, SLS; the dispersion baseline and the post-hoc replacement over EOGS; the eq. 1
# readout on EOGS and on HLC-GS; HLC-GS over EOGS with the eq. 1 readout for both; the
# post-hoc replacement on HLC-GS (a control) over HLC-GS
PAIRS = (("hlcgs", "eogs"), ("hlcgs-no-rm", "hlcgs"), ("hlcgs-no-drc", "hlcgs"),
         ("hlcgs-no-sls", "hlcgs"), ("dispersion-reg", "eogs"), ("eogs-replacement", "eogs"),
         ("eogs-eq1", "eogs"), ("hlcgs-eq1", "hlcgs"), ("hlcgs-eq1", "eogs-eq1"),
         ("hlcgs-replacement", "hlcgs"))
# rows of the readout decomposition: (label, candidate, baseline)
READOUT_ROWS = (("Readout on EOGS (eq. 1 - blend)", "eogs-eq1", "eogs"),
                ("Readout on HLC-GS (eq. 1 - blend)", "hlcgs-eq1", "hlcgs"),
                ("HLC terms, blended readout (hlcgs - eogs)", "hlcgs", "eogs"),
                ("HLC terms, eq. 1 readout (hlcgs-eq1 - eogs-eq1)", "hlcgs-eq1", "eogs-eq1"),
                ("Both (hlcgs-eq1 - eogs)", "hlcgs-eq1", "eogs"))
METRICS = (("mae", "ΔMAE (m)", 2), ("rmse", "ΔRMSE (m)", 2),
           ("pag_2.5", "ΔPAG_2.5 (pts)", 1), ("pag_7.5", "ΔPAG_7.5 (pts)", 1))
EDGE_K, EDGE_STEP_M = 2, 2.0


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
                    left_out.append(f"{candidate} vs {baseline} on {aoi} seed {seed} (error maps "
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


def _settings_note(res) -> str:
    return (f"Δ = candidate - baseline per AOI and seed on the strict common mask, mean over "
            f"seeds; Pooled = mean over AOIs. 2.5 % / 97.5 %: the {100 * res.level:g} % paired "
            f"bootstrap interval over seeds and {res.block} x {res.block}-cell blocks "
            f"({res.n_boot} resamples, RNG seed {res.rng_seed}); it excludes 0 where both ends "
            "have one sign. sign k/n: runs whose own Δ has the sign of the mean.")


def paired_tables(sel: Selection, cache: RasterCache) -> list:
    """One row per compared pair and AOI, and a Pooled row per pair."""
    cols = ([Col("Candidate", digits=None), Col("Baseline", digits=None), Col("AOI", digits=None),
             Col("Runs", digits=0)]
            + [c for key, label, digits in METRICS for c in _interval_cols(label, digits)])
    rows, blocks, missing, left_out, last = [], [], [], [], None
    for cand, base in PAIRS:
        res = compare(sel, cache, cand, base, left_out)
        if res is None:
            missing.append(f"{cand} vs {base}")
            continue
        last = res
        blocks.append(len(rows))
        per = [(a, res.per_aoi[a], res.seeds[a]) for a in res.per_aoi]
        if len(per) > 1:
            per.append(("Pooled", res.pooled, sum(res.seeds.values())))
        for aoi, diffs, n in per:
            rows.append([cand, base, aoi, n]
                        + [v for key, _, _ in METRICS for v in _interval_values(diffs[key])])
    if last is None:
        return ["Paired comparisons: omitted — no compared pair (e.g. hlcgs and eogs) shares an "
                "AOI and seed with error maps"]
    t = Table.build("Paired differences (candidate - baseline)", "paired_differences", cols,
                    rows, blocks=blocks, wide=True)
    t.notes.append(_settings_note(last))
    if missing:
        t.notes.append(f"Not run together: {', '.join(missing)}.")
    _left_out_note(t, left_out)
    return [t]


def verdict(d) -> str:
    if d.improves:
        return "HLC-GS beats EOGS"
    if d.worsens:
        return "EOGS beats HLC-GS"
    return "no difference shown (interval contains 0)"


def claim_check(sel: Selection, cache: RasterCache) -> list:
    """One line per AOI and pooled: does HLC-GS beat EOGS in MAE with the interval excluding 0?"""
    left_out = []
    res = compare(sel, cache, "hlcgs", "eogs", left_out)
    if res is None:
        return ["Claim check: omitted — needs hlcgs and eogs runs on the same AOI and seed"]
    per = [(a, res.per_aoi[a]["mae"]) for a in res.per_aoi]
    if len(per) > 1:
        per.append(("Pooled", res.pooled["mae"]))
    cols = ([Col("AOI", digits=None), Col("Verdict", digits=None)]
            + _interval_cols("ΔMAE (m)") + [Col("EOGS MAE (m)"), Col("Relative (%)", digits=1)])
    rows = [[aoi, verdict(d)] + _interval_values(d) + [d.baseline, 100 * d.relative]
            for aoi, d in per]
    t = Table.build("Claim check: does HLC-GS beat EOGS (MAE, strict common mask)?",
                    "claim_check", cols, rows)
    t.notes.append(_settings_note(res) + " Relative = ΔMAE / EOGS MAE on the same cells; the "
                   "paper's claim is HLC-GS at least 10 % below EOGS.")
    _left_out_note(t, left_out)
    return [t]


def readout_table(sel: Selection, cache: RasterCache) -> list:
    """How much of a difference comes from the readout and how much from the HLC terms."""
    if not (sel.by_aoi("eogs-eq1") or sel.by_aoi("hlcgs-eq1")):
        return ["Readout decomposition: omitted — no runs of eogs-eq1 or hlcgs-eq1"]
    results = [(lbl, compare(sel, cache, c, b)) for lbl, c, b in READOUT_ROWS]
    aois = sorted({a for _, r in results if r is not None for a in r.per_aoi})
    if not aois:
        return ["Readout decomposition: omitted — the readout variants share no AOI and seed "
                "with error maps with eogs / hlcgs"]
    groups = aois + (["Pooled"] if len(aois) > 1 else [])
    cols = [Col("Change", digits=None)] + [c for g in groups for c in _interval_cols(g)]
    rows, last = [], None
    for lbl, res in results:
        row = [lbl]
        for g in groups:
            if res is None or (g == "Pooled" and set(res.per_aoi) != set(aois)):
                d = None
            else:
                d = res.pooled["mae"] if g == "Pooled" else res.per_aoi.get(g, {}).get("mae")
            row += [None, None, None, ""] if d is None else _interval_values(d)
        last = res or last
        rows.append(row)
    t = Table.build("Readout decomposition: ΔMAE (m) of each change", "readout_decomposition",
                    cols, rows, wide=True)
    t.notes.append(_settings_note(last) + " The blend is EOGS's readout (background altitude "
                   "composited in, no division); eq. 1 divides by the accumulated opacity. "
                   "Pooled only for changes run on every AOI.")
    return [t]


def edge_error_tables(sel: Selection, cache: RasterCache) -> list:
    """Per AOI and method: the share of |error| within EDGE_K cells of a truth height edge."""
    from bench.report.inputs import verified_truth
    from metrics.analyses import edge_error_share

    cols = [Col("AOI", digits=None), Col("Method", digits=None), Col("Runs", digits=0),
            Col("Share of |error| (%)", digits=1), Col("Share of cells (%)", digits=1),
            Col("MAE near (m)"), Col("MAE far (m)")]
    rows, blocks, problems = [], [], set()
    for aoi in sel.aois():
        runs = {m: sel.by_aoi(m).get(aoi, []) for m in sel.methods}
        truth, why = verified_truth(aoi, [r for rs in runs.values() for r in rs])
        if truth is None:
            problems.add(f"{aoi}: {why}")
            continue
        block = []
        for m, rs in runs.items():
            vals = []
            for r in rs:
                err = cache.error(r)
                if err is None:
                    continue
                if err.shape != truth.data.shape:
                    problems.add(f"{aoi}: {m}'s error map {err.shape} is not on the truth grid "
                                 f"{truth.data.shape}")
                    continue
                valid = np.isfinite(err)
                if valid.any():
                    vals.append(edge_error_share(err, truth.data, valid, EDGE_K, EDGE_STEP_M))
            if vals:
                mean = {k: float(np.mean([v[k] for v in vals])) for k in vals[0]}
                block.append([aoi, m, len(vals), 100 * mean["error_share"],
                              100 * mean["cell_share"], mean["mae_near"], mean["mae_far"]])
        if block:
            blocks.append(len(rows))
            rows += block
    if not rows:
        why = f" ({'; '.join(sorted(problems))})" if problems else ""
        return [f"Error near height edges: omitted — no run with an error map and its truth "
                f"DSM{why}"]
    t = Table.build(f"Error near height discontinuities (within {EDGE_K} cells of a truth step > "
                    f"{EDGE_STEP_M:g} m)", "edge_error", cols, rows, blocks=blocks)
    t.notes.append("Evaluated cells of each run (mean over seeds). A truth edge cell differs "
                   f"from a 4-neighbour by more than {EDGE_STEP_M:g} m; near = Chebyshev "
                   f"distance <= {EDGE_K} cells. Where the share of |error| exceeds the share "
                   "of cells, the error concentrates at height discontinuities.")
    if problems:
        t.notes.append("Left out: " + "; ".join(sorted(problems)) + ".")
    return [t]


# (key, title, builder) of the sections this module adds to bench.report.document.SECTIONS
PAIRED_SECTIONS = (("claim", "Claim check", claim_check),
                   ("paired", "Paired comparisons", paired_tables),
                   ("readout", "Readout decomposition", readout_table),
                   ("edge_error", "Error near height discontinuities", edge_error_tables))
