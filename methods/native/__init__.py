"""Native code behind the front-ends: the extension build (:mod:`.build`), the rasterizer ops
(:mod:`.raster_ops`) and the height-layer walk op (:mod:`.layer_ops`). Only the rasterizer
front-end (``methods/eogs/rasterizer.py``) and the layer library's backend
(``methods/layers/backend.py``) import this package (tests/test_methods_dependencies.py)."""
