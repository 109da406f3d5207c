"""Jobs of ``bench run``: config overrides and sweeps, hashing, and expansion into jobs.

A job is one (method, AOI, seed, config) to train and evaluate. ``--set`` overrides address fields
of a method's (possibly nested) config dataclass by dotted key:

* ``hlcgs.tau_c=0.35,0.40`` -- the ``hlcgs`` config only (the prefix is a method name);
* ``schedule.iterations=100`` -- every selected method whose config has that field;
* a key is a full dotted path (``schedule.iterations``) or, when unambiguous, the tail of one
  (``iterations``, ``tau_c``);
* comma-separated values (commas inside ``()`` / ``[]`` do not split) sweep: one job per value,
  and the cartesian product over several swept keys.

Values are parsed by the field's type hint (bool, int, float, str, None, tuples, Literal).
Every error is a :class:`JobError` with a one-line message, raised before any work starts.

Hashes: ``config_hash`` is the sha256 of the config's canonical JSON without its ``device``
field (where to run is not what to compute); ``run_hash`` also covers the method name, the
evaluation protocol and the fingerprint of the AOI's input files, so the same AOI name from two
data roots (e.g. the ``tiny`` and ``small`` synthetic presets) never shares a run folder.
"""
from __future__ import annotations

import ast
import dataclasses
import difflib
import hashlib
import itertools
import json
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.errors import JobError

HASH_EXCLUDED = ("device",)  # top-level config fields left out of the config hash


# ---------------------------------------------------------------------------- config paths
def leaf_paths(config, prefix: str = "") -> dict[str, Any]:
    """Dotted path -> value of every non-dataclass field of a (nested) config dataclass."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        val = getattr(config, f.name)
        path = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(val) and not isinstance(val, type):
            out.update(leaf_paths(val, path + "."))
        else:
            out[path] = val
    return out


def resolve_key(config, key: str) -> str | None:
    """The full dotted path that ``key`` names in ``config``, or None; raises on ambiguity."""
    leaves = leaf_paths(config)
    if key in leaves:
        return key
    tails = [p for p in leaves if p.endswith("." + key)]
    if len(tails) > 1:
        raise JobError(f"--set {key}: ambiguous, matches {', '.join(sorted(tails))}")
    return tails[0] if tails else None


def _field_hint(config, path: str):
    obj = config
    parts = path.split(".")
    for name in parts[:-1]:
        obj = getattr(obj, name)
    hints = typing.get_type_hints(type(obj))
    return hints.get(parts[-1], Any)


def split_values(raw: str) -> list[str]:
    """Split a sweep ``a,b,(c,d)`` at top-level commas."""
    out, depth, cur = [], 0, []
    for ch in raw:
        if ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth -= 1
        if ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
        else:
            cur.append(ch)
    out.append("".join(cur).strip())
    return out


_TRUE, _FALSE = {"true", "yes", "on", "1"}, {"false", "no", "off", "0"}


def coerce(raw, hint) -> Any:
    """``raw`` (a string from the command line, or an already-parsed value) as type ``hint``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any or hint is object:
        if isinstance(raw, str):
            try:
                return ast.literal_eval(raw)
            except (ValueError, SyntaxError):
                return raw
        return raw
    if origin in (typing.Union, types.UnionType):
        if isinstance(raw, str) and raw.strip().lower() in ("none", "null") and type(None) in args:
            return None
        errors = []
        for arm in args:
            if arm is type(None):
                continue
            try:
                return coerce(raw, arm)
            except (TypeError, ValueError) as exc:
                errors.append(str(exc))
        raise ValueError("; ".join(errors) or f"cannot parse {raw!r}")
    if origin is typing.Literal:
        for a in args:
            try:
                v = coerce(raw, type(a))
            except (TypeError, ValueError):
                continue
            if v == a:
                return a
        raise ValueError(f"expected one of {', '.join(map(repr, args))}")
    if origin in (tuple, list):
        val = raw
        if isinstance(raw, str):
            try:
                val = ast.literal_eval(raw)
            except (ValueError, SyntaxError):
                raise ValueError(f"expected a {origin.__name__} like (a, b), got {raw!r}") from None
        if not isinstance(val, (tuple, list)):
            val = (val,)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(val) != len(args):
                raise ValueError(f"expected {len(args)} items, got {len(val)}")
            items = [coerce(v, a) for v, a in zip(val, args)]
        else:
            items = [coerce(v, args[0]) if args else v for v in val]
        return origin(items)
    if hint is bool:
        if isinstance(raw, bool):
            return raw
        s = str(raw).strip().lower()
        if s in _TRUE:
            return True
        if s in _FALSE:
            return False
        raise ValueError(f"expected true or false, got {raw!r}")
    if hint is int:
        if isinstance(raw, bool):
            raise ValueError(f"expected an integer, got {raw!r}")
        try:
            return int(str(raw).strip())
        except ValueError:
            try:
                f = float(str(raw))
            except ValueError:
                raise ValueError(f"expected an integer, got {raw!r}") from None
            if not f.is_integer():
                raise ValueError(f"expected an integer, got {raw!r}") from None
            return int(f)
    if hint is float:
        try:
            return float(str(raw).strip())
        except ValueError:
            raise ValueError(f"expected a number, got {raw!r}") from None
    if hint is str:
        return str(raw)
    if isinstance(hint, type):
        if isinstance(raw, hint):
            return raw
        return hint(raw)
    return raw


def with_value(config, path: str, value):
    """A copy of ``config`` with the field at dotted ``path`` set (nested dataclasses replaced,
    so each one's ``__post_init__`` validation runs again)."""
    head, _, rest = path.partition(".")
    if not rest:
        return dataclasses.replace(config, **{head: value})
    return dataclasses.replace(config, **{head: with_value(getattr(config, head), rest, value)})


# ---------------------------------------------------------------------------- hashing
def to_plain(obj):
    """JSON-able copy of a config value (dataclasses, tuples, paths, numpy scalars)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    if hasattr(obj, "item"):  # numpy scalar
        return obj.item()
    return str(obj)


def canonical_json(obj) -> str:
    return json.dumps(to_plain(obj), sort_keys=True, separators=(",", ":"), allow_nan=True)


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def config_hash(config_dict: dict) -> str:
    """sha256 of the canonical config JSON, without :data:`HASH_EXCLUDED` fields."""
    return sha256_text(canonical_json({k: v for k, v in config_dict.items()
                                       if k not in HASH_EXCLUDED}))


def aoi_inputs(data_root, aoi: str) -> dict[str, str]:
    """sha256 of each input file of an AOI (images, RPC JSONs and splits, truth, masks), keyed
    by its path relative to the data root."""
    from metrics.truth import file_digest

    root = Path(data_root)
    files = []
    for sub in ("images", "rpcs", "truth"):
        d = root / sub / aoi
        if d.is_dir():
            files += [p for p in d.rglob("*") if p.is_file() and not p.name.startswith(".")]
    for rel in (f"masks/tree_masks/{aoi}.png", f"masks/vis_masks/{aoi}.tif"):
        if (root / rel).is_file():
            files.append(root / rel)
    return {str(p.relative_to(root)): file_digest(p) for p in sorted(files)}


def fingerprint(inputs: dict[str, str]) -> str:
    return sha256_text(canonical_json(inputs))


# ---------------------------------------------------------------------------- overrides
@dataclass(frozen=True)
class Override:
    """One ``--set``: ``method`` (None = every method that has the key), key and raw values."""

    method: str | None
    key: str
    values: tuple[str, ...]
    text: str


def parse_sets(items, method_names) -> list[Override]:
    """Parse ``--set`` strings; a first dotted part that is a method name is the prefix."""
    out = []
    for text in items or []:
        key, eq, raw = text.partition("=")
        key = key.strip()
        if not eq or not key or not raw.strip():
            raise JobError(f"--set {text!r}: expected key=value[,value...]")
        head, dot, rest = key.partition(".")
        method = None
        if dot and head in method_names:
            method, key = head, rest
        values = tuple(split_values(raw))
        if any(v == "" for v in values):
            raise JobError(f"--set {text!r}: empty value in the list")
        out.append(Override(method, key, values, text))
    return out


def _close(key: str, config) -> str:
    leaves = list(leaf_paths(config))
    tails = sorted({p.rsplit(".", 1)[-1] for p in leaves})
    near = difflib.get_close_matches(key, leaves + tails, n=3)
    return f"; did you mean {', '.join(near)}?" if near else ""


def method_overrides(method: str, config, overrides: list[Override]) -> list[tuple[str, list]]:
    """(dotted path, parsed values) of the overrides that apply to ``method``'s ``config``."""
    out = []
    for ov in overrides:
        if ov.method not in (None, method):
            continue
        path = resolve_key(config, ov.key)
        if path is None:
            if ov.method is None:
                continue  # checked across methods by expand_jobs
            raise JobError(f"--set {ov.text}: {method}'s config has no field {ov.key!r}"
                           f"{_close(ov.key, config)}")
        hint = _field_hint(config, path)
        vals = []
        for raw in ov.values:
            try:
                v = coerce(raw, hint)
                with_value(config, path, v)  # runs the config's own validation
            except (TypeError, ValueError) as exc:
                raise JobError(f"--set {ov.text}: bad value {raw!r} for {method} {path} "
                               f"({str(exc).splitlines()[0]})") from None
            vals.append(v)
        out.append((path, vals))
    return out


def config_diff(config, base) -> dict[str, Any]:
    """Dotted path -> value of the fields where ``config`` differs from ``base`` (device aside)."""
    a, b = leaf_paths(config), leaf_paths(base)
    return {p: to_plain(v) for p, v in a.items()
            if p not in HASH_EXCLUDED and to_plain(v) != to_plain(b.get(p, object()))}


# ---------------------------------------------------------------------------- jobs
@dataclass(frozen=True, eq=False)
class Job:
    method: str
    aoi: str
    seed: int
    preset: str
    config: Any
    config_dict: dict
    config_hash: str
    run_hash: str
    diff: dict
    data_root: str
    data_preset: str | None  # synthetic data preset, None for a user's data root
    inputs: dict = field(default_factory=dict, repr=False)
    device: str = "cpu"
    protocol: str = "eogs"

    @property
    def key(self) -> tuple[str, str, int, str]:
        return (self.method, self.aoi, self.seed, self.config_hash)

    @property
    def dirname(self) -> str:
        return f"{self.seed}-{self.run_hash[:8]}"

    @property
    def label(self) -> str:
        extra = "".join(f" {k.rsplit('.', 1)[-1]}={v}" for k, v in self.diff.items())
        return f"{self.method} {self.aoi} seed {self.seed}{extra}"


def base_configs(methods: list[str], preset: str) -> dict[str, Any]:
    """Each method's default config for ``preset``; one-line error for an unknown preset."""
    from methods.registry import get

    out = {}
    for m in methods:
        try:
            out[m] = get(m).default_config(preset)
        except (KeyError, ValueError) as exc:
            raise JobError(f"method {m}: preset {preset!r}: {str(exc).strip(chr(39))}") from None
    return out


def method_configs(methods: list[str], preset: str, sets: list[str], device: str = "cpu"
                   ) -> list[tuple[str, Any, dict]]:
    """(method, config, diff vs the preset default) for every method and sweep point."""
    from methods.registry import available

    names = available()
    overrides = parse_sets(sets, names)
    for ov in overrides:
        if ov.method is not None and ov.method not in methods:
            raise JobError(f"--set {ov.text}: method {ov.method} is not among --methods "
                           f"({', '.join(methods)})")
    bases = base_configs(methods, preset)
    for ov in overrides:
        if ov.method is None and not any(resolve_key(c, ov.key) for c in bases.values()):
            near = "".join(_close(ov.key, c) for c in list(bases.values())[:1])
            raise JobError(f"--set {ov.text}: no selected method ({', '.join(methods)}) has a "
                           f"config field {ov.key!r}{near}")
    out = []
    for m in methods:
        base = bases[m]
        if "device" in {f.name for f in dataclasses.fields(base)}:
            base = dataclasses.replace(base, device=device)
        ovs = method_overrides(m, base, overrides)
        paths = [p for p, _ in ovs]
        for combo in itertools.product(*[vals for _, vals in ovs]):
            cfg = base
            for p, v in zip(paths, combo):
                cfg = with_value(cfg, p, v)
            out.append((m, cfg, config_diff(cfg, base)))
    return out


def expand_jobs(methods: list[str], aois: list[str], seeds: list[int], preset: str,
                sets: list[str], data_root, data_preset: str | None = None,
                device: str = "cpu", protocol: str = "eogs") -> list[Job]:
    """Every (method config, AOI, seed) job, AOI by AOI (so each AOI is read once), then in
    the order of ``methods`` (a method another one reuses the checkpoint of comes first), then
    by seed; duplicates removed."""
    configs = method_configs(methods, preset, sets, device)
    jobs, seen = [], set()
    inputs = {aoi: aoi_inputs(data_root, aoi) for aoi in aois}
    for aoi in aois:
        fp = fingerprint(inputs[aoi])
        for m, cfg, diff in configs:
            cdict = to_plain(cfg)
            chash = config_hash(cdict)
            rhash = sha256_text(canonical_json({"method": m, "config": chash, "inputs": fp,
                                                "protocol": protocol}))
            for seed in seeds:
                job = Job(method=m, aoi=aoi, seed=int(seed), preset=preset, config=cfg,
                          config_dict=cdict, config_hash=chash, run_hash=rhash, diff=diff,
                          data_root=str(data_root), data_preset=data_preset,
                          inputs=inputs[aoi], device=device, protocol=protocol)
                if (job.key, rhash) not in seen:
                    seen.add((job.key, rhash))
                    jobs.append(job)
    from methods.registry import get

    # a method whose checkpoint another selected method reuses runs first on each AOI
    sources = {getattr(get(m), "checkpoint_source", None) for m in methods}
    order = {m: (m not in sources, i) for i, m in enumerate(methods)}
    jobs.sort(key=lambda j: (aois.index(j.aoi), order[j.method], j.seed))
    return jobs


def parse_seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise JobError(f"--seeds {text!r}: expected comma-separated integers") from None
    if not seeds:
        raise JobError("--seeds: no seed given")
    if any(s < 0 for s in seeds):
        raise JobError(f"--seeds {text!r}: seeds must be >= 0")
    return list(dict.fromkeys(seeds))
