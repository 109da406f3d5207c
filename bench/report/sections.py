"""The report's sections, each built only from run records (and the rasters they name).

Every builder takes a :class:`~bench.report.runs.Selection` (and a raster cache) and returns a
list of :class:`~bench.report.tables.Table` (each a DataFrame built once) and note strings; a
section whose runs are missing returns a single one-line note saying what it needs. The report's
list of sections is :data:`bench.report.document.SECTIONS`. Tables follow the HLC-GS paper
(section 4-5):
``tab:dsm_results_*``, ``tab:ablation``, ``tab:replacement``, ``tab:dispersion_regularization``,
``tab:runtime``, ``tab:threshold_sensitivity`` / ``tab:weight_sensitivity``,
``tab:confidence_accuracy``, ``tab:error_quartile``, the pre-HLC risk localisation and
``tab:local_roi``.
"""
from __future__ import annotations

import json
import math

import numpy as np

from bench.report.maps import RasterCache, common_valid
from bench.report.method_names import display_name, method_sort_key
from bench.report.runs import GROUP_ORDER, Selection, aoi_group, metric_stats
from bench.report.scene_groups import group_stats, groups_note, scene_groups
from bench.report.tables import Col, Table, fmt
from methods.names import C_DOM, R_HLC_PRE

MAIN_METRICS = (("mae", "MAE ↓", False), ("rmse", "RMSE ↓", False),
                ("pag_2.5", "PAG_2.5 ↑", True), ("pag_7.5", "PAG_7.5 ↑", True))
ROI_METRICS = (("mae", "MAE ↓", False), ("rmse", "RMSE ↓", False), ("pag_1", "PAG_1 ↑", True),
               ("pag_2.5", "PAG_2.5 ↑", True), ("pag_7.5", "PAG_7.5 ↑", True))
# the paper's ablation rows (a)-(e): the letter, the method, which of RM, DRC, SLS it has
ABLATION = (("a", "eogs", (False, False, False)),
            ("b", "hlcgs-no-rm", (False, True, True)),
            ("c", "hlcgs-no-drc", (True, False, True)),
            ("d", "hlcgs-no-sls", (True, True, False)),
            ("e", "hlcgs", (True, True, True)))
BASELINE, CANDIDATE = "eogs", "hlcgs"


def metric_cols(metrics=MAIN_METRICS, group: str = "") -> list[Col]:
    return [Col(label, group, best="max" if hb else "min") for _, label, hb in metrics]


def _mean_over_aois(sel: Selection, method: str, aois: list[str], key: str) -> float | None:
    by = sel.by_aoi(method)
    vals = [metric_stats(by[a], key)[0] for a in aois if a in by]
    vals = [v for v in vals if v is not None]
    return float(np.mean(vals)) if vals and len(vals) == len(aois) else None


def _common_aois(sel: Selection, methods: list[str]) -> list[str]:
    sets = [set(sel.by_aoi(m)) for m in methods]
    return sorted(set.intersection(*sets)) if sets else []


def aoi_groups(sel: Selection):
    """(group, its AOIs, the methods with a run on any of them) for each AOI group of the
    selection that has AOIs, in :data:`GROUP_ORDER`."""
    aois = sel.aois()
    for group in GROUP_ORDER:
        g_aois = [a for a in aois if aoi_group(a) == group]
        if g_aois:
            yield group, g_aois, [m for m in sel.methods
                                  if any(a in sel.by_aoi(m) for a in g_aois)]


# ---------------------------------------------------------------------------- main comparison


def _per_seed_means(sel: Selection, method: str, aois: list[str], key: str) -> list[float]:
    """For each seed that every AOI of ``aois`` has a run of: the metric's mean over the AOIs."""
    by = sel.by_aoi(method)
    per_seed: dict[int, dict[str, float]] = {}
    for a in aois:
        for r in by.get(a, []):
            v = r.metrics.get(key) if r.metrics else None
            if v is not None and math.isfinite(float(v)):
                per_seed.setdefault(r.seed, {})[a] = float(v)
    return [float(np.mean(list(v.values()))) for _, v in sorted(per_seed.items())
            if len(v) == len(aois)]


def main_tables(sel: Selection) -> list:
    """The paper's main comparison (tables 1-2) per AOI group: one row per method in the
    paper's order, MAE / RMSE / PAG_2.5 / PAG_7.5 averaged over the group's AOIs (mean ± sd over
    the seeds that ran on every AOI), with the mean training time per job and the peak memory.
    A method without a run on every AOI of the group gets no numbers, only a note."""
    if not sel.aois():
        return ["Main comparison: omitted — no run record with metrics"]
    out = []
    for group, g_aois, methods in aoi_groups(sel):
        cols = ([Col("Method", digits=None)] + metric_cols()
                + [Col("Seeds", digits=0), Col("Train (min)"), Col("Peak RSS (MiB)", digits=0)])
        rows, stds, partial = [], [], []
        for m in methods:
            if not all(a in sel.by_aoi(m) for a in g_aois):
                partial.append(m)
                continue
            row, sd = [display_name(m)], [None]
            n_seeds = None
            for key, _, _ in MAIN_METRICS:
                vals = _per_seed_means(sel, m, g_aois, key)
                n_seeds = len(vals)
                row.append(float(np.mean(vals)) if vals else None)
                sd.append(float(np.std(vals, ddof=1)) if len(vals) > 1 else None)
            runs = [r for a in g_aois for r in sel.by_aoi(m)[a]]
            train = [float((r.rec.get("times_s") or {}).get("train")) for r in runs
                     if (r.rec.get("times_s") or {}).get("train") is not None]
            rss = [(r.rec.get("memory") or {}).get("peak_rss_bytes") for r in runs]
            rss = [x for x in rss if x]
            row += [n_seeds, float(np.mean(train)) / 60.0 if train else None,
                    max(rss) / 2**20 if rss else None]
            sd += [None, None, None]
            rows.append(row)
            stds.append(sd)
        if not rows:
            out.append(f"Main comparison ({group}): omitted — no method ran on every {group} AOI "
                       f"({', '.join(g_aois)})")
            continue
        t = Table.build(f"Main comparison on the {group} scenes (preset {sel.preset})",
                        f"main_comparison_{group.lower()}", cols, rows, stds)
        t.notes.append(f"Means over the {len(g_aois)} {group} AOIs ({', '.join(g_aois)}); ± the "
                       "standard deviation over the seeds that ran on every AOI; training time "
                       "is the mean per job, peak memory the largest peak RSS of a job. Times "
                       "compare only runs of one machine.")
        if partial:
            t.notes.append(f"Not in the table (runs missing on some {group} AOIs): "
                           f"{', '.join(map(display_name, partial))}.")
        out.append(t)
    return out


# ---------------------------------------------------------------------------- per-AOI tables
def results_tables(sel: Selection, per_scene: bool = False) -> list:
    """Per-AOI MAE / RMSE / PAG_2.5 / PAG_7.5, one table per AOI group (paper tables 1-2): a
    column block per scene, or per style where scenes are data seeds of one style
    (:mod:`bench.report.scene_groups`; ``per_scene``: a block per scene always); the Mean
    columns (over the group's scenes) only for methods with every AOI of the group."""
    if not sel.aois():
        return ["Per-AOI results: omitted — no run record with metrics"]
    out = []
    for group, g_aois, methods in aoi_groups(sel):
        blocks = scene_groups(g_aois, per_scene)
        show_mean = len(blocks) > 1
        names = [b.label for b in blocks] + (["Mean"] if show_mean else [])
        cols = [Col("Method", digits=None)] + [c for b in names for c in metric_cols(group=b)]
        rows, stds = [], []
        for m in methods:
            by = sel.by_aoi(m)
            row, sd = [display_name(m)], [None]
            for b in blocks:
                for key, _, _ in MAIN_METRICS:
                    mean, std = group_stats(by, b, key)
                    row.append(mean)
                    sd.append(std)
            if show_mean:
                for key, _, _ in MAIN_METRICS:
                    row.append(_mean_over_aois(sel, m, g_aois, key))
                    sd.append(None)
            rows.append(row)
            stds.append(sd)
        t = Table.build(f"Quantitative DSM results on the {group} scenes (preset {sel.preset})",
                        f"dsm_results_{group.lower()}", cols, rows, stds, wide=len(names) > 2)
        seeds = sorted({r.seed for m in methods for a in g_aois for r in sel.by_aoi(m).get(a, [])})
        styled = groups_note(g_aois, per_scene)
        t.notes.append(f"Mean ± std over seeds {', '.join(map(str, seeds))} where several"
                       + ("; a style: the mean over its scenes of each scene's mean over seeds, "
                          "± the standard deviation over all its runs (scenes and seeds)"
                          if styled else "")
                       + "; best in bold; the Mean columns (over the scenes) only for methods "
                       "with every AOI of the group.")
        if styled:
            t.notes.append(styled)
        incomplete = [m for m in methods
                      if show_mean and not all(a in sel.by_aoi(m) for a in g_aois)]
        if incomplete:
            t.notes.append(f"No mean for {', '.join(map(display_name, incomplete))}: runs "
                           f"missing on some {group} AOIs"
                           + (" (and no style value where runs are missing on some of the "
                              "style's scenes)." if styled else "."))
        holes = _reference_shares(sel, methods, g_aois)
        if holes:
            t.notes.append("Reference DSM with holes, scored on the cells that have a height: "
                           + "; ".join(f"{a} {100 * v:.1f} % of its grid" for a, v in holes.items())
                           + ".")
        out.append(t)
    return out


def _reference_shares(sel: Selection, methods: list[str], aois: list[str]) -> dict[str, float]:
    """AOI -> the share of its truth grid with a reference height, for AOIs whose reference has
    holes (records before the field existed have none, and count as complete)."""
    out = {}
    for a in aois:
        vals = [r.metrics["reference_share"] for m in methods for r in sel.by_aoi(m).get(a, [])
                if r.metrics and r.metrics.get("reference_share") is not None]
        if vals and min(vals) < 1.0:
            out[a] = min(vals)
    return out


def variant_label(run) -> str:
    """``method`` plus its changed config fields, e.g. ``hlcgs tau_c=0.35``."""
    extra = " ".join(f"{k.rsplit('.', 1)[-1]}={_plain_text(v)}"
                     for k, v in sorted(run.diff.items()))
    return f"{run.method} {extra}".strip()


def _plain_text(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def summary_table(runs: list) -> Table:
    """Per (AOI, method variant) mean ± std over seeds: the table ``bench run`` prints (under
    the registry names and changed fields a user types to run a variant again)."""
    groups: dict[tuple, list] = {}
    for r in runs:
        groups.setdefault((r.aoi, r.method, variant_label(r)), []).append(r)
    rows, stds, blocks = [], [], []
    for aoi in sorted({k[0] for k in groups}):
        keys = sorted((k for k in groups if k[0] == aoi),
                      key=lambda k: (method_sort_key(k[1]), k[2]))
        blocks.append(len(rows))
        for k in keys:
            rs = groups[k]
            stats = [metric_stats(rs, key) for key, _, _ in MAIN_METRICS]
            no_truth = all(r.metrics is None for r in rs)
            means = ["no truth", None, None, None] if no_truth else [s[0] for s in stats]
            rows.append([aoi, k[2]] + means
                        + [",".join(str(s) for s in sorted(r.seed for r in rs))])
            stds.append([None] * 2 + [s[1] for s in stats] + [None])
    cols = ([Col("AOI", digits=None), Col("Method", digits=None)] + metric_cols()
            + [Col("Seeds", digits=None)])
    return Table.build("Results", "results", cols, rows, stds, blocks=blocks)


# ---------------------------------------------------------------------------- ablation
def ablation_table(sel: Selection) -> list:
    present = [(lbl, m, comp) for lbl, m, comp in ABLATION if sel.by_aoi(m)]
    if not any(m == CANDIDATE for _, m, _ in present) or len(present) < 2:
        return ["Ablation: omitted — needs runs of hlcgs and of at least one of eogs, "
                "hlcgs-no-rm, hlcgs-no-drc, hlcgs-no-sls"]
    aois = _common_aois(sel, [m for _, m, _ in present])
    if not aois:
        return ["Ablation: omitted — the ablation variants share no AOI"]
    cols = ([Col("Variant", digits=None)] + [Col(c, digits=None) for c in ("RM", "DRC", "SLS")]
            + metric_cols())
    rows = [[f"({letter}) {display_name(m)}"] + ["✓" if c else "×" for c in comp]
            + [_mean_over_aois(sel, m, aois, key) for key, _, _ in MAIN_METRICS]
            for letter, m, comp in present]
    ref = next(i for i, (_, m, _) in enumerate(present) if m == CANDIDATE)
    t = Table.build("Ablation of the HLC-GS modules (deltas against the full HLC-GS)",
                    "ablation", cols, rows, delta_ref=ref)
    t.notes.append(f"Means over the AOIs all variants ran on: {', '.join(aois)}; arrows: change "
                   "against HLC-GS, red = worse.")
    return [t]


# ---------------------------------------------------------------------------- common-mask tables
def _common_mask_metrics(sel: Selection, cache: RasterCache, methods: list[str]):
    """Per method: metrics over the strict common mask, averaged over seeds then AOIs."""
    from metrics.scores import error_metrics

    per: dict[str, dict[str, list]] = {m: {} for m in methods}
    used = []
    for aoi in _common_aois(sel, methods):
        pairs = sel.pairs(methods, aoi)
        acc: dict[str, list] = {m: [] for m in methods}
        for seed, runs in pairs:
            errs = [cache.error(r) for r in runs]
            if any(e is None for e in errs):
                continue
            valid = common_valid(*errs)
            if not valid.any():
                continue
            for m, e in zip(methods, errs):
                acc[m].append(error_metrics(e[valid]))
        if acc[methods[0]]:
            used.append(aoi)
            for m in methods:
                per[m][aoi] = acc[m]
    out = {}
    for m in methods:
        out[m] = {}
        for key in ("mae", "rmse", "pag_2.5", "pag_7.5"):
            aoi_means = [np.mean([d[key] for d in per[m][a]]) for a in used]
            out[m][key] = float(np.mean(aoi_means)) if aoi_means else None
    return out, used


def replacement_table(sel: Selection, cache: RasterCache) -> list:
    need = [BASELINE, "eogs-replacement"]
    if not all(sel.by_aoi(m) for m in need):
        return ["Post-hoc replacement: omitted — needs runs of eogs and eogs-replacement"]
    methods = need + ([CANDIDATE] if sel.by_aoi(CANDIDATE) else [])
    vals, used = _common_mask_metrics(sel, cache, methods)
    if not used and len(methods) == 3:
        methods = need
        vals, used = _common_mask_metrics(sel, cache, methods)
    if not used:
        return ["Post-hoc replacement: omitted — eogs and eogs-replacement share no AOI and seed "
                "with error maps"]
    return [_metric_rows_table("Post-hoc dominant-height replacement vs training-time HLC "
                               "(strict common mask)", "replacement", methods, vals,
                               MAIN_METRICS,
                               f"Strict common mask per AOI and seed; mean over seeds, then over "
                               f"AOIs: {', '.join(used)}.")]


def _metric_rows_table(title, label, methods, vals, metrics, note) -> Table:
    rows = [[display_name(m)] + [vals[m][k] for k, _, _ in metrics] for m in methods]
    t = Table.build(title, label, [Col("Method", digits=None)] + metric_cols(metrics), rows)
    t.notes.append(note)
    return t


def dispersion_table(sel: Selection) -> list:
    if not sel.by_aoi("dispersion-reg"):
        return ["Height-dispersion comparison: omitted — no runs of dispersion-reg"]
    methods = [m for m in (BASELINE, "dispersion-reg", CANDIDATE) if sel.by_aoi(m)]
    aois = _common_aois(sel, methods)
    if not aois:
        return ["Height-dispersion comparison: omitted — dispersion-reg shares no AOI with "
                "eogs / hlcgs"]
    metrics = MAIN_METRICS[:3]
    vals = {m: {k: _mean_over_aois(sel, m, aois, k) for k, _, _ in metrics} for m in methods}
    return [_metric_rows_table("Height-dispersion regularisation under the same backbone",
                               "dispersion_regularization", methods, vals, metrics,
                               f"Means over AOIs: {', '.join(aois)}.")]


# ---------------------------------------------------------------------------- runtime
def runtime_table(sel: Selection) -> list:
    methods = [m for m in sel.methods if sel.reference(m)]
    if not methods:
        return ["Runtime: omitted — no run records"]
    cols = [Col("Method", digits=None), Col("Runs", digits=0), Col("Steps", digits=0),
            Col("Train (min)"), Col("s / step", digits=3), Col("Export (s)"), Col("Eval (s)"),
            Col("Total (min)"), Col("Peak RSS (MiB)", digits=0),
            Col("Peak GPU (MiB)", digits=0), Col("Device", digits=None)]
    rows = []
    for m in methods:
        runs = sel.reference(m)
        ts = [r.rec.get("times_s") or {} for r in runs]

        def mean(key, scale=1.0):
            v = [float(x[key]) for x in ts if x.get(key) is not None]
            return float(np.mean(v)) / scale if v else None
        steps = [int(r.rec.get("steps") or 0) for r in runs]
        train = mean("train")
        per_step = (train / np.mean(steps)) if train is not None and np.mean(steps) > 0 else None
        mem = [r.rec.get("memory") or {} for r in runs]
        rss = [x["peak_rss_bytes"] for x in mem if x.get("peak_rss_bytes")]
        gpu = [x["peak_cuda_bytes"] for x in mem if x.get("peak_cuda_bytes")]
        devices = sorted({(r.rec.get("device") or {}).get("kind", "?") for r in runs})
        rows.append([display_name(m), len(runs), int(np.mean(steps)) if steps else None,
                     None if train is None else train / 60.0, per_step, mean("export"),
                     mean("eval"), None if mean("total") is None else mean("total") / 60.0,
                     max(rss) / 2**20 if rss else None, max(gpu) / 2**20 if gpu else None,
                     ", ".join(devices)])
    t = Table.build("Runtime per scene", "runtime", cols, rows)
    t.notes.append("Means over the runs of each method; peak memory is the process's peak over "
                   "the run.")
    return [t]


# ---------------------------------------------------------------------------- sensitivity
def _value_text(v: str) -> str:
    x = json.loads(v)
    if isinstance(x, float):
        return f"{x:g}"
    return str(x)


def _value_order(v: str):
    x = json.loads(v)
    if isinstance(x, (int, float)) and not isinstance(x, bool):
        return (0, float(x), "")
    return (1, 0.0, v)


def sensitivity_tables(sel: Selection) -> list:
    """One detailed table per swept field (paper tab:weight_sensitivity) and a summary of MAE
    ranges (tab:threshold_sensitivity)."""
    summary_rows, details = [], []
    for m in sel.methods:
        for field, vals in sorted(sel.sweeps(m).items()):
            by_val = {}
            for v, runs in vals.items():
                by = {}
                for r in runs:
                    if r.metrics is not None:
                        by.setdefault(r.aoi, []).append(r)
                by_val[v] = by
            aois = sorted(set.intersection(*[set(b) for b in by_val.values()]))
            if not aois:
                continue
            order = sorted(by_val, key=_value_order)
            ref_runs = sel.reference(m)
            ref_val = json.dumps(ref_runs[0].config_value(field)) if ref_runs else None
            rows, maes = [], []
            for v in order:
                row = [_value_text(v) + (" (default)" if v == ref_val else "")]
                for key, _, _ in MAIN_METRICS:
                    per_aoi = [metric_stats(by_val[v][a], key)[0] for a in aois]
                    x = float(np.mean(per_aoi)) if None not in per_aoi else None
                    row.append(x)
                    if key == "mae" and x is not None:
                        maes.append(x)
                rows.append(row)
            t = Table.build(f"Sensitivity of {display_name(m)} to {field} ({', '.join(aois)})",
                            f"sensitivity_{m}_{field}".replace(".", "_").replace("-", "_"),
                            [Col(field, digits=None)] + metric_cols(), rows)
            t.notes.append("Other fields at the reference configuration; means over the AOIs "
                           "every value ran on.")
            details.append(t)
            base = _mean_over_aois(sel, BASELINE, aois, "mae") if m != BASELINE else None
            summary_rows.append([field, display_name(m), ", ".join(_value_text(v) for v in order),
                                 f"{fmt(min(maes))}–{fmt(max(maes))}" if maes else "–",
                                 ", ".join(aois), base])
    if not details:
        return ["Sensitivity: omitted — no sweep (--set key=v1,v2,...) with finished runs"]
    summary = Table.build("Sensitivity: MAE range over the tested values", "threshold_sensitivity",
                          [Col(c, digits=None) for c in ("Parameter", "Method", "Tested values",
                                                         "MAE range (m)", "AOIs")]
                          + [Col(f"{display_name(BASELINE)} MAE (m)")], summary_rows)
    return [summary] + details


# ---------------------------------------------------------------------------- analyses
def confidence_table(sel: Selection, cache: RasterCache) -> list:
    from metrics.analyses import confidence_bins

    candidates = [BASELINE] + [m for m in sel.methods if m != BASELINE]
    for m in candidates:
        cs, ems, eds, aois = [], [], [], set()
        for aoi, runs in sel.by_aoi(m).items():
            for r in runs:
                c, em, ed = cache.aligned(r, C_DOM), cache.error(r), cache.dominant_error(r)
                if c is None or em is None or ed is None:
                    continue
                valid = common_valid(c, em, ed)
                cs.append(np.clip(c[valid], 0.0, 1.0))
                ems.append(em[valid])
                eds.append(ed[valid])
                aois.add(aoi)
        if cs and sum(a.size for a in cs) > 0:
            c, em, ed = (np.concatenate(x) for x in (cs, ems, eds))
            df = confidence_bins(c, em, ed, np.ones(c.shape, bool))
            name = display_name(m)
            cols = [Col("Confidence", digits=None), Col("Coverage (%)"),
                    Col(f"{name} MAE (m)"), Col("Dominant MAE (m)")]
            rows = df[["confidence", "coverage_pct", "method_mae", "dominant_mae"]]
            t = Table.build(f"Accuracy of dominant-height hypotheses by C_dom ({name} model)",
                            "confidence_accuracy", cols, rows.values.tolist())
            t.notes.append(f"Cells pooled over {len(cs)} run(s) on {', '.join(sorted(aois))}; "
                           "C_dom moved by each run's registration shift.")
            return [t]
    return ["Confidence bins: omitted — no run with C_dom and H_dom diagnostics and truth"]


def _pair_errors(sel: Selection, cache: RasterCache, aoi: str):
    for seed, (b, c) in sel.pairs([BASELINE, CANDIDATE], aoi):
        eb, ec = cache.error(b), cache.error(c)
        if eb is not None and ec is not None:
            yield seed, b, c, eb, ec


def quartile_tables(sel: Selection, cache: RasterCache, per_scene: bool = False) -> list:
    """EOGS's error quartiles pooled over the AOIs, and per AOI or style
    (:mod:`bench.report.scene_groups`: a style's row is the mean over its scenes)."""
    from metrics.analyses import error_quartiles

    per_aoi = {}
    for aoi in _common_aois(sel, [BASELINE, CANDIDATE]):
        dfs = []
        for _, _, _, eb, ec in _pair_errors(sel, cache, aoi):
            valid = common_valid(eb, ec)
            if valid.sum() >= 4:
                dfs.append(error_quartiles(eb, ec, valid))
        if dfs:
            per_aoi[aoi] = dfs
    if not per_aoi:
        return ["Error quartiles: omitted — needs eogs and hlcgs runs on the same AOI and seed"]
    allq = [df for dfs in per_aoi.values() for df in dfs]
    rows = []
    for q in range(4):
        # mean over seeds per AOI, then over AOIs
        b, c = (np.mean([np.mean([df.iloc[q][col] for df in dfs]) for dfs in per_aoi.values()])
                for col in ("baseline_mae", "candidate_mae"))
        rows.append([allq[0].iloc[q]["quartile"], b, c, b - c])
    t = Table.build("Error-stratified comparison (EOGS error quartiles)", "error_quartile",
                    [Col("Quartile", digits=None), Col("EOGS MAE (m)"), Col("HLC-GS MAE (m)"),
                     Col("ΔMAE (m)")], rows)
    t.notes.append(f"Strict common mask; mean over seeds then AOIs ({', '.join(per_aoi)}); "
                   "positive ΔMAE = HLC-GS better.")
    per_scene_delta = {aoi: [np.mean([df.iloc[q]["delta_mae"] for df in dfs]) for q in range(4)]
                       for aoi, dfs in per_aoi.items()}
    t2 = Table.build("Per-AOI MAE change by EOGS error quartile (positive = HLC-GS better)",
                     "error_quartile_aoi",
                     [Col("AOI", digits=None)] + [Col(f"ΔQ{q} (m)") for q in range(1, 5)],
                     [[g.label] + list(np.mean([per_scene_delta[a] for a in g.scenes], axis=0))
                      for g in scene_groups(per_aoi, per_scene)])
    styled = groups_note(per_aoi, per_scene)
    if styled:
        t2.notes.append("Mean over seeds; a style's row: mean over its scenes. " + styled)
    return [t, t2]


def risk_table(sel: Selection, cache: RasterCache, per_scene: bool = False,
               fractions=(0.1, 0.2)) -> list:
    """Cells ranked by the HLC-GS run's pre-HLC risk: per AOI or style
    (:mod:`bench.report.scene_groups`: a style's rows are the means over its scenes), then the
    mean over the AOIs."""
    from metrics.analyses import risk_localisation

    per_aoi = []
    for aoi in _common_aois(sel, [BASELINE, CANDIDATE]):
        dfs = []
        for _, _, c, eb, ec in _pair_errors(sel, cache, aoi):
            risk = cache.aligned(c, R_HLC_PRE)
            if risk is None:
                continue
            valid = common_valid(risk, eb, ec)
            if valid.sum() >= 2:
                dfs.append(risk_localisation(risk, eb, ec, valid, fractions))
        if dfs:
            per_aoi.append((aoi, dfs))
    if not per_aoi:
        return [f"Risk localisation: omitted — needs eogs and hlcgs runs on the same AOI and "
                f"seed, the hlcgs run with a {R_HLC_PRE} diagnostic"]
    cols = ("baseline_mae", "candidate_mae", "mae_reduction", "baseline_pag", "candidate_pag",
            "pag_gain")
    # AOI -> per region (top fraction, its complement, ...): (name, values: mean over seeds)
    scene_rows = {aoi: [(dfs[0].iloc[k]["region"],
                         [float(np.mean([df.iloc[k][c] for df in dfs])) for c in cols])
                        for k in range(len(dfs[0]))] for aoi, dfs in per_aoi}
    rows, blocks, pooled = [], [], {}
    for aoi, regions in scene_rows.items():
        for region, vals in regions:
            pooled.setdefault(region, []).append(vals)
    for g in scene_groups(scene_rows, per_scene):
        blocks.append(len(rows))
        first = scene_rows[g.scenes[0]]
        means = [np.mean([scene_rows[a][k][1] for a in g.scenes], axis=0).tolist()
                 for k in range(len(first))]
        for k, (region, _) in enumerate(first):
            rest = means[k + 1][2] if k % 2 == 0 else None  # the complement's reduction
            ratio = (means[k][2] / rest if rest else math.nan) if k % 2 == 0 else None
            rows.append([g.label, region] + means[k] + [ratio])
    blocks.append(len(rows))
    for region, vs in pooled.items():
        rows.append(["Mean", region] + list(np.mean(vs, axis=0)) + [None])
    t = Table.build("Pre-HLC risk localisation (cells ranked by the HLC-GS run's pre-activation "
                    "risk)", "risk_localization",
                    [Col("AOI", digits=None), Col("Region", digits=None)]
                    + [Col(c) for c in ("EOGS MAE (m)", "HLC-GS MAE (m)", "MAE reduction (m)",
                                        "EOGS PAG_2.5", "HLC-GS PAG_2.5", "PAG_2.5 gain",
                                        "Ratio top / rest")], rows, blocks=blocks)
    t.notes.append("Strict common mask per AOI and seed, mean over seeds (a style: then over "
                   "its scenes; Mean: over the AOIs); ratio = MAE reduction in the top region / "
                   "in its complement.")
    styled = groups_note(scene_rows, per_scene)
    if styled:
        t.notes.append(styled)
    return [t]


def roi_table(sel: Selection, cache: RasterCache, rois: dict) -> list:
    """``rois``: AOI -> (col_off, row_off, width, height) on the truth grid."""
    from metrics.analyses import roi_metrics

    if not rois:
        return ["ROI: omitted — no ROI given (bench report --roi AOI=col,row,width,height)"]
    rows, blocks, missing = [], [], []
    for aoi, window in rois.items():
        methods = [m for m in sel.methods if aoi in sel.by_aoi(m)]
        if not methods:
            missing.append(aoi)
            continue
        acc = {m: [] for m in methods}
        for seed, runs in sel.pairs(methods, aoi):
            errs = [cache.error(r) for r in runs]
            if any(e is None for e in errs):
                continue
            valid = common_valid(*errs)
            for m, e in zip(methods, errs):
                acc[m].append(roi_metrics(e, valid, window=window))
        if not acc[methods[0]]:
            missing.append(aoi)
            continue
        blocks.append(len(rows))
        for m in methods:
            rows.append([aoi, display_name(m)] + [float(np.mean([d[k] for d in acc[m]]))
                                    for k, _, _ in ROI_METRICS])
    if not rows:
        return [f"ROI: omitted — no runs with error maps on {', '.join(missing)}"]
    t = Table.build("Local ROI comparison (same cells for every method)", "local_roi",
                    [Col("Scene", digits=None), Col("Method", digits=None)]
                    + metric_cols(ROI_METRICS), rows, blocks=blocks)
    t.notes.append("Window (col, row, width, height) on the truth grid: " + "; ".join(
        f"{a} {tuple(w)}" for a, w in rois.items()) + ". Mean over the seeds all methods ran.")
    if missing:
        t.notes.append(f"No runs on {', '.join(missing)}.")
    return [t]
