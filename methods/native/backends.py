"""The one backend resolver of the native ops (the rasterizer and the layer walk): which
implementation a call runs, "torch" (the exact reference) or a native one ("cpu", "cuda"), and the
one warning per native backend when "auto" has to fall back because it did not build
(:func:`methods.native.build.fallback_warning`)."""
from __future__ import annotations

import warnings

from methods.native import build

_warned: set[str] = set()  # the native backends whose fallback was warned about (once each)


def resolve(backend: str, choices: tuple[str, ...], native: str, native_ok: bool, what: str,
            needs: str, got: str) -> str:
    """The backend a call of ``what`` runs.

    ``backend`` must be one of ``choices``; ``native`` is the native backend for the tensors'
    device ("cpu" or "cuda") and ``native_ok`` whether their dtype / device suit it. "torch"
    forces the reference; a named native backend must suit the tensors (else a ValueError "needs
    ``needs``, got ``got``") and loads (else :class:`~methods.native.build.NativeBuildError`);
    "auto" takes the native one when the tensors suit it and it builds, with one warning per
    backend when it does not, and the reference otherwise (e.g. float64 for gradcheck)."""
    if backend not in choices:
        raise ValueError(f"{what}: backend must be one of {choices}, got {backend!r}")
    if backend == "torch":
        return "torch"
    if backend != "auto":
        if backend != native or not native_ok:
            raise ValueError(f"{what}: backend {backend!r} needs {needs}, got {got}")
        (build.load_cpu if backend == "cpu" else build.load_cuda)()
        return backend
    if not native_ok:
        return "torch"
    if (build.cpu_available if native == "cpu" else build.cuda_available)():
        return native
    if native not in _warned:
        _warned.add(native)
        warnings.warn(build.fallback_warning(native, what), RuntimeWarning, stacklevel=4)
    return "torch"
