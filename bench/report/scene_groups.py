"""How the report's per-AOI tables group their AOIs: by style, the way the paper groups its
scenes (docs/evaluation.md, "Scenes, styles and the three levels").

Scenes ``STYLE``, ``STYLE@1``, ``STYLE@2`` ... are data seeds of one style
(:mod:`metrics.scenes`); a table gives such a style one row or column block, ``style STYLE``
(mean over its scenes of each scene's mean over seeds, ± the spread over its scenes and seeds),
and a style of one scene (every real AOI, each built-in AOI of the default run) the scene's own
name. ``bench report --per-scene`` asks for one block per scene instead.
"""
from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from metrics.errors import EvaluationError
from metrics.scenes import group_by_style


@dataclass(frozen=True)
class SceneGroup:
    """``scenes`` of ``style`` that a table shows as one block, in data-seed order."""

    style: str
    scenes: tuple[str, ...]

    @property
    def is_style(self) -> bool:
        """Several scenes: the block is the style's, not a scene's."""
        return len(self.scenes) > 1

    @property
    def label(self) -> str:
        """``style STYLE`` for several scenes (the paired tables' row name), else the scene."""
        return f"style {self.style}" if self.is_style else self.scenes[0]


def scene_groups(aois: Iterable[str], per_scene: bool = False) -> list[SceneGroup]:
    """The blocks of a table over ``aois``: one per style (styles in name order, scenes by data
    seed), or with ``per_scene`` one per scene in the same order. When the names cannot be
    read as scenes of styles (a malformed ``X@Y``, two names of one scene), every AOI is its
    own block, in name order, as the tables were before styles."""
    aois = list(dict.fromkeys(aois))
    try:
        styles = group_by_style(aois)
    except EvaluationError:
        styles = {a: [a] for a in sorted(aois)}
    if per_scene:
        return [SceneGroup(s, (a,)) for s, names in styles.items() for a in names]
    return [SceneGroup(s, tuple(names)) for s, names in styles.items()]


def groups_note(aois: Iterable[str], per_scene: bool = False) -> str | None:
    """The note naming the scenes of each style of several scenes among ``aois``, or None when
    there is none."""
    styles = [g for g in scene_groups(aois) if g.is_style]
    if not styles:
        return None
    how = ("each scene and then each style" if per_scene else
           "one block per style (bench report --per-scene shows each scene)")
    return (f"Scenes of one style: {how}; "
            + "; ".join(f"{g.label} = {', '.join(g.scenes)}" for g in styles) + ".")


def group_stats(by_aoi: dict, group: SceneGroup, key: str) -> tuple[float | None, float | None]:
    """Mean and sample standard deviation of metric ``key`` over a block's runs
    (``by_aoi``: AOI -> runs of one method, :meth:`Selection.by_aoi`). A scene: over its seeds
    (:func:`~bench.report.runs.metric_stats`). A style: the mean over its scenes of each
    scene's mean over seeds (every scene counts once, like the paired style estimate), ± the
    standard deviation over all its runs (scenes x seeds: the scene-to-scene and the
    seed-to-seed spread together); (None, None) unless every scene of the style has a value."""
    from bench.report.runs import metric_stats

    stats = [metric_stats(by_aoi.get(a, []), key) for a in group.scenes]
    if not group.is_style:
        return stats[0][0], stats[0][1]
    if any(mean is None for mean, _, _ in stats):
        return None, None
    vals = [float(r.metrics[key]) for a in group.scenes for r in by_aoi[a]
            if r.metrics and r.metrics.get(key) is not None and math.isfinite(float(r.metrics[key]))]
    mean = float(np.mean([m for m, _, _ in stats]))
    return mean, (float(np.std(vals, ddof=1)) if len(vals) > 1 else None)
