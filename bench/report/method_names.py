"""The methods as the report prints them: the paper's row order and the name the paper would
print for each registered method, one mapping for every table, figure and rendering (Markdown,
LaTeX, the HTML page and the tables' CSV).

Records, run folders, ``bench.results.load``'s ``method`` column and the command line keep the
registry names (``hlcgs-no-rm``): they are identifiers a user types; only what a reader of the
report sees is the display name (``HLC-GS w/o RM``). A method the suite does not know (a user's
own) is printed under its registry name.
"""
from __future__ import annotations

# Row order of the tables: the paper's (classical stereo, the other Gaussian methods, EOGS and
# its variants, the HLC-GS family), then any other method alphabetically.
METHOD_ORDER = ("cars", "3dgs", "2dgs", "2dgs-stereo", "sat2dgs", "eogs", "eogs-eq1",
                "eogs-replacement", "eogs-stereo", "dispersion-reg", "hlcgs-no-rm",
                "hlcgs-no-drc", "hlcgs-no-sls", "hlcgs", "hlcgs-eq1", "hlcgs-replacement",
                "hlcgs-stereo")

# The paper's names (its tables 1-2 and the ablation, section 4-5) and, for the suite's own
# variants, names in the same style: "w/o" for an ablation, "(eq. 1)" for the paper's eq. 1
# readout, "+ Replacement" for the post-hoc dominant-height readout, "(stereo start)" for a
# model started from a `cars` DSM (docs/stereo.md).
DISPLAY_NAMES = {
    "cars": "CARS",
    "3dgs": "3DGS",
    "2dgs": "2DGS",
    "sat2dgs": "Sat-2DGS",
    "eogs": "EOGS",
    "eogs-eq1": "EOGS (eq. 1)",
    "eogs-replacement": "EOGS + Replacement",
    "dispersion-reg": "Height-dispersion reg.",
    "hlcgs-no-rm": "HLC-GS w/o RM",
    "hlcgs-no-drc": "HLC-GS w/o DRC",
    "hlcgs-no-sls": "HLC-GS w/o SLS",
    "hlcgs": "HLC-GS",
    "hlcgs-eq1": "HLC-GS (eq. 1)",
    "hlcgs-replacement": "HLC-GS + Replacement",
    "eogs-stereo": "EOGS (stereo start)",
    "hlcgs-stereo": "HLC-GS (stereo start)",
    "2dgs-stereo": "2DGS (stereo start)",
}


def display_name(method: str) -> str:
    """The name a table prints for the registered ``method`` (its own name when unknown)."""
    return DISPLAY_NAMES.get(method, method)


def method_sort_key(method: str):
    """Sort key of :data:`METHOD_ORDER`, unknown methods after it by name."""
    return (METHOD_ORDER.index(method) if method in METHOD_ORDER else len(METHOD_ORDER), method)
