// Shared per-pair math of the surfel (2-D Gaussian) rasterizer on the affine camera: one
// definition for the C++ (OpenMP) backend (surfel_cpu.cpp) and the CUDA kernels
// (surfel_cuda.cu). The rule is methods/surfels/raster_torch.py's docstring (docs/surfels.md):
//   * per surfel, in pixel units: centre c, B^-1 (row-major), plane (q_a, e_u,a, e_v,a), opacity;
//     (s, t) = B^-1 (pixel centre - c) is the ray-splat intersection (2DGS eqs. 8-10 for an affine
//     camera), rho = min(s^2 + t^2, 2 |d|^2) the low-pass filter (2DGS eq. 11), the altitude is
//     q_a + s e_u,a + t e_v,a where the surfel wins and q_a where the filter wins;
//   * alpha = min(0.99, o exp(-rho / 2)); a pair contributes iff rho / 2 <= 4.5 and
//     alpha >= 1/255 (the 3-D rasterizer's cut-offs, gauss_math.h).
#pragma once

#include "gauss_math.h"

namespace sf {

constexpr float FILTER_INV_SQUARE = 2.0f;  // 2DGS: screen sigma sqrt(2)/2 px
constexpr int REC = 10;  // record floats: cx, cy, b0, b1, b2, b3, qa, eua, eva, o

struct Pair {
  float dx, dy, s, t, rho, G, alpha, alt;
  bool surf;
};

// Evaluate surfel record r at the pixel centre (px, py); true when the pair contributes.
HD inline bool eval(const float* r, float px, float py, Pair& q) {
  q.dx = px - r[0];
  q.dy = py - r[1];
  q.s = r[2] * q.dx + r[3] * q.dy;
  q.t = r[4] * q.dx + r[5] * q.dy;
  const float rho3 = q.s * q.s + q.t * q.t;
  const float rho2 = FILTER_INV_SQUARE * (q.dx * q.dx + q.dy * q.dy);
  q.surf = rho3 <= rho2;
  q.rho = q.surf ? rho3 : rho2;
  q.alt = q.surf ? r[6] + r[7] * q.s + r[8] * q.t : r[6];
  if (!(0.5f * q.rho <= gm::POWER_MAX)) return false;
  q.G = expf(-0.5f * q.rho);
  q.alpha = gm::fmin_(r[9] * q.G, gm::ALPHA_MAX);
  return q.alpha >= gm::ALPHA_MIN;
}

// Add the pair's VJP to g[REC] (record layout) given dL/dalpha and dL/d(altitude). The alpha
// clamp blocks the gradient where o G > 0.99 (as torch's clamp).
HD inline void eval_vjp(const float* r, const Pair& q, float g_alpha, float g_alt, float* g) {
  float g_rho = 0.0f;
  if (r[9] * q.G <= gm::ALPHA_MAX) {
    g[9] += g_alpha * q.G;
    g_rho = -0.5f * g_alpha * r[9] * q.G;
  }
  float gdx, gdy;
  if (q.surf) {
    const float gs = 2.0f * g_rho * q.s + g_alt * r[7];
    const float gt = 2.0f * g_rho * q.t + g_alt * r[8];
    g[2] += gs * q.dx;
    g[3] += gs * q.dy;
    g[4] += gt * q.dx;
    g[5] += gt * q.dy;
    g[6] += g_alt;
    g[7] += g_alt * q.s;
    g[8] += g_alt * q.t;
    gdx = gs * r[2] + gt * r[4];
    gdy = gs * r[3] + gt * r[5];
  } else {
    g[6] += g_alt;
    gdx = 2.0f * FILTER_INV_SQUARE * g_rho * q.dx;
    gdy = 2.0f * FILTER_INV_SQUARE * g_rho * q.dy;
  }
  g[0] -= gdx;
  g[1] -= gdy;
}

// Inclusive pixel box of the pixels a surfel may reach: the union of its 3-sigma ellipse's box
// (conic B^-T B^-1) and the filter disk's, each cut at min(4.5, ln(255 o)) (gm::support_extent);
// false (empty) when B^-1 is singular (culled) or nothing can contribute.
HD inline bool box(const float* r, int W, int H, int* x0, int* x1, int* y0, int* y1) {
  const double b0 = r[2], b1 = r[3], b2 = r[4], b3 = r[5];
  *x0 = 0, *x1 = -1, *y0 = 0, *y1 = -1;
  if (b0 * b3 - b1 * b2 == 0.0) return false;
  bool any = false;
  double rx, ry;
  int ax0, ax1, ay0, ay1;
  if (gm::support_extent(b0 * b0 + b2 * b2, b0 * b1 + b2 * b3, b1 * b1 + b3 * b3, r[9], &rx,
                         &ry)) {
    gm::pixel_range(r[0], rx, W, &ax0, &ax1);
    gm::pixel_range(r[1], ry, H, &ay0, &ay1);
    if (ax0 <= ax1 && ay0 <= ay1) *x0 = ax0, *x1 = ax1, *y0 = ay0, *y1 = ay1, any = true;
  }
  if (gm::support_extent(FILTER_INV_SQUARE, 0.0, FILTER_INV_SQUARE, r[9], &rx, &ry)) {
    gm::pixel_range(r[0], rx, W, &ax0, &ax1);
    gm::pixel_range(r[1], ry, H, &ay0, &ay1);
    if (ax0 <= ax1 && ay0 <= ay1) {
      if (any) {
        *x0 = *x0 < ax0 ? *x0 : ax0;
        *x1 = *x1 > ax1 ? *x1 : ax1;
        *y0 = *y0 < ay0 ? *y0 : ay0;
        *y1 = *y1 > ay1 ? *y1 : ay1;
      } else {
        *x0 = ax0, *x1 = ax1, *y0 = ay0, *y1 = ay1;
      }
      any = true;
    }
  }
  return any;
}

}  // namespace sf
