"""Jobs of ``bench run``: every (method config, AOI, seed) to train and evaluate, expanded from
the method presets, the ``--set`` overrides and sweeps (:mod:`bench.overrides`) and hashed
(:mod:`bench.hashing`).

``--set`` overrides address fields of a method's (possibly nested) config dataclass by dotted
key (:mod:`bench.config_paths`):

* ``hlcgs.tau_c=0.35,0.40`` -- the ``hlcgs`` config only (the prefix is a method name);
* ``schedule.iterations=100`` -- every selected method whose config has that field;
* a key is a full dotted path (``schedule.iterations``) or, when unambiguous, the tail of one
  (``iterations``, ``tau_c``);
* comma-separated values (commas inside ``()`` / ``[]`` do not split) sweep: one job per value,
  and the cartesian product over several swept keys.

Values are parsed by the field's type hint (bool, int, float, str, None, tuples, Literal;
:mod:`bench.coercion`). Every error is a :class:`~bench.errors.JobError` with a one-line message,
raised before any work starts. A job's ``run_hash`` covers the method, its config hash, the
evaluation protocol and the fingerprint of the AOI's input files, so the same AOI name from two
data roots (e.g. the ``tiny`` and ``small`` synthetic presets) never shares a run folder.
"""
from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass, field
from typing import Any

from bench.config_paths import config_diff, resolve_key, with_value
from bench.errors import JobError
from bench.hashing import (canonical_json, config_hash, fingerprint, input_digests, sha256_text,
                           to_plain)
from bench.overrides import close_keys, method_overrides, parse_sets
from bench.prior_files import checked_file, is_file_source
from bench.tiling import Tile, Tiling
from bench.view_subset import check_views
from methods.config_tree import hash_neutral_defaults

TILES_SUFFIX = ".tiles"  # <run>.tiles/<tile>/: the run folders of a tiled run's tiles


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
    grid_gsd: float | None = None  # DSM cell size of an AOI without truth (None: the reader's)
    threads: int = 0  # torch threads of the job (0: torch's default); not part of any hash
    curve_every: int = 0  # evaluate the DSM every N training steps for the record (0: never)
    # write a resume point every N steps (bench/resume.py; 0: only at curve points); no hash
    checkpoint_every: int = 0
    # the AOI's folder under data_root when it is not named like the AOI: a synthetic scene
    # STYLE@N lives in folder STYLE of its data seed's root (bench/scenes.py)
    data_aoi: str | None = None
    # a tiled run (docs/tiles.md): its tiling, in the run hash; the job of one of its tiles
    # also has that tile (bench/tile_jobs.py), the job without one merges the tiles' mosaic
    tiling: Tiling | None = None
    tile: Tile | None = None
    # a stereo start from a DSM GeoTIFF (docs/stereo.md): its absolute path and sha256, which
    # is in the run hash ("" for none, or for a start from another method's run)
    prior_file: str = ""
    prior_digest: str = ""
    # the few-view protocol (bench/view_subset.py): train on this many of the AOI's training
    # views, spread in direction (0: all); in the run hash when set
    views: int = 0

    @property
    def folder(self) -> str:
        """The AOI folder under ``data_root`` that holds the job's input files."""
        return self.data_aoi or self.aoi

    @property
    def key(self) -> tuple[str, str, int, str]:
        return (self.method, self.aoi, self.seed, self.config_hash)

    @property
    def is_mosaic(self) -> bool:
        """The job that merges a tiled run's tiles (its record is the AOI's)."""
        return self.tiling is not None and self.tile is None

    @property
    def dirname(self) -> str:
        """The run folder under ``<out>/<AOI>/<method>/``; a tile's is in the folder
        ``<run>.tiles/`` beside its run's."""
        run = f"{self.seed}-{self.run_hash[:8]}"
        return run if self.tile is None else f"{run}{TILES_SUFFIX}/{self.tile.name}"

    @property
    def training_seed(self) -> int:
        """The seed the method trains with: the job's, or the one its tile derives from it."""
        return self.seed if self.tile is None else self.tile.seed(self.seed)

    @property
    def label(self) -> str:
        extra = "".join(f" {k.rsplit('.', 1)[-1]}={v}" for k, v in self.diff.items())
        where = "" if self.tile is None else f" tile {self.tile.name}"
        return f"{self.method} {self.aoi}{where} seed {self.seed}{extra}"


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
            near = "".join(close_keys(ov.key, c) for c in list(bases.values())[:1])
            raise JobError(f"--set {ov.text}: no selected method ({', '.join(methods)}) has a "
                           f"config field {ov.key!r}{near}")
    from methods.registry import get

    out = []
    for m in methods:
        base = bases[m]
        if "device" in {f.name for f in dataclasses.fields(base)}:
            base = dataclasses.replace(base, device=device)
        validate = get(m).validate_config
        _validated(m, base, validate, f"preset {preset!r}")
        ovs = method_overrides(m, base, overrides, validate)
        paths = [p for p, _ in ovs]
        for combo in itertools.product(*[vals for _, vals in ovs]):
            cfg = base
            for p, v in zip(paths, combo):
                cfg = with_value(cfg, p, v)
            diff = config_diff(cfg, base)
            _validated(m, cfg, validate, " ".join(f"{k}={v}" for k, v in diff.items()))
            out.append((m, cfg, diff))
    return out


def _validated(method: str, config, validate, what: str) -> None:
    """``validate(config)``'s ValueError as a one-line JobError naming the method and the
    field."""
    try:
        validate(config)
    except ValueError as exc:
        raise JobError(f"method {method} ({what}): {str(exc).splitlines()[0]}") from None


def expand_jobs(methods: list[str], aois: list[str], seeds: list[int], preset: str,
                sets: list[str], data_root, data_preset: str | None = None,
                device: str = "cpu", protocol: str = "eogs",
                grid_gsd: float | None = None, threads: int = 0,
                curve_every: int = 0, locations: dict | None = None,
                checkpoint_every: int = 0, tilings: dict | None = None,
                views: int = 0) -> list[Job]:
    """Every (method config, AOI, seed) job, AOI by AOI (so each AOI is read once), then in
    the order of ``methods`` (a method another one reuses the checkpoint of comes first), then
    by seed; duplicates removed.

    An AOI's files are ``<data_root>/<kind>/<AOI>/``, or where ``locations`` puts it: AOI ->
    (data root, AOI folder), so that one run can mix the built-in synthetic scenes of several
    data seeds (:func:`bench.synthetic.ensure_scene`). The input files are hashed relative to
    that root, so a scene hashes as the same files under a ``--data-root`` would.

    ``curve_every`` > 0 asks for an accuracy curve in the record; it enters the run hash (a run
    with a curve is another run folder than one without), but not the config hash: the curve is
    reporting only and never changes what the method computes. ``checkpoint_every`` > 0 writes
    a resume point every that many steps (:mod:`bench.resume`); it enters no hash, since a
    resumed job computes what an uninterrupted one does. ``tilings``: AOI -> the
    :class:`~bench.tiling.Tiling` its jobs are tiled with (an AOI not in it runs whole); it
    enters the run hash (:mod:`bench.tile_jobs` then adds the tiles' jobs). A config asking for a
    stereo start from a DSM GeoTIFF (:meth:`methods.base.Method.prior_source`) has the file
    checked here (:func:`bench.prior_files.checked_file`) and its sha256 in the run hash.
    ``views`` > 0: every job trains on that many of the AOI's training views
    (:mod:`bench.view_subset`); it enters the run hash."""
    if curve_every < 0:
        raise JobError(f"--curve-every {curve_every}: must be >= 0")
    if checkpoint_every < 0:
        raise JobError(f"--checkpoint-every {checkpoint_every}: must be >= 0")
    views = check_views(views)
    configs = method_configs(methods, preset, sets, device)
    from methods.registry import get

    priors = {id(cfg): get(m).prior_source(cfg) for m, cfg, _ in configs}
    jobs, seen = [], set()
    where = {aoi: (locations or {}).get(aoi, (data_root, aoi)) for aoi in aois}
    inputs = {aoi: input_digests(*where[aoi]) for aoi in aois}
    for aoi in aois:
        fp = fingerprint(inputs[aoi])
        for m, cfg, diff in configs:
            cdict = to_plain(cfg)
            chash = config_hash(cdict, hash_neutral_defaults(cfg))
            identity = {"method": m, "config": chash, "inputs": fp, "protocol": protocol}
            # a grid_gsd or a curve enters the hash only when set, so the hashes of other runs
            # stay
            if grid_gsd:
                identity["grid_gsd"] = grid_gsd
            if curve_every:
                identity["curve_every"] = int(curve_every)
            if views:
                identity["views"] = int(views)
            tiling = (tilings or {}).get(aoi)
            if tiling is not None:
                identity["tiling"] = tiling.identity()
            source, prior_file, prior_digest = priors[id(cfg)], "", ""
            if source and is_file_source(source):
                prior_file, prior_digest = checked_file(source, inputs[aoi],
                                                        f"method {m} on AOI {aoi}")
                identity["prior"] = prior_digest
            rhash = sha256_text(canonical_json(identity))
            for seed in seeds:
                job = Job(method=m, aoi=aoi, seed=int(seed), preset=preset, config=cfg,
                          config_dict=cdict, config_hash=chash, run_hash=rhash, diff=diff,
                          data_root=str(where[aoi][0]), data_preset=data_preset,
                          inputs=inputs[aoi], device=device, protocol=protocol,
                          grid_gsd=grid_gsd, threads=threads, curve_every=int(curve_every),
                          checkpoint_every=int(checkpoint_every),
                          data_aoi=None if where[aoi][1] == aoi else where[aoi][1],
                          tiling=tiling, prior_file=prior_file, prior_digest=prior_digest,
                          views=int(views))
                if (job.key, rhash) not in seen:
                    seen.add((job.key, rhash))
                    jobs.append(job)
    # a method whose checkpoint (or, for a stereo start, DSM) another selected method reuses
    # runs first on each AOI
    sources = {get(m).checkpoint_source for m in methods}
    sources |= {p for p in priors.values() if p and not is_file_source(p)}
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
