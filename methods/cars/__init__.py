"""``cars``: CNES's CARS multi-view stereo pipeline as a classical anchor (docs/classical.md).

CARS is not a dependency of the suite: its pins clash with ``constraints.txt`` (pandas < 3 through
geoutils, affine <= 3.0.0 through shareloc), so it lives in an environment of its own and the
method runs its ``cars`` command (``$HLCBENCH_CARS``, else ``cars`` on ``PATH``) as a
subprocess. Where it is not found, :meth:`CARSMethod.setup` says so in one line.

The one method that reads and writes files: CARS works from files by nature. It writes the
training views (image + RPC tags) and a CARS configuration into a temporary folder, runs CARS
there and reads its ``dsm/dsm.tif`` and ``dsm/filling.tif`` back; the folder is removed after a
success and kept (its log named in the error) after a failure.
"""
