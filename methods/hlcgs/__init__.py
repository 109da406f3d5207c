"""HLC-GS: height-layer consistency on the EOGS backbone (paper section 3), built on the layer
library :mod:`methods.layers` (statistics, risk map, diagnostics, backbone hooks).

* :mod:`.method` -- ``hlcgs`` and its ablations ``hlcgs-no-rm``, ``hlcgs-no-drc``,
  ``hlcgs-no-sls`` (Algorithm 1);
* :mod:`.objective` -- L_HLC (eq. 14) and its eta(t)-weighted terms (eq. 15), from
  :mod:`.dominant_correction` (DRC, eq. 8) and :mod:`.secondary_suppression` (SLS, eqs. 11,
  13), each weighted by the risk map (:mod:`.risk_weighting`);
* :mod:`.gradient_diagnostics` -- at three steps of a run, the gradient norms of each HLC term
  and of EOGS's loss and the share of Omega where DRC can act (``method_info["hlc_gradients"]``).
"""
