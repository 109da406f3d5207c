"""`bench run`: expand (method, AOI, seed, config) jobs, skip finished ones, run the rest locally
or on Dask, and print the results table built from the records."""
from __future__ import annotations

import sys
import time
from pathlib import Path

DEFAULT_METHODS = "eogs,hlcgs"


class _Default(str):
    """A default value, told apart from the same text given on the command line (a suite
    replaces defaults only)."""


def register(sub) -> None:
    from bench.suites import SUITES
    from methods.builtin import METHOD_PRESETS
    from methods.registry import available

    p = sub.add_parser("run", help="train and evaluate methods on AOIs (resumable)")
    p.add_argument("--methods", default=_Default(DEFAULT_METHODS),
                   help=f"comma-separated method names, or all: {', '.join(available())} "
                        f"(default {DEFAULT_METHODS})")
    p.add_argument("--suite", default=None, choices=sorted(SUITES),
                   help="a named protocol setting methods, seeds, preset and AOIs ("
                        + "; ".join(f"{k}: {v.description}" for k, v in SUITES.items())
                        + "); --seeds, --preset and --aois given here win")
    p.add_argument("--aois", default=_Default("all"),
                   help="comma-separated AOI names, or all (default: every AOI of the data root); "
                        "of the built-in synthetic AOIs also STYLE@N (the style drawn with data "
                        "seed N), dev or test (3 development / test scenes per style)")
    p.add_argument("--data-root", type=Path, default=None,
                   help="dataset root in the EOGS layout (default: the built-in synthetic AOIs)")
    p.add_argument("--data-preset", default=None,
                   help="size of the built-in synthetic AOIs: tiny | small | full (default small)")
    p.add_argument("--data-seeds", default=None, metavar="SEEDS",
                   help="built-in synthetic AOIs: draw each selected style with these data "
                        "seeds, as STYLE@N (e.g. 1-3 or 1,2,5; dev | test: the first 3 of the "
                        "development / test seeds, bench/scene_sets.py; seed 0 is the plain "
                        "style)")
    p.add_argument("--seeds", default=_Default("0"),
                   help="comma-separated training seeds (default 0)")
    p.add_argument("--preset", default=_Default("cpu"),
                   help=f"method preset: {' | '.join(METHOD_PRESETS)} (default cpu)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=V[,V...]",
                   help="config override, e.g. hlcgs.tau_c=0.35,0.40 (a list sweeps); repeatable")
    p.add_argument("--out", type=Path, default=Path("runs"), help="output folder (default ./runs)")
    p.add_argument("--executor", default="local", choices=("local", "dask"),
                   help="local: one job after another in this process; dask: tasks on a Dask "
                        "cluster (needs the dask extra)")
    p.add_argument("--scheduler", default=None,
                   help="Dask scheduler address (default: a local cluster)")
    p.add_argument("--workers", type=int, default=None,
                   help="workers of the local Dask cluster, one job each at a time (default: "
                        "one per GPU for CUDA jobs, else 1)")
    p.add_argument("--threads", type=int, default=0,
                   help="torch threads per job (default: torch's, all cores; CPU runs are "
                        "bit-reproducible for a given count)")
    p.add_argument("--device", default="cpu",
                   help="auto | cpu | cuda | cuda:N (default cpu)")
    p.add_argument("--grid-gsd", type=float, default=None, metavar="METRES",
                   help="DSM cell size for AOIs without truth (default: the median image GSD)")
    p.add_argument("--curve-every", type=int, default=0, metavar="N",
                   help="on AOIs with truth, export and score the DSM every N steps into the "
                        "record's 'curve' (reporting only; the DSM is the same as without)")
    p.add_argument("--checkpoint-every", type=int, default=0, metavar="N",
                   help="write a resume point every N steps (and at every curve point), so that "
                        "an interrupted job continues from there; the result is the same")
    p.add_argument("--tile-size", type=float, default=None, metavar="METRES",
                   help="cut each AOI's DSM grid into square tiles of this side, each trained "
                        "as a job of its own (a Dask task) on the views cropped to it, and merge "
                        "them into one seamless mosaic that is evaluated once (docs/tiles.md; "
                        "default: the preset's tiling, none yet: whole AOIs)")
    p.add_argument("--tile-overlap", type=float, default=None, metavar="METRES",
                   help="overlap of neighbouring tiles, across which the mosaic blends them "
                        "(default: an eighth of --tile-size)")
    p.add_argument("--whole-aoi", action="store_true",
                   help="train every AOI whole, also where the preset would tile it")
    p.add_argument("--views", type=int, default=0, metavar="N",
                   help="the few-view protocol: train on N of each AOI's training views, "
                        "chosen to spread their directions (the most nadir one, then "
                        "farthest-point; the same N for every seed and method); in the run hash "
                        "and the record (default: every training view)")
    p.add_argument("--force", action="store_true", help="redo finished jobs")
    p.add_argument("--dry-run", action="store_true", help="list the jobs and exit")
    p.set_defaults(func=cmd_run)


def apply_suite(args) -> None:
    """Fill the methods, and the seeds, preset and AOIs left at their defaults, from
    ``--suite`` (:mod:`bench.suites`)."""
    from bench.errors import UsageError
    from bench.suites import SUITES

    if getattr(args, "suite", None) is None:
        return
    suite = SUITES[args.suite]
    if not isinstance(args.methods, _Default):
        raise UsageError(f"--suite {args.suite} sets the methods ({', '.join(suite.methods)}); "
                         "drop --methods")
    args.methods = ",".join(suite.methods)
    for name in ("seeds", "preset", "aois"):
        if isinstance(getattr(args, name), _Default):
            setattr(args, name, getattr(suite, name))


def plan(args):
    """Validate everything and expand the jobs; raises UsageError before any work."""
    from bench.dataset import DatasetError
    from bench.output_folder import check_output_folder
    from bench.selection import data_source, select_names
    from bench.errors import JobError, UsageError
    from bench.jobs import expand_jobs, method_configs, parse_seeds
    from bench.provenance import resolve_device
    from bench.tile_jobs import aoi_layouts, expand_tiles
    from bench.tile_scene import TileError
    from bench.tiling import TilingError, requested_tiling
    from methods.registry import available

    apply_suite(args)
    methods = select_names(args.methods, available(), "method")
    try:
        seeds = parse_seeds(args.seeds)
        device = resolve_device(args.device)
        root, aois, data_preset = data_source(args)
        method_configs(methods, args.preset, args.sets, device)  # bad keys / values / preset
    except (JobError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    if args.scheduler and args.executor != "dask":
        raise UsageError("--scheduler needs --executor dask")
    if args.workers is not None and (args.executor != "dask" or args.scheduler):
        raise UsageError("--workers is for the local Dask cluster (--executor dask without "
                         "--scheduler)")
    if args.workers is not None and args.workers < 1 or args.threads < 0:
        raise UsageError("--workers must be >= 1 and --threads >= 0")
    try:
        tiling, asked = requested_tiling(args.tile_size, args.tile_overlap, args.whole_aoi,
                                         args.preset)
    except TilingError as exc:
        raise UsageError(str(exc)) from None
    if tiling is not None and args.curve_every:
        if asked:
            raise UsageError("--curve-every with --tile-size: a tiled run is scored once, on "
                             "its mosaic (drop one of them)")
        tiling = None  # an accuracy curve needs the whole AOI: the preset's tiling yields
    if root is None:  # each scene in the cache folder of its data seed, generated on first use
        from bench.synthetic import ensure_scene

        locations = {aoi: ensure_scene(aoi, data_preset) for aoi in aois}
    else:
        locations = {aoi: (root, aoi) for aoi in aois}
    _check_grid_gsd(args.grid_gsd, locations)
    layouts = {}
    if tiling is not None:
        try:
            layouts = aoi_layouts(tiling, asked, locations, args.grid_gsd)
        except (TilingError, TileError, DatasetError) as exc:
            raise UsageError(str(exc)) from None
    check_output_folder(args.out, "--out", create=not args.dry_run)
    try:
        jobs = expand_jobs(methods, aois, seeds, args.preset, args.sets, root, data_preset,
                           device, grid_gsd=args.grid_gsd, threads=args.threads,
                           curve_every=args.curve_every, locations=locations,
                           checkpoint_every=args.checkpoint_every,
                           tilings={aoi: tiling for aoi in layouts}, views=args.views)
    except JobError as exc:
        raise UsageError(str(exc)) from None
    jobs = expand_tiles(jobs, layouts)
    from bench.stereo_prior import PriorError, check_sources

    try:
        check_sources(jobs, args.out)
        args.few_view_lines = _few_view_lines(jobs)
    except (PriorError, JobError, DatasetError) as exc:
        raise UsageError(str(exc)) from None
    return jobs


def _check_grid_gsd(gsd, locations: dict) -> None:
    """--grid-gsd is for AOIs without truth: an AOI with truth is scored on the truth grid.
    ``locations``: AOI -> (data root, AOI folder)."""
    from bench.errors import UsageError

    if gsd is None:
        return
    if not gsd > 0:
        raise UsageError(f"--grid-gsd {gsd:g}: must be > 0 metres")
    from metrics.layout import AOIPaths

    with_truth = [a for a, (root, folder) in locations.items()
                  if AOIPaths(root, folder).has_truth()]
    if with_truth:
        raise UsageError(f"--grid-gsd: AOI(s) with truth ({', '.join(with_truth)}) are "
                         "exported on the truth grid; select AOIs without truth")


def check_data(jobs) -> None:
    """Every AOI the jobs read loads (:func:`bench.dataset.read_aoi`): a bad data root is
    refused with its first problem, one line and exit 2, before any job runs (instead of one
    failed record per job). A tiled run's AOI was read when its tiles were planned (the
    geometry; its tiles read only their windows)."""
    import warnings

    from bench.dataset import DatasetError, read_aoi
    from bench.errors import UsageError

    whole = [j for j in jobs if j.tiling is None]
    for root, aoi, gsd in dict.fromkeys((j.data_root, j.folder, j.grid_gsd) for j in whole):
        try:
            with warnings.catch_warnings():  # the jobs' own reads warn
                warnings.simplefilter("ignore")
                read_aoi(root, aoi, grid_gsd=gsd)
        except DatasetError as exc:
            raise UsageError(str(exc)) from None


def cmd_run(args) -> int:
    from bench import records
    from bench.logs import log
    from bench.errors import UsageError
    from bench.executors import make_executor
    from bench.run_summary import failure_lines, is_failure, job_state, summary_markdown

    jobs = plan(args)
    for line in getattr(args, "few_view_lines", []):  # the few-view guard (docs/stereo.md)
        log.warning(line)
    out = args.out
    finished = {id(j) for j in jobs
                if records.is_finished(records.run_dir(out, j.aoi, j.method, j.dirname))}
    todo = jobs if args.force else [j for j in jobs if id(j) not in finished]
    executor = None
    if todo and not args.dry_run and args.data_root is not None:
        check_data(todo)
    if todo and not args.dry_run:
        try:
            executor = make_executor(args.executor, args.scheduler, args.workers)
        except (ValueError, ConnectionError) as exc:
            raise UsageError(str(exc)) from None
    n_tiles = sum(j.tile is not None for j in jobs)
    tiles = (f" ({n_tiles} of them tiles of {sum(j.is_mosaic for j in jobs)} tiled run(s))"
             if n_tiles else "")
    log.info(f"{len(jobs)} job(s){tiles}: {len(todo)} to run, {len(jobs) - len(todo)} already "
             f"finished (skipped); output in {out}")
    if args.dry_run:
        for j in jobs:
            state = "run" if args.force or id(j) not in finished else "done"
            print(f"{state}\t{j.method}\t{j.aoi}\t{j.seed}\t{j.dirname}\t"
                  + " ".join(f"{k}={v}" for k, v in j.diff.items()))
        return 0
    failed = []
    if executor is not None:
        t0 = time.perf_counter()
        try:
            for k, (job, rec) in enumerate(executor.run(todo, out, args.force), start=1):
                state = job_state(rec)
                if is_failure(rec):
                    failed.append((job, rec))
                (log.warning if is_failure(rec) else log.info)(
                    f"[{k}/{len(todo)}] {job.label}: {state}")
        except KeyboardInterrupt:
            print(file=sys.stderr)
            log.warning("interrupted: finished jobs are kept, the interrupted one left no "
                        "record; run the same command again to resume (from its last resume "
                        "point, if it wrote one: --curve-every, --checkpoint-every)")
            return 130
        finally:
            executor.close()
        log.info(f"ran {len(todo)} job(s) in {time.perf_counter() - t0:.1f} s")
    table = summary_markdown([j for j in jobs if j.tile is None], out, log.warning)
    if table is not None:
        print(table)
    if failed:
        log.warning(failure_lines(failed, out))
        return 1
    return 0


def _few_view_lines(jobs) -> list[str]:
    """The few-view guard's lines of a run (:func:`bench.few_views.few_view_line`): one per AOI
    (and ``--views`` count) where a job of a photometric method without a stereo start would
    train; reads each such AOI's geometry (no pixels). A ``--views`` count over an AOI's training views is a
    :class:`~bench.errors.JobError` (one line)."""
    from bench.few_views import few_view_line
    from bench.job_scene import aoi_scene
    from bench.stereo_prior import job_prior_source
    from methods.registry import get

    def where(job):
        return (job.data_root, job.folder, job.aoi, job.grid_gsd, job.views)

    whole = [j for j in jobs if not j.is_mosaic]
    for job in {where(j): j for j in whole if j.views}.values():
        aoi_scene(job, pixels=False)  # JobError when --views is over its training views
    lines = []
    for job in {where(j): j for j in whole
                if get(j.method).photometric and not job_prior_source(j)}.values():
        line = few_view_line(job.aoi, aoi_scene(job, pixels=False).train_views)
        if line is not None:
            lines.append(line)
    return lines
