"""The few-view guard (docs/stereo.md, "When the views are too few"): one line when an AOI's
training views are fewer, or converge less widely, than the photometric methods need, naming
what to use instead (the stereo start, ``cars``). ``bench data verify`` prints it for each AOI,
``bench run`` once per AOI before any work (``bench/cli_run.py``) when a photometric method would train there from
EOGS's fog (a method with :attr:`methods.base.Method.photometric` and no stereo start).

The view count is what the few-view protocol measured on synthetic development scenes
(docs/stereo.md, "Measured": 3 views 4x the error of 10, 5 views 1.5x); the angle is set from
the real Pléiades triplet, not yet measured.
"""
from __future__ import annotations

# fewer training views than this: the photometric methods' heights are poorly constrained
MIN_TRAIN_VIEWS = 5
# a widest convergence angle (of any two training views) below this, degrees: likewise
MIN_WIDEST_DEG = 15.0
ADVICE = ("start them from stereo (eogs-stereo, hlcgs-stereo, or --set stereo=DSM.tif) or "
          "use cars; docs/stereo.md")


def few_view_line(aoi: str, train_views) -> str | None:
    """The guard's one line for an AOI with these training views, None when they suffice."""
    from methods.view_geometry import widest_convergence_deg

    n = len(train_views)
    widest = widest_convergence_deg(train_views)
    short = []
    if n < MIN_TRAIN_VIEWS:
        short.append(f"{n} training view(s), fewer than {MIN_TRAIN_VIEWS}")
    if widest < MIN_WIDEST_DEG:
        short.append(f"widest convergence {widest:.1f} deg, under {MIN_WIDEST_DEG:g}")
    if not short:
        return None
    return (f"{aoi}: few views for the photometric methods ({'; '.join(short)}): "
            f"{ADVICE}")
