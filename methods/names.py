"""Names of what the methods export and of the files the harness writes them to: the keys of
:attr:`methods.base.DSMResult.diagnostics` that the harness and the reports look for, and the
files of a run folder. A leaf (it imports only :mod:`re`), so methods, harness and reports share
one spelling of each; and the one rule for the AOI and method names that become folder and file
names (:func:`name_problem`).

A run folder (``<out>/<AOI>/<method>/<seed>-<run hash, 8 hex>/``, :mod:`bench.records`) holds::

    dsm.tif            the exported DSM on the AOI's DSM grid
    diag_<name>.tif    one per diagnostic raster, on the same grid
    error.tif          registered prediction - truth on the truth grid (AOIs with truth only)
    error_H_dom.tif    the dominant height H_dom scored as a DSM (when the method exports it)
    coverage.tif       1 where the model covers a cell (OPACITY >= 0.05), else 0 (when the method
                       exports OPACITY); what the evaluation's completeness counts
    checkpoint.pt      torch.save of Method.state_dict()
    record.json        the run record, written last (docs/data.md, "Run folders")
"""
import re

# Diagnostic rasters of every Gaussian method (methods/eogs/method.py), per DSM cell.
OPACITY = "opacity"  # accumulated opacity of the nadir render, in [0, 1]
SIGMA_H = "sigma_h"  # opacity-weighted altitude spread along the nadir ray, metres

# Diagnostic rasters of the height-layer methods (methods/layers/diagnostics.py), per DSM cell.
H_DOM = "H_dom"  # dominant-layer height h_bar_m, metres (HLC-GS sec. 3.2, after eq. 4)
C_DOM = "C_dom"  # dominant-layer confidence (eq. 5)
G_DOM = "G_dom"  # dominant-layer gap to the runner-up (eq. 5)
R_HLC = "R_HLC"  # risk map (eq. 7)
LAYER_DIAGNOSTICS = (H_DOM, C_DOM, G_DOM, R_HLC)
R_HLC_PRE = "R_HLC_pre"  # hlcgs: R_HLC of the model at T_start, before HLC's first update
REPLACED = "replaced"  # eogs- / hlcgs-replacement: share of a cell's nadir pixels that took H_dom
FILLED = "filled"  # cars: 1 where CARS filled the cell (dsm/filling.tif > 1), 0 where matched

# Units of the diagnostics (GeoTIFF band units; "1": dimensionless).
UNITS = {OPACITY: "1", SIGMA_H: "metre", H_DOM: "metre", C_DOM: "1", G_DOM: "1", R_HLC: "1",
         R_HLC_PRE: "1", REPLACED: "1", FILLED: "1"}

# Files of a run folder.
DSM_FILE = "dsm.tif"
ERROR_FILE = "error.tif"
COVERAGE_FILE = "coverage.tif"
CHECKPOINT_FILE = "checkpoint.pt"
RECORD_FILE = "record.json"


def diagnostic_file(name: str) -> str:
    """The GeoTIFF of diagnostic raster ``name``."""
    return f"diag_{name}.tif"


def diagnostic_error_file(name: str) -> str:
    """The error map of diagnostic ``name`` scored as a DSM (``error_H_dom.tif``)."""
    return f"error_{name}.tif"


# AOI and method names become folder and file names (<out>/<AOI>/<method>/, <AOI>_dsm.png): so no
# '/', no '..', no hidden name. `data import --aoi`, the data root's AOI folders, run records,
# thresholds files and the report writers all apply this one rule. One '@' followed by digits may
# end a name: a built-in synthetic scene drawn with another data seed, STYLE@N (bench/scenes.py).
NAME_RULE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*(@[0-9]+)?")
NAME_CHARS = ("use letters, digits, '_', '-' and '.' (a letter or digit first), and at most an "
              "'@' with digits at the end")


def name_problem(name) -> str | None:
    """Why ``name`` cannot be an AOI or method name (a path part), or None when it can."""
    if not isinstance(name, str) or not NAME_RULE.fullmatch(name):
        return f"{name!r:.60} is not a usable name ({NAME_CHARS})"
    return None


def path_part(name, what: str = "name") -> str:
    """``name`` itself when :func:`name_problem` finds nothing, else a ValueError naming
    ``what``: the guard of a writer that puts a name from a record into a path."""
    problem = name_problem(name)
    if problem is not None:
        raise ValueError(f"{what} {problem}")
    return name
