"""Imports every built-in method module so that each registers itself."""
import methods.dispersion_reg.method  # noqa: F401  (dispersion-reg)
import methods.eogs.method  # noqa: F401  (eogs, eogs-fixed)
import methods.hlcgs.method  # noqa: F401  (hlcgs, hlcgs-no-rm, hlcgs-no-drc, hlcgs-no-sls)
import methods.replacement.method  # noqa: F401  (eogs-replacement)
