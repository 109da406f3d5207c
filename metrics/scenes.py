"""Scenes and their styles, read from AOI names.

An AOI named ``STYLE@N`` is data seed ``N`` of style ``STYLE`` (e.g. ``SYN_DOWNTOWN@3``: the
synthetic generator's downtown style drawn with data seed 3). A plain name is data seed 0 of the
style of that name, so ``SYN_DOWNTOWN`` and ``SYN_DOWNTOWN@2`` are two scenes of one style, and
a real AOI such as ``JAX_004`` is a style with one scene. The paired comparison
(:mod:`metrics.paired`) resamples scenes within these groups.
"""
from __future__ import annotations

from collections.abc import Iterable

from metrics.errors import EvaluationError

SEPARATOR = "@"


def scene_style(aoi: str) -> tuple[str, int]:
    """``(style, data seed)`` of an AOI name (see the module docstring); a malformed name is a
    one-line :class:`EvaluationError`."""
    style, sep, seed = str(aoi).partition(SEPARATOR)
    if not sep:
        if not style:
            raise EvaluationError("scene name: empty AOI name")
        return style, 0
    if not style or SEPARATOR in seed or not seed.isdigit() or str(int(seed)) != seed:
        raise EvaluationError(f"scene name {aoi!r}: expected STYLE or STYLE{SEPARATOR}N with N "
                              "a data seed written as a whole number >= 0 (e.g. "
                              f"SYN_DOWNTOWN{SEPARATOR}3)")
    return style, int(seed)


def style_of(aoi: str) -> str:
    """The style of an AOI name (:func:`scene_style`), or the name itself when it is not one
    (``X@y``): a name that cannot be read as a scene is a style of its own."""
    try:
        return scene_style(aoi)[0]
    except EvaluationError:
        return str(aoi)


def group_by_style(aois: Iterable[str]) -> dict[str, list[str]]:
    """Style -> its AOI names in data-seed order, styles in name order. Two names of one
    scene (``SYN_A`` and ``SYN_A@0``) are an error."""
    seen: dict[tuple[str, int], str] = {}
    for aoi in aois:
        key = scene_style(aoi)
        if key in seen:
            raise EvaluationError(f"scene names {seen[key]!r} and {aoi!r} are the same scene "
                                  f"(style {key[0]}, data seed {key[1]})")
        seen[key] = aoi
    out: dict[str, list[str]] = {}
    for style, seed in sorted(seen):
        out.setdefault(style, []).append(seen[(style, seed)])
    return out


__all__ = ["SEPARATOR", "scene_style", "style_of", "group_by_style"]
