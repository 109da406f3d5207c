// Shared per-pair math of the Gaussian rasterizer: one definition for the C++ (OpenMP) backend
// and the CUDA backend. Everything here is a plain `HD inline` function of scalars (no torch, no
// std:: containers) so that nvcc compiles it for the device and g++ auto-vectorises it inside
// `#pragma omp simd` loops.
//
// Conventions (docs/eogs.md section 3.2, methods/eogs/rasterizer.py):
//   * continuous pixel coordinates, pixel (x, y) has its centre at (x + 0.5, y + 0.5);
//   * conic (a, b, c) = inverse 2-D covariance [[a, b], [b, c]];
//     power = 0.5 (a dx^2 + c dy^2) + b dx dy with (dx, dy) = centre - mean;
//   * alpha = min(0.99, o exp(-power)); a pair contributes iff power <= 4.5 (pixel centre inside
//     the 3-sigma ellipse) and alpha >= 1/255; a pixel stops before the pair that would bring its
//     transmittance below 1e-4.
#pragma once

#ifdef __CUDACC__
#define HD __host__ __device__
#else
#define HD
#endif

#if !defined(__CUDA_ARCH__)
#include <cmath>
#include <cstdint>
#include <cstring>
#endif

namespace gm {

constexpr float ALPHA_MIN = 1.0f / 255.0f;
constexpr float ALPHA_MAX = 0.99f;
constexpr float T_EPS = 1e-4f;
constexpr float POWER_MAX = 4.5f;  // 0.5 * 3^2: the 3-sigma ellipse
constexpr int TILE = 16;           // tile side in pixels (both backends bin into 16 x 16 tiles)
// Added to the diagonal of every projected 2-D covariance (pixels^2): vanilla 3DGS's low-pass
// filter, docs/eogs.md 3.2 item 3; methods/eogs/rasterizer.py's COV2D_DILATION is the same.
constexpr float COV2D_DILATION = 0.3f;

HD inline float bits_to_float(int32_t i) {
#if defined(__CUDA_ARCH__)
  return __int_as_float(i);
#else
  float f;
  std::memcpy(&f, &i, sizeof f);
  return f;
#endif
}

HD inline float float_floor(float x) {
#if defined(__CUDA_ARCH__)
  return floorf(x);
#else
  return std::floor(x);
#endif
}

HD inline bool is_finite(float x) {
#if defined(__CUDA_ARCH__)
  return isfinite(x);
#else
  return std::isfinite(x);
#endif
}

// Branch-free min / max (the CPU loops must if-convert to vector selects).
HD inline float fmin_(float x, float y) { return x < y ? x : y; }
HD inline float fmax_(float x, float y) { return x > y ? x : y; }

// exp(x) for float32 in pure arithmetic (Cephes-style range reduction + degree-6 polynomial), so
// the same code vectorises on the CPU and runs on the GPU. Max relative error ~2e-7 on [-87, 88];
// arguments are clamped to [-87.3, 88] (below: ~1e-38 instead of a denormal, irrelevant since
// alpha < 1/255 there); NaN gives ~1e-38.
HD inline float fast_exp(float x) {
  x = fmin_(fmax_(x, -87.3f), 88.0f);
  const float n = float_floor(x * 1.44269504088896341f + 0.5f);
  const int32_t ni = static_cast<int32_t>(n);
  float r = x - n * 0.693359375f;
  r = r + n * 2.12194440e-4f;
  float p = 1.9875691500e-4f;
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  p = p * r * r + r + 1.0f;
  return p * bits_to_float((ni + 127) << 23);
}

// Gaussian exponent (positive form) at offset (dx, dy) from the mean.
HD inline float power(float a, float b, float c, float dx, float dy) {
  return 0.5f * (a * dx * dx + c * dy * dy) + b * dx * dy;
}

// Unclamped opacity times falloff, o exp(-power); alpha = min(ALPHA_MAX, it).
HD inline float alpha_raw(float o, float G) { return o * G; }
HD inline float alpha_clamp(float aG) { return fmin_(aG, ALPHA_MAX); }

// The contribution test shared by forward, backward and contributor lists.
// Written as one comparison (a - b >= 0 <=> a >= b in IEEE arithmetic) because g++ cannot
// if-convert two combined float tests inside these loops. A NaN power gives alpha ~ 0: false.
HD inline bool contributes(float pw, float alpha) {
  return fmin_(POWER_MAX - pw, alpha - ALPHA_MIN) >= 0.0f;
}

// dL/dalpha_i for front-to-back compositing (3DGS backward): with T_i the transmittance in front
// of i, fdot = f_i . dL/dF + dL/dO, and S = sum over j behind i of w_j fdot_j plus
// T_final (background . dL/dF),   dL/dalpha_i = T_i fdot - S / (1 - alpha_i).
// Takes inv = 1 / (1 - alpha_i), which the backward also needs to step T back (one division).
HD inline float dl_dalpha(float Ti, float fdot, float S, float inv_one_minus_alpha) {
  return Ti * fdot - S * inv_one_minus_alpha;
}

// Back-propagate dL/dalpha through alpha = min(0.99, o G), G = exp(-power). The clamp blocks the
// gradient where o G > 0.99. Returns dL/dpower; writes dL/do.
HD inline float alpha_vjp(float o, float G, float dLda, float* dLdo) {
  const float aG = o * G;
  const bool open = aG <= ALPHA_MAX;
  *dLdo = open ? G * dLda : 0.0f;
  return open ? -aG * dLda : 0.0f;
}

// Back-propagate dL/dpower to the mean (mx, my) and the conic (a, b, c); dx = px - mx.
HD inline void power_vjp(float a, float b, float c, float dx, float dy, float dLdp, float* gmx,
                         float* gmy, float* ga, float* gb, float* gc) {
  *gmx = -(a * dx + b * dy) * dLdp;
  *gmy = -(b * dx + c * dy) * dLdp;
  *ga = 0.5f * dx * dx * dLdp;
  *gb = dx * dy * dLdp;
  *gc = 0.5f * dy * dy * dLdp;
}

// power_vjp summed over a set of pixels, from the moments of dL/dpower: Sx = sum dLdp dx,
// Sy = sum dLdp dy, Sxx = sum dLdp dx^2, Sxy = sum dLdp dx dy, Syy = sum dLdp dy^2 (the CPU
// backward accumulates these per lane: 7 operations per pixel instead of 15).
HD inline void power_vjp_moments(float a, float b, float c, float Sx, float Sy, float Sxx,
                                 float Sxy, float Syy, float* gmx, float* gmy, float* ga,
                                 float* gb, float* gc) {
  *gmx = -(a * Sx + b * Sy);
  *gmy = -(b * Sx + c * Sy);
  *ga = 0.5f * Sxx;
  *gb = Sxy;
  *gc = 0.5f * Syy;
}

// ---- per-contributor weights (HLC-GS section 3.2; methods/eogs/raster_torch.contributor_weights)
// A pixel's listed contributors i = 0..K-1 front to back: alpha_i, T_i = prod_{j<i} (1 - alpha_j),
// omega_i = alpha_i T_i. With upstream gradients (ga_i, gT_i, gw_i) of (alpha, T, omega), the
// total derivative w.r.t. alpha_i is
//   dL/dalpha_i = ga_i + gw_i T_i - S_i / (1 - alpha_i),  S_i = sum_{k>i} (gT_k + gw_k alpha_k) T_k
// (dT_k/dalpha_i = -T_k / (1 - alpha_i) for k > i). The backward walks back to front, taking
// S_i before adding entry i's own term with contrib_suffix_term.
HD inline float contrib_dl_dalpha(float ga, float gw, float Ti, float S, float inv_one_minus_alpha) {
  return ga + gw * Ti - S * inv_one_minus_alpha;
}
HD inline float contrib_suffix_term(float gT, float gw, float alpha, float Ti) {
  return (gT + gw * alpha) * Ti;
}

// Inverse of the 2-D covariance [[sxx, sxy], [sxy, syy]] as a conic (a, b, c). Returns false (and
// zeros) for a covariance that is not positive definite.
HD inline bool conic_from_cov(float sxx, float sxy, float syy, float* a, float* b, float* c) {
  const float det = sxx * syy - sxy * sxy;
  if (!(det > 0.0f) || !(sxx > 0.0f)) {
    *a = *b = *c = 0.0f;
    return false;
  }
  const float inv = 1.0f / det;
  *a = syy * inv;
  *b = -sxy * inv;
  *c = sxx * inv;
  return true;
}

// Vector-Jacobian product of conic_from_cov: given dL/d(a, b, c), dL/d(sxx, sxy, syy) where sxy is
// the (single) off-diagonal entry. d(Sigma^-1) = -Sigma^-1 dSigma Sigma^-1.
HD inline void conic_vjp(float a, float b, float c, float ga, float gb, float gc, float* gsxx,
                         float* gsxy, float* gsyy) {
  // Symmetric upstream matrix G = [[ga, gb/2], [gb/2, gc]]; dL/dSigma = -Q G Q with Q = conic.
  const float g01 = 0.5f * gb;
  const float m00 = a * ga + b * g01, m01 = a * g01 + b * gc;
  const float m10 = b * ga + c * g01, m11 = b * g01 + c * gc;
  *gsxx = -(m00 * a + m01 * b);
  *gsyy = -(m10 * b + m11 * c);
  *gsxy = -2.0f * (m00 * b + m01 * c);  // both off-diagonal entries of dL/dSigma
}

// ---- projection (docs/eogs.md 3.2 item 3): 2-D covariance = top-left 2x2 of J A Sigma A^T J ----
// M is that top-left 2 x 3 block of J A (row-major), Sigma = R S S^T R^T, S = diag(s).

// Row-major rotation matrix of the quaternion q = (w, x, y, z) after normalisation; writes the
// normalised quaternion to qn and returns the norm (clamped to 1e-12, as the torch projection).
HD inline float quat_to_rotmat(const float* q, float* R, float* qn) {
  float n = sqrtf(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
  n = n > 1e-12f ? n : 1e-12f;
  const float w = q[0] / n, x = q[1] / n, y = q[2] / n, z = q[3] / n;
  qn[0] = w, qn[1] = x, qn[2] = y, qn[3] = z;
  R[0] = 1.f - 2.f * (y * y + z * z), R[1] = 2.f * (x * y - w * z), R[2] = 2.f * (x * z + w * y);
  R[3] = 2.f * (x * y + w * z), R[4] = 1.f - 2.f * (x * x + z * z), R[5] = 2.f * (y * z - w * x);
  R[6] = 2.f * (x * z - w * y), R[7] = 2.f * (y * z + w * x), R[8] = 1.f - 2.f * (x * x + y * y);
  return n;
}

// L = M R S (2 x 3, row-major); the 2-D covariance is L L^T.
HD inline void project_factor(const float* M, const float* R, const float* s, float* L) {
  for (int i = 0; i < 2; ++i)
    for (int k = 0; k < 3; ++k)
      L[3 * i + k] = (M[3 * i] * R[k] + M[3 * i + 1] * R[3 + k] + M[3 * i + 2] * R[6 + k]) * s[k];
}

HD inline void cov2d_from_factor(const float* L, float* sxx, float* sxy, float* syy) {
  *sxx = L[0] * L[0] + L[1] * L[1] + L[2] * L[2];
  *sxy = L[0] * L[3] + L[1] * L[4] + L[2] * L[5];
  *syy = L[3] * L[3] + L[4] * L[4] + L[5] * L[5];
}

// VJP of (q, s) -> (sxx, sxy, syy) through L = M R(q / |q|) S: given dL/d(sxx, sxy, syy), writes
// dL/ds (3) and dL/dq (4, w.r.t. the raw quaternion).
HD inline void cov2d_vjp(const float* M, const float* q, const float* s, float gsxx, float gsxy,
                         float gsyy, float* gs, float* gq) {
  float R[9], qn[4], L[6];
  const float n = quat_to_rotmat(q, R, qn);
  project_factor(M, R, s, L);
  float gL[6];  // d/dL of (L L^T): dL0 = 2 gsxx L0 + gsxy L1, dL1 = 2 gsyy L1 + gsxy L0
  for (int k = 0; k < 3; ++k) {
    gL[k] = 2.f * gsxx * L[k] + gsxy * L[3 + k];
    gL[3 + k] = 2.f * gsyy * L[3 + k] + gsxy * L[k];
  }
  float gR[9];
  for (int k = 0; k < 3; ++k) {
    // L_ik = (M R)_ik s_k
    const float mr0 = M[0] * R[k] + M[1] * R[3 + k] + M[2] * R[6 + k];
    const float mr1 = M[3] * R[k] + M[4] * R[3 + k] + M[5] * R[6 + k];
    gs[k] = gL[k] * mr0 + gL[3 + k] * mr1;
    const float g0 = gL[k] * s[k], g1 = gL[3 + k] * s[k];  // d/d(M R)_ik
    for (int j = 0; j < 3; ++j) gR[3 * j + k] = M[j] * g0 + M[3 + j] * g1;
  }
  const float w = qn[0], x = qn[1], y = qn[2], z = qn[3];
  const float gw = 2.f * (-z * gR[1] + y * gR[2] + z * gR[3] - x * gR[5] - y * gR[6] + x * gR[7]);
  const float gx = 2.f * (y * gR[1] + z * gR[2] + y * gR[3] - 2.f * x * gR[4] - w * gR[5] +
                          z * gR[6] + w * gR[7] - 2.f * x * gR[8]);
  const float gy = 2.f * (-2.f * y * gR[0] + x * gR[1] + w * gR[2] + x * gR[3] + z * gR[5] -
                          w * gR[6] + z * gR[7] - 2.f * y * gR[8]);
  const float gz = 2.f * (-2.f * z * gR[0] - w * gR[1] + x * gR[2] + w * gR[3] -
                          2.f * z * gR[4] + y * gR[5] + x * gR[6] + y * gR[7]);
  // through qn = q / |q|: dq = (dqn - qn (qn . dqn)) / |q|
  const float dot = w * gw + x * gx + y * gy + z * gz;
  gq[0] = (gw - w * dot) / n;
  gq[1] = (gx - x * dot) / n;
  gq[2] = (gy - y * dot) / n;
  gq[3] = (gz - z * dot) / n;
}

// ---- one Gaussian's projection through the affine camera (u, v, a) = A x + b, both backends ----
// Pixel coordinates x = (u + 1) W / 2, y = (v + 1) H / 2; the 2-D covariance L L^T + 0.3 I with
// L = M R S, M = the top two rows of J A, J = diag(W/2, H/2, 1); radius ceil(3 sqrt(lambda_max))
// px, 0 when the covariance is not positive definite or the radius square misses the image.

// M = the top two rows of J A (2 x 3, row-major).
HD inline void camera_rows(const float* A, int W, int H, float* M) {
  for (int j = 0; j < 3; ++j) {
    M[j] = A[j] * (0.5f * W);
    M[3 + j] = A[3 + j] * (0.5f * H);
  }
}

// The dilated 2-D covariance of scales s and raw quaternion q.
HD inline void projected_cov(const float* M, const float* q, const float* s, float* sxx,
                             float* sxy, float* syy) {
  float R[9], qn[4], L[6];
  quat_to_rotmat(q, R, qn);
  project_factor(M, R, s, L);
  cov2d_from_factor(L, sxx, sxy, syy);
  *sxx += COV2D_DILATION;
  *syy += COV2D_DILATION;
}

// Forward of one Gaussian: mean mu[3], log-scales ls[3], quaternion q[4] -> 2-D mean m2[2],
// conic[3], altitude, radius.
HD inline void project_one(const float* A, const float* bv, const float* M, int W, int H,
                           const float* mu, const float* ls, const float* q, float* m2,
                           float* conic, float* alt, int32_t* radius) {
  float uva[3];
  for (int r = 0; r < 3; ++r)
    uva[r] = A[3 * r] * mu[0] + A[3 * r + 1] * mu[1] + A[3 * r + 2] * mu[2] + bv[r];
  const float x = (uva[0] + 1.0f) * (0.5f * W), y = (uva[1] + 1.0f) * (0.5f * H);
  const float s[3] = {expf(ls[0]), expf(ls[1]), expf(ls[2])};
  float sxx, sxy, syy;
  projected_cov(M, q, s, &sxx, &sxy, &syy);
  const bool ok = conic_from_cov(sxx, sxy, syy, &conic[0], &conic[1], &conic[2]);
  const float det = sxx * syy - sxy * sxy;
  const float mid = 0.5f * (sxx + syy);
  const float lam = mid + sqrtf(fmax_(mid * mid - det, 0.0f));
  const float r = ceilf(3.0f * sqrtf(fmax_(lam, 0.0f)));
  const bool inside = x + r > 0.0f && x - r < W && y + r > 0.0f && y - r < H;
  m2[0] = x;
  m2[1] = y;
  *alt = uva[2];
  *radius = (ok && inside && is_finite(r)) ? static_cast<int32_t>(fmin_(r, 1073741824.0f)) : 0;
}

// Backward of project_one (the camera gets no gradient): dL/d(mu, ls, q) from dL/d(m2, conic,
// alt); a Gaussian whose covariance is not positive definite passes no conic gradient.
HD inline void project_one_vjp(const float* A, const float* M, int W, int H, const float* ls,
                               const float* q, const float* g_m2, const float* g_conic,
                               float g_alt, float* g_mu, float* g_ls, float* g_q) {
  const float gx = g_m2[0] * (0.5f * W), gy = g_m2[1] * (0.5f * H);
  for (int j = 0; j < 3; ++j) g_mu[j] = A[j] * gx + A[3 + j] * gy + A[6 + j] * g_alt;
  const float s[3] = {expf(ls[0]), expf(ls[1]), expf(ls[2])};
  float sxx, sxy, syy, ca, cb, cc, gs[3] = {0.f, 0.f, 0.f};
  for (int k = 0; k < 4; ++k) g_q[k] = 0.f;
  projected_cov(M, q, s, &sxx, &sxy, &syy);
  if (conic_from_cov(sxx, sxy, syy, &ca, &cb, &cc)) {
    float gsxx, gsxy, gsyy;
    conic_vjp(ca, cb, cc, g_conic[0], g_conic[1], g_conic[2], &gsxx, &gsxy, &gsyy);
    cov2d_vjp(M, q, s, gsxx, gsxy, gsyy, gs, g_q);
  }
  for (int k = 0; k < 3; ++k) g_ls[k] = gs[k] * s[k];
}

// Conservative half-extents (pixels) of the region where a pair can contribute: power <=
// min(POWER_MAX, ln(o / ALPHA_MIN)) is an ellipse whose axis-aligned half-widths are
// sqrt(2 P) sqrt(Sigma_xx), sqrt(2 P) sqrt(Sigma_yy) with Sigma = conic^-1. Double precision,
// inflated by a small margin: the box only selects candidate pixels, the per-pixel test decides.
// Returns false when nothing can contribute (invalid conic, or o < ALPHA_MIN).
HD inline bool support_extent(double a, double b, double c, double o, double* rx, double* ry) {
  const double det = a * c - b * b;
  if (!(a > 0.0) || !(c > 0.0) || !(det > 0.0) || !(o >= (double)ALPHA_MIN)) return false;
  const double lo = o / (double)ALPHA_MIN;  // ln(lo) >= 4.5 <=> lo >= e^4.5: skip the log
  double P = lo >= 90.01713130052181 ? (double)POWER_MAX : log(lo);
  P = (P < (double)POWER_MAX ? P : (double)POWER_MAX) * 1.0001 + 1e-4;
  const double k = sqrt(2.0 * P / det);
  *rx = k * sqrt(c) + 1e-3;
  *ry = k * sqrt(a) + 1e-3;
  return true;
}

// Inclusive pixel range [lo, hi] (clipped to [0, n-1]) of the pixels whose centre k + 0.5 lies in
// [m - r, m + r]; hi < lo when empty.
HD inline void pixel_range(double m, double r, int n, int* lo, int* hi) {
  double l = ceil(m - r - 0.5), h = floor(m + r - 0.5);
  l = l < 0.0 ? 0.0 : l;
  h = h > (double)(n - 1) ? (double)(n - 1) : h;
  if (!(l <= h)) {  // also catches NaN
    *lo = 0;
    *hi = -1;
    return;
  }
  *lo = (int)l;
  *hi = (int)h;
}

// Sort key for front-to-back order by DECREASING altitude: ascending unsigned order of the key is
// descending float order (-0 is folded onto +0 so that ties follow the index, as in torch).
HD inline uint32_t altitude_key(float alt) {
  alt = alt + 0.0f;
  uint32_t u;
#if defined(__CUDA_ARCH__)
  u = (uint32_t)__float_as_int(alt);
#else
  std::memcpy(&u, &alt, sizeof u);
#endif
  return (u & 0x80000000u) ? u : (~u & 0x7fffffffu);
}

}  // namespace gm
