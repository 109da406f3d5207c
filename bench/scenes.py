"""Names of the built-in synthetic scenes: a style (``SYN_DOWNTOWN``, the generator's
:data:`bench.synthetic.layout.STYLES`) drawn with a data seed N is the scene ``STYLE@N``; the plain
style name is data seed 0 (the four built-in AOIs), so ``STYLE@0`` is spelt ``STYLE``.

A scene's files are those ``bench data synth --seed N --aois STYLE`` writes: the AOI folder is
the style's, under the cache's ``synthetic/<preset>-seed<N>/``
(:func:`bench.synthetic.ensure_scene`); the scene name is what run folders, records, reports and
thresholds call it. Which data seeds are for development and which for claims is
:mod:`bench.scene_sets`'s.
"""
from __future__ import annotations

from metrics.scenes import SEPARATOR as SEED_MARK  # one mark for the scene names everywhere


def builtin_styles() -> tuple[str, ...]:
    """The generator's styles, in its order (:data:`bench.synthetic.BUILTIN_AOIS`; imported on
    use)."""
    from bench.synthetic.layout import STYLES

    return tuple(STYLES)


def scene_name(style: str, data_seed: int) -> str:
    """The canonical name of ``style`` drawn with ``data_seed`` (the plain style for seed 0)."""
    return style if data_seed == 0 else f"{style}{SEED_MARK}{data_seed}"


def split_scene(name: str) -> tuple[str, int]:
    """(style, data seed) of a built-in synthetic scene name ``STYLE`` or ``STYLE@N``, as a user
    types it (``@03`` is accepted and read as 3; :func:`metrics.scenes.scene_style` reads the
    canonical names of records); a one-line ValueError naming what is wrong with any other
    text."""
    styles = builtin_styles()
    style, mark, seed_text = str(name).partition(SEED_MARK)
    if style not in styles:
        where = f"{name:.60}: " if mark else ""
        raise ValueError(f"{where}unknown AOI {style:.60}; available: {', '.join(styles)} "
                         f"(or STYLE{SEED_MARK}N, a style drawn with data seed N)")
    if not mark:
        return style, 0
    if not seed_text:
        raise ValueError(f"{name:.60}: no data seed after '{SEED_MARK}' (STYLE{SEED_MARK}N, N an "
                         "integer >= 0)")
    if not seed_text.isascii() or not seed_text.isdigit():
        raise ValueError(f"{name:.60}: data seed {seed_text:.20} is not an integer >= 0 "
                         f"(STYLE{SEED_MARK}N)")
    return style, int(seed_text)


def canonical_scene(name: str) -> str:
    """``name`` spelt as records spell it (``SYN_SUBURB@0`` and ``SYN_SUBURB@00`` are
    ``SYN_SUBURB``, ``SYN_SUBURB@03`` is ``SYN_SUBURB@3``); ValueError as :func:`split_scene`."""
    return scene_name(*split_scene(name))


def scene_folder(aoi: str, synthetic: bool) -> str:
    """The AOI folder under the data root that holds ``aoi``'s files: the style of a built-in
    synthetic scene (``synthetic``: it came from the built-in default, no ``--data-root``), else
    the AOI's own name."""
    if not synthetic or SEED_MARK not in aoi:
        return aoi
    try:
        return split_scene(aoi)[0]
    except ValueError:
        return aoi
