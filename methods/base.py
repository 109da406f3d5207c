"""The `Method` interface every reconstruction method implements (the registry of names is
:mod:`methods.registry`).

The harness (``bench``) owns the loop::

    method = registry.create("eogs")
    method.setup(scene.for_training(), config, seed)
    for step in range(1, method.num_steps + 1):
        losses = method.train_step(step)
    result = method.export_dsm(scene.grid)

Methods never read or write files: they get a :class:`methods.scene.Scene` and return a
:class:`DSMResult` on a :class:`methods.scene.DSMGrid`. The one exception is the classical
anchor ``cars`` (:mod:`methods.cars`), which runs the file-based CARS pipeline in a temporary
folder of its own (docs/classical.md).

Besides training, a method may start from a finished run of another method (the post-hoc
baselines and readout variants): it names that method in :attr:`Method.checkpoint_source`; the
harness then looks for a finished run of it on the same inputs and seed whose config the method
accepts (:meth:`Method.accepts_checkpoint`, by default every shared config field equal except
:attr:`Method.checkpoint_ignores`), loads its checkpoint and skips training.

A method may also start its training from a DSM (the stereo start, docs/stereo.md): its config
names the source (:meth:`Method.prior_source`), the harness reads that DSM onto the grid and
hands it in on the scene (:attr:`methods.scene.Scene.prior`), never the truth.
"""
from __future__ import annotations

import abc
import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from methods.scene import DSMGrid, Scene


@dataclass
class DSMResult:
    """A DSM on the target grid plus named per-cell diagnostic rasters (all float32, NaN = hole)."""

    elevation: np.ndarray  # (H, W)
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)


class Method(abc.ABC):
    """A DSM reconstruction method. Subclasses set ``name`` and ``config_class``."""

    name: ClassVar[str]
    config_class: ClassVar[type]
    # The registered method whose finished run's checkpoint this one starts from instead of
    # training (None: it trains).
    checkpoint_source: ClassVar[str | None] = None
    # Dotted config paths that may differ from the source run's config (fields that act only
    # after training, e.g. the export readout); used by the default accepts_checkpoint.
    checkpoint_ignores: ClassVar[tuple[str, ...]] = ()
    # True when state_dict() holds everything a training step reads (parameters, optimiser
    # moments, random generators, running statistics), so that the harness may stop a long job
    # and resume it from a state dict bit for bit (bench/resume.py); False: an interrupted job
    # starts again from step 1.
    resumable: ClassVar[bool] = False
    # True for a method whose heights come from fitting the views' pixels (every Gaussian
    # method): the few-view guard of `bench run` speaks for it (docs/stereo.md); False for
    # classical stereo (`cars`), which needs a pair, not many views.
    photometric: ClassVar[bool] = True

    @classmethod
    def default_config(cls, preset: str = "cpu") -> Any:
        """The method's config dataclass for one of :data:`methods.builtin.METHOD_PRESETS`
        (``spec``, ``paper``, ``cpu``, ``tiny``)."""
        return cls.config_class()

    @classmethod
    def accepts_checkpoint(cls, source_config: dict, config) -> bool:
        """Whether a run with ``config`` may start from a finished :attr:`checkpoint_source` run
        whose record's config is ``source_config`` (plain dicts). Default
        (:func:`methods.config_tree.configs_agree`): every shared field holds the same value,
        except :attr:`checkpoint_ignores`."""
        from methods.config_tree import configs_agree

        return configs_agree(source_config, config, tuple(cls.checkpoint_ignores))

    @classmethod
    def prior_source(cls, config) -> str:
        """Where the DSM of a stereo start that ``config`` asks for comes from
        (docs/stereo.md): "" none (the default), a registered method's name (the harness hands
        in the DSM of a finished run of it on the same AOI) or a DSM GeoTIFF's path (read onto
        the grid by the harness). The harness puts it on the scene as
        :attr:`methods.scene.Scene.prior`; the method reads no file."""
        return ""

    @classmethod
    def validate_config(cls, config) -> None:
        """Raise ValueError naming the first bad field of ``config``; ``bench run`` calls it on
        every job's config before any work. Default: :func:`methods.validation.validate_config`
        (finite floats, the config's own ``validate()`` methods, the built-in validators)."""
        from methods.validation import validate_config

        validate_config(config)

    @abc.abstractmethod
    def setup(self, scene: Scene, config, seed: int) -> None:
        """Build the model for a scene (without truth)."""

    @property
    @abc.abstractmethod
    def num_steps(self) -> int:
        """Number of training steps the harness should run."""

    @abc.abstractmethod
    def train_step(self, step: int) -> dict[str, float]:
        """One optimisation step (1-based); returns the loss values."""

    @abc.abstractmethod
    def export_dsm(self, grid: DSMGrid) -> DSMResult:
        """Elevation and diagnostics on ``grid``."""

    @abc.abstractmethod
    def state_dict(self) -> dict:
        """Everything needed to re-export the DSM (checkpoint)."""

    @abc.abstractmethod
    def load_state_dict(self, state: dict) -> None:
        """Restore from :meth:`state_dict` (after :meth:`setup`)."""

    def info(self) -> dict[str, Any]:
        """Model size figures (e.g. Gaussian count, parameter count)."""
        return {}


def config_to_dict(config) -> dict:
    return dataclasses.asdict(config)
