"""`bench data import`: a user's own satellite images with RPCs -> an AOI in the EOGS / EO-NeRF
layout (docs/data.md), ready for ``bench run``.

* :mod:`.bounds` -- the AOI's lon / lat bounds box and its ``aoi.geojson`` file;
* :mod:`.sources` -- the input images, their RPCs (GDAL: TIFF tags, ``.RPB``, ``_RPC.TXT``), sun
  angles and dates (GDAL metadata, else a ``--sun`` CSV);
* :mod:`.altitude` -- the altitude range (``--alt-range`` or a user DEM);
* :mod:`.crop` -- the crop window of each image and the RPC shifted to it;
* :mod:`.build` -- the whole import: crops, JSONs, split, summary.

Kept light: :mod:`bench.dataset` imports :mod:`.bounds`.
"""
