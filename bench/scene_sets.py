"""The protocol's two disjoint sets of synthetic data seeds, declared here and nowhere else
(docs/claim.md, "Development and test scenes"):

* :data:`DEVELOPMENT` -- every choice made by looking at accuracy (a preset, a threshold, a
  schedule, a fix kept or dropped) is made on these scenes only. Data seed 0 (the four built-in
  AOIs) and seed 1 (the development scenes of docs/real-scale.md) are in it.
* :data:`TEST` -- scenes for claims only: nothing is tuned on them.

A seed in neither set is unassigned (exploration; never a claim). ``--aois dev`` /
``--aois test`` and ``--data-seeds dev|test`` of ``bench run`` take the first
:data:`DEFAULT_PER_SET` seeds of a set (:data:`DEFAULT_SEEDS`) for every selected style;
``--data-seeds`` also takes explicit seeds and ranges (:func:`parse_data_seeds`).
"""
from __future__ import annotations

from bench.scenes import scene_name, split_scene

DEVELOPMENT = tuple(range(0, 10))
TEST = tuple(range(100, 110))
SETS = {"dev": DEVELOPMENT, "test": TEST}
SET_NAMES = {"dev": "development", "test": "test"}
DEFAULT_PER_SET = 3
# the scenes `dev` / `test` select: new draws (seed 0 is the plain built-in AOIs, run by default)
DEFAULT_SEEDS = {"dev": DEVELOPMENT[1:1 + DEFAULT_PER_SET], "test": TEST[:DEFAULT_PER_SET]}

assert not set(DEVELOPMENT) & set(TEST), "development and test data seeds overlap"


def seed_set(data_seed: int) -> str | None:
    """``"development"``, ``"test"`` or None (a seed in neither set)."""
    for key, seeds in SETS.items():
        if data_seed in seeds:
            return SET_NAMES[key]
    return None


def scene_set(name: str) -> str | None:
    """Which set the built-in synthetic scene ``name`` (``STYLE`` or ``STYLE@N``) belongs to:
    ``"development"``, ``"test"`` or None; any other AOI (real data, a user's) is in neither."""
    try:
        _, seed = split_scene(name)
    except ValueError:
        return None
    return seed_set(seed)


def parse_data_seeds(text: str) -> list[int]:
    """``--data-seeds``: ``dev`` or ``test`` (:data:`DEFAULT_SEEDS`), or comma-separated seeds
    and inclusive ranges (``1,2,5``, ``1-3``, ``1-3,7``); a one-line ValueError otherwise."""
    text = str(text).strip()
    if text in DEFAULT_SEEDS:
        return list(DEFAULT_SEEDS[text])
    usage = "expected dev, test, or data seeds >= 0 and ranges such as 1,2,5 or 1-3"
    seeds: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        lo, dash, hi = part.partition("-")
        if not all(s.isascii() and s.isdigit() for s in ((lo, hi) if dash else (lo,))):
            raise ValueError(f"--data-seeds {text!r:.60}: {part!r:.20} is not a seed or a range; "
                             f"{usage}")
        first, last = int(lo), int(hi) if dash else int(lo)
        if last < first:
            raise ValueError(f"--data-seeds {text!r:.60}: range {part} is empty (write it "
                             f"{last}-{first})")
        seeds += range(first, last + 1)
    return list(dict.fromkeys(seeds))


def expand_styles(styles: list[str], data_seeds: list[int]) -> list[str]:
    """Every style of ``styles`` drawn with every data seed, style by style:
    ``["SYN_SUBURB"], [0, 2]`` -> ``["SYN_SUBURB", "SYN_SUBURB@2"]``."""
    return [scene_name(s, n) for s in styles for n in data_seeds]
