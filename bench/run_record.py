"""The run record (docs/data.md, "Run records"), defined once: :class:`RunRecord`, its format
version, the one constructor of ok and failed records (:func:`new_record`), the check of a record
read from disk (:func:`record_problems`, derived from :class:`RunRecord`'s annotations) and the
upgrade of records of earlier formats (:func:`upgrade`).

A record is a JSON object, so :class:`RunRecord` is a ``TypedDict``: the harness builds it, the
store (:mod:`bench.records`) commits it as ``record.json``, and the readers (``bench run``'s
summary, :mod:`bench.results`, :mod:`bench.report.runs`, ``bench check``) read the same keys.
Every record has ``status``, ``method``, ``aoi`` and ``seed``; the other fields, when present,
have the annotated types (``None`` where a run may lack the thing, e.g. ``metrics`` of an AOI
without truth). Beyond types, :func:`record_problems` checks that ``method`` and ``aoi`` follow
the path-name rule (:func:`methods.names.name_problem`: the reports put them in file names),
that every metric lies in the range it can take (:func:`metrics.scores.metric_range`), and that
a successful record has ``metrics``, null only for an AOI without truth.
"""
from __future__ import annotations

import math
import traceback as _traceback
import typing
from dataclasses import dataclass
from typing import Annotated, Any, Literal, TypedDict

FORMAT = "hlc-bench-run/1"
STATUS_OK, STATUS_FAILED = "ok", "failed"
Status = Literal["ok", "failed"]


@dataclass(frozen=True)
class Check:
    """A value rule beyond the type: ``test(value)`` must hold; ``what`` says it in words."""

    test: typing.Callable[[Any], bool]
    what: str


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _is_name(v) -> bool:
    from methods.names import name_problem

    return name_problem(v) is None


def _count(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _numbers(v) -> bool:
    """A dict of name -> finite number or None (a metric that could not be computed)."""
    return isinstance(v, dict) and all(isinstance(k, str) and (x is None or _number(x))
                                       for k, x in v.items())


Name = Annotated[str, Check(_is_name, "{what} name (letters, digits, '_', '-', '.')")]
Count = Annotated[int, Check(_count, "an integer >= 0")]
Text = Annotated[str, Check(lambda v: isinstance(v, str) and v != "", "a non-empty string")]
Metrics = Annotated[dict, Check(_numbers, "numbers by metric name")]
Seconds = Annotated[dict, Check(_numbers, "seconds by phase")]
Digests = Annotated[dict, Check(lambda v: isinstance(v, dict) and all(isinstance(k, str)
                                                                       for k in v),
                                "sha256 by file name")]


class ErrorEntry(TypedDict):
    """A failed record's ``error``: the exception's type, its first line, the traceback."""

    type: str
    message: str
    traceback: str


class RequiredFields(TypedDict):
    """The fields every record has."""

    status: Status
    method: Name
    aoi: Name
    seed: Count


class RunRecord(RequiredFields, total=False):
    """One run's record. Header (before the job runs, :func:`bench.provenance.record_header`):
    identity, config and hashes, inputs, where and with what it ran. Body (the harness, when the
    job succeeds): grid, training, exported rasters, evaluation, times. Flags of a record that
    was not committed or not run: ``committed``, ``busy``, ``skipped``."""

    format: str
    preset: str | None
    config: dict | None
    config_diff: dict | None
    config_hash: Text | None
    run_hash: Text | None
    protocol_requested: str | None
    code_version: dict | None
    device: dict | None
    host: str | None
    pid: int | None
    python: str | None
    environment: dict | None
    data: dict | None
    inputs: dict | None  # {"fingerprint": str, "files": {path: sha256}}
    # the few-view protocol (bench run --views N): N, and the training views it chose
    views: Count | None
    train_views: list | None
    started: str | None
    finished: str | None
    # body
    dsm_grid: dict | None
    loss_history: list | None
    reused_checkpoint: dict | None
    # a stereo start (docs/stereo.md): the DSM it started from, {"source", "path", "sha256",
    # "hole_share"} and, from a method's run, "run"
    stereo_start: dict | None
    steps: Count | None
    curve: list | None
    curve_every: int | None
    resumed: list | None  # [{"from_step", "started"}]: the processes a resumed job ran in
    final_losses: dict | None
    diagnostics: list | None
    method_info: dict | None
    metrics: Metrics | None
    evaluation: dict | None
    protocol: dict | None
    dominant: dict | None
    class_breakdown: list | None
    metrics_note: str | None
    times_s: Seconds | None
    memory: dict | None
    outputs: Digests | None
    # a tiled run (docs/tiles.md): the record of one of its tiles has `tile` (and no metrics:
    # it is scored on the mosaic); the mosaic's record, the AOI's, has `tiling` and `seam`
    tile: dict | None
    tiling: dict | None
    seam: Metrics | None
    # a failed record
    error: ErrorEntry | None
    superseded: str | None
    committed: bool
    busy: bool
    skipped: bool


def error_entry(exc: BaseException, traceback: str | None = None) -> ErrorEntry:
    """A record's ``error``; ``traceback`` None: the one being handled."""
    msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return {"type": type(exc).__name__, "message": msg,
            "traceback": traceback if traceback is not None else _traceback.format_exc(limit=8)}


def new_record(header: dict, status: Status, body: dict | None = None, *,
               error: BaseException | None = None, traceback: str | None = None,
               **flags) -> RunRecord:
    """The one constructor of a record: ``header`` (at least method, AOI and seed), then the
    job's ``body`` (an ok record), ``status``, the ``error`` entry of a failed one and
    ``flags`` (``committed``, ``busy``, ``finished``, ...)."""
    if status not in (STATUS_OK, STATUS_FAILED):
        raise ValueError(f"status {status!r}: choose {STATUS_OK} or {STATUS_FAILED}")
    if (status == STATUS_FAILED) != (error is not None):
        raise ValueError("a failed record has an error, an ok record none")
    rec: dict = dict(header)
    rec.update(body or {})
    rec["status"] = status
    if error is not None:
        rec["error"] = error_entry(error, traceback)
    rec.update(flags)
    return typing.cast(RunRecord, rec)


# Records of earlier formats and how each becomes one of FORMAT (none yet: hlc-bench-run/1 is
# the first; tests/fixtures holds one record of each format, read through upgrade()).
UPGRADES: dict[str, typing.Callable[[dict], dict]] = {}


def upgrade(rec: dict) -> RunRecord | None:
    """``rec`` as a record of :data:`FORMAT` (upgraded from an earlier format), or None when it
    is no run record of a known format."""
    if not isinstance(rec, dict):
        return None
    fmt = rec.get("format")
    while fmt in UPGRADES:
        rec = UPGRADES[fmt](rec)
        fmt = rec.get("format")
    return typing.cast(RunRecord, rec) if fmt == FORMAT else None


# ---------------------------------------------------------------------------- the check


def _conforms(value, hint) -> bool:
    """Whether ``value`` has the annotated type ``hint`` (the forms RunRecord uses)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is Annotated:
        return _conforms(value, args[0]) and all(a.test(value) for a in args[1:]
                                                 if isinstance(a, Check))
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return any(_conforms(value, a) for a in args)
    if origin is Literal:
        return value in args
    if hint is type(None):
        return value is None
    if typing.is_typeddict(hint):
        return isinstance(value, dict)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is Any:
        return True
    return isinstance(value, origin or hint)


def _what(key: str, hint) -> str:
    """What field ``key`` must be, in words (the first Check of its type, else its kind)."""
    for a in typing.get_args(hint):
        if isinstance(a, Check):
            return a.what.format(what="an AOI" if key == "aoi" else "a method")
        inner = _what(key, a) if typing.get_origin(a) is Annotated else None
        if inner:
            return inner
    if typing.get_origin(hint) is Literal:
        return f"one of {', '.join(typing.get_args(hint))}"
    plain = [a for a in typing.get_args(hint) if a is not type(None)] or [hint]
    return {str: "a string", int: "an integer", bool: "true or false", list: "a list"}.get(
        plain[0], "an object")


FIELDS = typing.get_type_hints(RunRecord, include_extras=True)
REQUIRED = tuple(typing.get_type_hints(RequiredFields))


def record_problems(rec: dict) -> list[str]:
    """What is wrong with ``rec`` ("field: expected ..., got ..."), empty when it is usable."""
    out = []
    for key, hint in FIELDS.items():
        if key not in rec:
            if key in REQUIRED:
                out.append(f"missing field {key!r}")
        elif not _conforms(rec[key], hint):
            out.append(f"{key}: expected {_what(key, hint)}, got {rec[key]!r:.40}")
    if isinstance(rec.get("inputs"), dict) and \
            not isinstance(rec["inputs"].get("fingerprint", ""), str):
        out.append("inputs.fingerprint: expected a string")
    if _numbers(rec.get("metrics")):
        from metrics.scores import metric_range, range_text

        for key, v in rec["metrics"].items():
            lo, hi = metric_range(key)
            if v is not None and not lo <= v <= hi:
                out.append(f"metrics.{key}: {v:g} is impossible ({key} is {range_text(key)})")
    return out + _metrics_missing(rec)


def _metrics_missing(rec: dict) -> list[str]:
    """A successful record without metrics, or with null metrics though its inputs hold the
    AOI's truth DSM (a report would show it as a run on an AOI without truth)."""
    if rec.get("status") != STATUS_OK or rec.get("tile") is not None:
        return []
    if "metrics" not in rec:
        return ["missing field 'metrics' (null for an AOI without truth)"]
    if rec["metrics"] is not None or not _is_name(rec.get("aoi")):
        return []
    from metrics.layout import AOIPaths

    truth = AOIPaths("", aoi_folder(rec)).truth_dsm.as_posix()  # as the inputs key it
    files = (rec.get("inputs") or {}).get("files") if isinstance(rec.get("inputs"), dict) \
        else None
    if isinstance(files, dict) and truth in files:
        return [f"metrics: null, but the run's inputs include the truth DSM {truth}"]
    return []


def aoi_folder(rec: dict) -> str:
    """The AOI folder under the record's data root (``data.root``) that its input files are in:
    the AOI's name, or the style of a built-in synthetic scene ``STYLE@N``
    (:func:`bench.scenes.scene_folder`)."""
    from bench.scenes import scene_folder

    data = rec.get("data") if isinstance(rec.get("data"), dict) else {}
    return scene_folder(rec["aoi"], data.get("synthetic_preset") is not None)


def tiling_text(rec: dict) -> str | None:
    """A tiled run's tiling in words (``"16 m / 4 m"``: tile size / overlap), None for a
    whole-AOI run."""
    t = rec.get("tiling") if isinstance(rec.get("tiling"), dict) else None
    if t is None:
        return None
    return f"{t.get('size_m', 0):g} m / {t.get('overlap_m', 0):g} m"


def run_diff(rec: dict) -> dict:
    """What sets a run apart from its method's preset defaults: its ``config_diff``, for a
    tiled run ``tiling`` (:func:`tiling_text`) and for a few-view run ``views`` (N). The
    reports' variants and ``bench.results``'s ``variant`` are this, so tiled and whole runs
    (or runs on N and on all views) of one config never mix as seeds."""
    out = dict(rec.get("config_diff") or {})
    text = tiling_text(rec)
    if text is not None:
        out["tiling"] = text
    if rec.get("views"):
        out["views"] = rec["views"]
    return out


def fingerprint_of(rec: dict) -> str:
    """The input fingerprint a record was made from ("" when it lists none)."""
    return (rec.get("inputs") or {}).get("fingerprint", "")
