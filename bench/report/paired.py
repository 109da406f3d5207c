"""The report's paired-statistics sections: paired comparisons of every method pair the report
compares, the claim check (does HLC-GS beat EOGS?), the readout decomposition and the error
near truth height edges. Built from run records and their error maps only, like every section
(:mod:`bench.report.sections`); each builder takes ``(sel, cache)`` and returns a list of
:class:`~bench.report.tables.Table` and note strings. :data:`SECTIONS` is what the report adds.

Differences are ``candidate - baseline`` from :func:`metrics.paired.paired_bootstrap`: per AOI
and seed on the strict common mask, the mean over seeds, pooled as the mean over AOIs, with a
95 % interval from a paired bootstrap over seeds and blocks of cells.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.report.maps import RasterCache
from bench.report.runs import Selection
from bench.report.tables import Cell, Table, fmt

# (candidate, baseline, what the difference measures): every pair the report's tables compare
PAIRS = (("hlcgs", "eogs", "HLC-GS over EOGS"),
         ("hlcgs-no-rm", "hlcgs", "removing RM"),
         ("hlcgs-no-drc", "hlcgs", "removing DRC"),
         ("hlcgs-no-sls", "hlcgs", "removing SLS"),
         ("dispersion-reg", "eogs", "height-dispersion reg. over EOGS"),
         ("eogs-replacement", "eogs", "post-hoc replacement over EOGS"),
         ("eogs-eq1", "eogs", "eq. 1 readout on EOGS"),
         ("hlcgs-eq1", "hlcgs", "eq. 1 readout on HLC-GS"),
         ("hlcgs-eq1", "eogs-eq1", "HLC-GS over EOGS, both with the eq. 1 readout"))
# rows of the readout decomposition: (label, candidate, baseline)
READOUT_ROWS = (("Readout on EOGS (eq. 1 - blend)", "eogs-eq1", "eogs"),
                ("Readout on HLC-GS (eq. 1 - blend)", "hlcgs-eq1", "hlcgs"),
                ("HLC terms, blended readout (hlcgs - eogs)", "hlcgs", "eogs"),
                ("HLC terms, eq. 1 readout (hlcgs-eq1 - eogs-eq1)", "hlcgs-eq1", "eogs-eq1"),
                ("Both (hlcgs-eq1 - eogs)", "hlcgs-eq1", "eogs"))
METRICS = (("mae", "ΔMAE (m)", 2), ("rmse", "ΔRMSE (m)", 2), ("pag_2.5", "ΔPAG_2.5 (pts)", 1),
           ("pag_7.5", "ΔPAG_7.5 (pts)", 1))
EDGE_K, EDGE_STEP_M = 2, 2.0


def paired_errors(sel: Selection, cache: RasterCache, candidate: str, baseline: str
                  ) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """AOI -> [(baseline error, candidate error)] for every seed both ran with error maps."""
    out = {}
    aois = sorted(set(sel.by_aoi(candidate)) & set(sel.by_aoi(baseline)))
    for aoi in aois:
        pairs = []
        for _, (b, c) in sel.pairs([baseline, candidate], aoi):
            eb, ec = cache.error(b), cache.error(c)
            if eb is not None and ec is not None and eb.shape == ec.shape \
                    and (np.isfinite(eb) & np.isfinite(ec)).any():
                pairs.append((eb, ec))
        if pairs:
            out[aoi] = pairs
    return out


def compare(sel: Selection, cache: RasterCache, candidate: str, baseline: str, **kw):
    """:class:`metrics.paired.PairedComparison` of ``candidate - baseline``, or None when the
    two share no AOI and seed with error maps (``kw``: block, n_boot, rng_seed, level)."""
    from metrics.paired import paired_bootstrap

    pairs = paired_errors(sel, cache, candidate, baseline)
    return paired_bootstrap(pairs, **kw) if pairs else None


def interval_text(d, digits: int = 2) -> str:
    """``estimate [lo, hi] k/n`` (k of n seeds with the estimate's sign)."""
    return (f"{fmt(d.estimate, digits)} [{fmt(d.lo, digits)}, {fmt(d.hi, digits)}] "
            f"{d.sign_count}/{len(d.runs)}")


def _settings_note(res) -> str:
    return (f"Δ = candidate - baseline per AOI and seed on the strict common mask, mean over "
            f"seeds; Pooled = mean over AOIs. [lo, hi]: {100 * res.level:g} % paired bootstrap "
            f"interval over seeds and {res.block} x {res.block}-cell blocks ({res.n_boot} "
            f"resamples, RNG seed {res.rng_seed}); k/n: runs whose own Δ has the sign of the "
            "mean. Bold: the interval excludes 0.")


def paired_tables(sel: Selection, cache: RasterCache) -> list:
    """One row per compared pair and AOI, and a Pooled row per pair."""
    t = Table("Paired differences (candidate - baseline)", "paired_differences",
              ["Candidate", "Baseline", "AOI", "Seeds"] + [lbl for _, lbl, _ in METRICS],
              wide=True)
    missing, last = [], None
    for cand, base, _ in PAIRS:
        res = compare(sel, cache, cand, base)
        if res is None:
            missing.append(f"{cand} vs {base}")
            continue
        last = res
        t.rules.add(len(t.rows))
        rows = [(a, res.per_aoi[a], str(res.seeds[a])) for a in res.per_aoi]
        if len(rows) > 1:
            rows.append(("Pooled", res.pooled, str(sum(res.seeds.values()))))
        for aoi, diffs, n in rows:
            cells = [Cell(cand), Cell(base), Cell(aoi), Cell(n)]
            for key, _, digits in METRICS:
                d = diffs[key]
                cells.append(Cell(interval_text(d, digits), bold=d.excludes_zero))
            t.add(cells)
    if last is None:
        return ["Paired comparisons: omitted — no compared pair (e.g. hlcgs and eogs) shares an "
                "AOI and seed with error maps"]
    t.notes.append(_settings_note(last))
    if missing:
        t.notes.append(f"Not run together: {', '.join(missing)}.")
    return [t]


def claim_check(sel: Selection, cache: RasterCache) -> list:
    """One line per AOI and pooled: does HLC-GS beat EOGS in MAE with the interval excluding 0?"""
    res = compare(sel, cache, "hlcgs", "eogs")
    if res is None:
        return ["Claim check: omitted — needs hlcgs and eogs runs on the same AOI and seed"]
    t = Table("Claim check: does HLC-GS beat EOGS (MAE, strict common mask)?", "claim_check",
              ["AOI", "Verdict", "ΔMAE (m) [95 % CI] seeds", "EOGS MAE (m)", "Relative"])
    rows = [(a, res.per_aoi[a]["mae"]) for a in res.per_aoi]
    if len(rows) > 1:
        rows.append(("Pooled", res.pooled["mae"]))
    for aoi, d in rows:
        if d.improves:
            verdict = "HLC-GS beats EOGS"
        elif d.worsens:
            verdict = "EOGS beats HLC-GS"
        else:
            verdict = "no difference shown (interval contains 0)"
        t.add([aoi, Cell(verdict, bold=d.improves), interval_text(d), fmt(d.baseline),
               f"{100 * d.relative:+.1f} %" if np.isfinite(d.relative) else "–"])
    t.notes.append(_settings_note(res) + " Relative = ΔMAE / EOGS MAE on the same cells; the "
                   "paper's claim is HLC-GS at least 10 % below EOGS.")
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
    pooled = len(aois) > 1
    t = Table("Readout decomposition: ΔMAE (m) of each change", "readout_decomposition",
              ["Change"] + aois + (["Pooled"] if pooled else []), wide=len(aois) > 2)
    last = None
    for lbl, res in results:
        cells = [Cell(lbl)]
        for a in aois:
            d = None if res is None else res.per_aoi.get(a, {}).get("mae")
            cells.append(Cell("–") if d is None else Cell(interval_text(d), bold=d.excludes_zero))
        if pooled:
            whole = res is not None and set(res.per_aoi) == set(aois)
            d = res.pooled["mae"] if whole else None
            cells.append(Cell("–") if d is None else Cell(interval_text(d), bold=d.excludes_zero))
        last = res or last
        t.add(cells)
    t.notes.append(_settings_note(last) + " The blend is EOGS's readout (background altitude "
                   "composited in, no division); eq. 1 divides by the accumulated opacity. "
                   "Pooled only for changes run on every AOI.")
    return [t]


def _truth_dsm(run, cache: dict):
    """The truth DSM the run was scored against (from its data root), or a reason why not."""
    from metrics.raster_io import RasterError, read_raster
    from metrics.truth import file_digest

    root = (run.rec.get("data") or {}).get("root")
    if not root:
        return None, "no data root in the record"
    rel = f"truth/{run.aoi}/{run.aoi}_DSM.tif"
    path = Path(root) / rel
    if str(path) not in cache:
        want = ((run.rec.get("inputs") or {}).get("files") or {}).get(rel)
        try:
            if want is not None and file_digest(path) != want:
                cache[str(path)] = (None, f"{path} changed since the run")
            else:
                cache[str(path)] = (read_raster(path).data.astype(np.float64), None)
        except (OSError, RasterError):
            cache[str(path)] = (None, f"{path} not readable")
    return cache[str(path)]


def edge_error_tables(sel: Selection, cache: RasterCache) -> list:
    """Per AOI and method: the share of |error| within EDGE_K cells of a truth height edge."""
    from metrics.analyses import edge_error_share

    t = Table(f"Error near height discontinuities (within {EDGE_K} cells of a truth step > "
              f"{EDGE_STEP_M:g} m)", "edge_error", ["AOI", "Method", "Runs", "Share of |error| (%)",
                                                    "Share of cells (%)", "MAE near (m)",
                                                    "MAE far (m)"])
    truths, problems = {}, set()
    for aoi in sel.aois():
        rows = []
        for m in sel.methods:
            vals = []
            for r in sel.by_aoi(m).get(aoi, []):
                err = cache.error(r)
                if err is None:
                    continue
                truth, why = _truth_dsm(r, truths)
                if truth is None or truth.shape != err.shape:
                    problems.add(why or f"{aoi}: truth {truth.shape} vs error {err.shape}")
                    continue
                valid = np.isfinite(err)
                if valid.any():
                    vals.append(edge_error_share(err, truth, valid, EDGE_K, EDGE_STEP_M))
            if vals:
                mean = {k: float(np.mean([v[k] for v in vals])) for k in vals[0]}
                rows.append([aoi, m, str(len(vals)), fmt(100 * mean["error_share"], 1),
                             fmt(100 * mean["cell_share"], 1), fmt(mean["mae_near"]),
                             fmt(mean["mae_far"])])
        if rows:
            t.rules.add(len(t.rows))
            for row in rows:
                t.add(row)
    if not t.rows:
        why = f" ({'; '.join(sorted(problems))})" if problems else ""
        return [f"Error near height edges: omitted — no run with an error map and its truth "
                f"DSM{why}"]
    t.notes.append("Evaluated cells of each run (mean over seeds). A truth edge cell differs "
                   f"from a 4-neighbour by more than {EDGE_STEP_M:g} m; near = Chebyshev "
                   f"distance <= {EDGE_K} cells. Where the share of |error| exceeds the share "
                   "of cells, the error concentrates at height discontinuities.")
    if problems:
        t.notes.append("Left out: " + "; ".join(sorted(problems)) + ".")
    return [t]


SECTIONS = (("Claim check", claim_check), ("Paired comparisons", paired_tables),
            ("Readout decomposition", readout_table),
            ("Error near height discontinuities", edge_error_tables))
