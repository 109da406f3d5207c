"""The height-layer library: what the methods built on HLC-GS's height layers share (HLC-GS,
its ablations, the height-dispersion baseline and the post-hoc replacement), on top of the EOGS
backbone. A library, not a method: it registers nothing.

* :mod:`.config` -- :class:`HLCConfig`, the thresholds, weights and schedule (the ``hlc``
  section of the layer methods' configs); :mod:`.schedule` -- eta(t) of eq. 15;
* :mod:`.contributors` -- the per-pixel contributor lists the statistics read;
* :mod:`.statistics` -- :func:`layer_statistics` and :func:`height_dispersion`, returning a
  :class:`.layer_stats.LayerStats`; the formulas by the paper's modules: :mod:`.risk_map`
  (RM, eqs. 2-3, 6-7), :mod:`.dominant_layer` (eqs. 4-5), :mod:`.secondary_layers`
  (eqs. 9, 10, 12);
* the walk over the lists: :mod:`.walk_torch` (PyTorch) and, through :mod:`.backend`, the
  native one (csrc/layers_cpu.cpp), both returning a :class:`.pixel_walk.PixelWalk`;
* :mod:`.diagnostics` -- the layer rasters on the DSM grid; :mod:`.backbone` -- the EOGS
  subclass with the hooks that list contributors and export those rasters;
* :mod:`.replacement` -- the post-hoc dominant-height readout and the mixin that exports a
  layer method's DSM with it (``eogs-replacement``, ``hlcgs-replacement``).

The HLC-GS losses built on these statistics are :mod:`methods.hlcgs`'s.
"""
