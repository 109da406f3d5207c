"""`bench check --thresholds FILE`: compare run records with metric thresholds (CI regression
checks, :mod:`bench.thresholds`: the file format, the checks and their verdicts); exit 1 with a
readable list of what falls short. `bench check --derive FILE` writes a thresholds file from
development-scene records by the rule of :mod:`bench.thresholds.derive`."""
from __future__ import annotations

from pathlib import Path

from bench.thresholds import (ThresholdError, build_checks, check_aois, failed_runs,
                              load_thresholds, run_checks)


def register(sub) -> None:
    p = sub.add_parser("check", help="compare run records with metric thresholds (CI)")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--thresholds",
                      help="thresholds file (TOML or JSON), or the name of a shipped one "
                           "(e.g. synthetic)")
    what.add_argument("--derive", type=Path, metavar="FILE",
                      help="write a thresholds file derived from the development-scene "
                           "records under --runs (the rule: bench/thresholds/derive.py, "
                           "docs/evaluation.md) instead of checking")
    p.add_argument("--preset", default=None,
                   help="with --derive: method preset of the records (default: the most "
                        "common)")
    p.add_argument("--runs", type=Path, default=Path("runs"), help="run folder (default ./runs)")
    p.add_argument("--strict", action="store_true",
                   help="refuse (exit 2) when a record is unusable instead of skipping it")
    p.set_defaults(func=cmd_check)


def _ok_runs(args) -> tuple[list, list, list]:
    """The records under ``--runs`` (each unusable one warned about and listed, or with
    ``--strict`` refused) and their successful runs."""
    from bench.errors import UsageError
    from bench.logs import log
    from bench.records import STATUS_OK, RecordError, load_records
    from bench.report.runs import Run

    if not args.runs.is_dir():
        raise UsageError(f"--runs {args.runs}: not a folder")
    bad: list[str] = []
    try:
        recs = load_records(args.runs, strict=args.strict, bad=bad)
    except RecordError as exc:
        raise UsageError(f"{exc} (--strict)") from None
    for line in bad:
        log.warning(f"skipped {line}")
    return recs, bad, [Run(r.record, r.folder) for r in recs
                       if r.record.get("status") == STATUS_OK]


def cmd_derive(args) -> int:
    from bench.errors import UsageError
    from bench.logs import log
    from bench.thresholds.derive import derive, to_toml
    from metrics.raster_io import atomic_write_text

    _, _, runs = _ok_runs(args)
    try:
        d = derive(runs, args.preset, source=str(args.runs))
    except ThresholdError as exc:
        raise UsageError(str(exc)) from None
    command = (f"python -m bench check --derive {args.derive} --runs {args.runs}"
               + (f" --preset {args.preset}" if args.preset else ""))
    atomic_write_text(args.derive, to_toml(d, command=command, source=str(args.runs)))
    log.info(f"wrote {args.derive}: {len(d.limits)} limit(s) and {len(d.improvements)} "
             f"improvement(s) from {d.n_records} record(s) of development scenes "
             f"({', '.join(d.scenes)})" + (f"; left out {', '.join(d.left_out)}"
                                            if d.left_out else ""))
    return 0


def cmd_check(args) -> int:
    from bench.errors import UsageError
    from bench.logs import log
    from bench.report.runs import Selection
    from methods.registry import available

    if args.derive is not None:
        return cmd_derive(args)
    if args.preset is not None:
        raise UsageError("--preset goes with --derive (a thresholds file's [select] names its "
                         "preset)")
    try:
        data = load_thresholds(args.thresholds)
    except ThresholdError as exc:
        raise UsageError(str(exc)) from None
    select = data.get("select") or {}
    if not isinstance(select, dict) or \
            set(select) - {"preset", "data_preset", "aois", "allow_failed"}:
        raise UsageError(f"{data['_path']}: [select] takes preset, data_preset, aois, "
                         "allow_failed")
    if not isinstance(select.get("allow_failed", False), bool):
        raise UsageError(f"{data['_path']}: [select] allow_failed must be true or false")
    recs, bad, runs = _ok_runs(args)
    from bench.synthetic import BUILTIN_AOIS

    try:
        check_aois(data, set(BUILTIN_AOIS) | {r.record["aoi"] for r in recs})
    except ThresholdError as exc:
        raise UsageError(str(exc)) from None
    if "data_preset" in select:
        runs = [r for r in runs
                if (r.rec.get("data") or {}).get("synthetic_preset") == select["data_preset"]]
    preset = select.get("preset")
    sel = Selection(runs, preset)
    all_aois = select.get("aois") or sel.aois()
    try:
        checks = build_checks(data, all_aois, set(available()) | set(sel.methods))
    except ThresholdError as exc:
        raise UsageError(str(exc)) from None
    if not checks:
        raise UsageError(f"{data['_path']}: no check left (no AOI matched aois = \"all\"; "
                         f"no runs under {args.runs}?)")
    results = run_checks(checks, sel)
    short = [(c, msg) for c, ok, msg in results if not ok]
    for c, ok, msg in results:
        print(f"{'ok  ' if ok else 'FAIL'} {c.describe()}: {msg}")
    failed = failed_runs(recs, select, sel.preset, checks)
    allowed = select.get("allow_failed", False)
    for r in failed:
        err = r.record.get("error") or {}
        print(f"{'note' if allowed else 'FAIL'} failed run {r.record['method']} on "
              f"{r.record['aoi']} seed {r.record['seed']}: {r.folder} ({err.get('type', '?')}: "
              f"{err.get('message', 'no error recorded')})"
              + ("; allowed by allow_failed = true" if allowed else ""))
    print(f"{len(results) - len(short)} of {len(results)} check(s) passed "
          f"({len(sel.runs)} record(s) of preset {sel.preset} under {args.runs}"
          + (f"; {len(failed)} failed run(s)" if failed else "")
          + (f"; {len(bad)} unusable record(s) skipped)" if bad else ")"))
    lines = [f"  - {c.describe()}: {msg}" for c, msg in short]
    lines += [] if allowed else [f"  - failed run {r.folder}" for r in failed]
    if lines:
        log.warning("\n".join([f"{len(lines)} check(s) fall short:"] + lines))
        return 1
    return 0
