"""The CPU tile kernels against the ones before them (the 16-lane row kernels of commit
``benchmarks.raster_baseline.DEFAULT_REV``, built beside today's from git): the forward is
bit-identical (features, opacity, contributor lists, pair count), with and without lists, and the
gradients agree to float32 rounding (they are summed in another order). The earlier kernels test
every pixel of each Gaussian's support box, so a pixel the exact row spans wrongly left out would
show here. Skipped without git or that commit (e.g. an installed wheel)."""
import math
import shutil

import pytest
import torch

from methods.eogs.raster_torch import random_scene
from methods.eogs.rasterizer import rasterize
from methods.native import build as native_build

baseline = pytest.importorskip("benchmarks.raster_baseline")


@pytest.fixture(scope="module", autouse=True)
def built():
    if shutil.which("c++") is None or shutil.which("git") is None:
        pytest.skip("needs a C++ compiler and git")
    native_build.load_cpu()
    try:
        baseline.load()
    except FileNotFoundError as exc:
        pytest.skip(str(exc))


def _elongated(n, W, H, seed):
    """n Gaussians with elongated conics (rho^2 = b^2 / ac in [0.99, 0.9987], on both sides of the
    0.998 above which the spans give way to the box's rows; closer to 1, float32 gradients are
    ill-conditioned in either kernel), half of them centred up to 10 images away with reaches
    into the image."""
    g = torch.Generator().manual_seed(seed)

    def u(*s):
        return torch.rand(*s, generator=g, dtype=torch.float64)

    far = u(n) < 0.5
    means = torch.stack([u(n) * W, u(n) * H], 1)
    means[far] += (u(int(far.sum()), 2) - 0.5) * 20 * max(W, H)
    rho2 = 1 - 10 ** (-2 - 0.9 * u(n))
    s1 = torch.where(far, (means[:, 0] - W / 2).abs() + W, 2 + 30 * u(n)) ** 2
    s2 = 0.2 + 2 * u(n)
    sxy = torch.sqrt(rho2 * s1 * s2) * torch.where(u(n) < 0.5, 1.0, -1.0)
    th = u(n) * math.pi
    c, s = torch.cos(th), torch.sin(th)
    # rotate [[s1, sxy], [sxy, s2]] by th, then invert
    a11 = c * c * s1 - 2 * c * s * sxy + s * s * s2
    a22 = s * s * s1 + 2 * c * s * sxy + c * c * s2
    a12 = c * s * (s1 - s2) + (c * c - s * s) * sxy
    det = a11 * a22 - a12 * a12
    conics = torch.stack([a22 / det, -a12 / det, a11 / det], 1)
    opac = 0.01 + 0.98 * u(n)
    return [t.float().contiguous() for t in (means, conics, opac, u(n, 3), 100 * u(n))]


# name: (scene, width, height, whether float32 gradients are well-conditioned enough to compare:
# not for the elongated far-away Gaussians, whose float32 gradients in either kernel are off from
# float64 by more than their own size, so that only the summation orders would be compared)
SCENES = {
    "small": lambda: (random_scene(90, 70, 1200, radius=(0.3, 12.0), seed=3, margin=10.0), 90, 70,
                      True),
    "dense": lambda: (random_scene(128, 96, 6000, radius=(2.0, 4.0), opacity=(0.5, 0.99), seed=4),
                      128, 96, True),
    "elongated": lambda: (_elongated(800, 80, 64, seed=5), 80, 64, False),
}


@pytest.mark.parametrize("name", list(SCENES))
@pytest.mark.parametrize("K", [0, 16])
def test_forward_bit_identical_and_gradients_close(name, K):
    (m, c, o, f, alt), W, H, grads = SCENES[name]()
    C = f.shape[1]
    g = torch.Generator().manual_seed(7)
    gf, go = torch.randn(H, W, C, generator=g), torch.randn(H, W, generator=g)
    bg = torch.zeros(C)
    ins = [t.clone().requires_grad_(True) for t in (m, c, o, f)]
    r = rasterize(*ins, alt, W, H, background=bg, num_contributors=K, backend="cpu")
    torch.autograd.backward([r.features, r.opacity], [gf, go])
    (bf, bo, bc, bp), bgrads = baseline.render_step(m, c, o, f, alt, W, H, bg, gf, go, K)
    assert int(r.pairs) == int(bp) > 0
    assert torch.equal(r.features, bf) and torch.equal(r.opacity, bo)
    if K:
        assert torch.equal(r.contributors, bc)
    for t, b in zip(ins, bgrads if grads else []):
        scale = float(b.abs().max())
        assert scale > 0
        torch.testing.assert_close(t.grad, b, rtol=1e-5, atol=1e-6 * scale)
