// Height-layer statistics of HLC-GS (paper eqs. 2, 4, 5, 9, 10, 12) per rendered pixel on the
// CPU, forward and backward, fused into one op each.
//
// Same readings, values and gradients as the PyTorch reference (methods/layers/walk_torch.py;
// docs/paper-readings.md states them): the centred eq. 2; layers grouped front to back against the
// running omega-weighted mean (or the previous contributor); a contributor exactly tau_h away
// joins; Q_foot,k the omega-weighted mean of the layer's footprints (or, q_foot_mean false, their
// sum); argmax ties go to the front-most layer; B_sec and F_far carry their gradient through
// omega and O(u) with the layer coefficients detached.
//
// Inputs are entry-major [K, P] (contributor k of pixel p at k * P + p: the layout that
// contrib_weights_forward writes) or tile-major [P / 256, K, 256] (the native render's listed
// weights, see Layout); only a pixel's first count[p] entries are read. Pixels are
// processed kLanes at a time, entry by entry across the lanes: the layer walk is a chain of
// dependent divisions and compares per pixel, and running the lanes' chains side by side
// (branch-free selects that g++ vectorises) was several times faster here than one pixel after
// another.
#include <ATen/ATen.h>
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <torch/library.h>
#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

// 512-bit vectors for the lane loops below (g++ defaults to 256 on AVX-512 machines; measured
// here, the layer forward ran 6.3 -> 4.6 ms at K = 64). Not for the rasterizer: there it did not
// make a training step faster.
#if defined(__AVX512F__) && defined(__GNUC__) && !defined(__clang__)
#pragma GCC target("prefer-vector-width=512")
#endif

namespace {

// Per-pixel outputs, rows of a [NUM_PIXEL, P] tensor. O, SIGMA, B_SEC and F_FAR are the
// differentiable ones; MU, VAR and SUM_WD (sum omega (h - mu)) are kept for the backward.
enum Pixel {
  PX_O, PX_SIGMA, PX_B_SEC, PX_F_FAR, PX_MU, PX_VAR, PX_H_DOM, PX_C_DOM, PX_G_DOM, PX_Q_FOOT_BAR,
  PX_N_LAYERS, PX_M, PX_DOM_ENTRY, PX_SUM_WD, NUM_PIXEL
};
// Per-entry outputs of the full mode, [NUM_ENTRY, K, P]; per-layer values sit at the entry that
// closes the layer (its back-most contributor) and are zero elsewhere.
enum Entry { EN_THROUGH, EN_END, EN_W, EN_H_BAR, EN_Q_FOOT, EN_S, EN_M_FAR, EN_Q_REL, NUM_ENTRY };

// Pixels per block. Each step of a block reads one contiguous kLanes-wide segment of an entry
// row, so the hardware prefetchers see a few long streams; the block's per-entry layer data
// (below) stays in L2.
constexpr int64_t kLanes = 256;

int threads() { return std::max(1, at::get_num_threads()); }

// Where entry k of block b's lanes starts: entry-major rows [K, P] (k * P + b * kLanes), or
// tile-major blocks [P / kLanes, K, kLanes] ((b * K + k) * kLanes; the native render's listed
// weights, a block per 16 x 16 tile). Both put pixel p = b * kLanes + l at lane l of block b.
struct Layout {
  int64_t K, P;
  bool blocked;
  int64_t entry(int64_t b, int64_t k) const {
    return blocked ? (b * K + k) * kLanes : k * P + b * kLanes;
  }
  int64_t stride() const { return blocked ? kLanes : P; }
  int64_t blocks() const { return (P + kLanes - 1) / kLanes; }
  int64_t padded() const { return blocks() * kLanes; }  // P rounded up to whole blocks
};

template <typename T>
struct Params {
  T tau_h, eps, sec_rel_scale;
  // q_foot_mean: Q_foot,k is the omega-weighted mean of the layer's footprints, else their sum
  bool running_mean, footprint_alpha, q_foot_mean, layers, full;
};

// One block of lanes (pixels p0 .. p0 + nl - 1): inputs are read in place (either Layout), with
// entries at or past a lane's count (and lanes past nl) read as 0. The loads are unconditional
// (a masked load does not vectorise), so the last, partial block of rows is first copied into a
// padded [K, kLanes] buffer (blocks are never partial). Per-thread buffers hold [K + 1, kLanes]
// per-entry layer data: row k of end, W, hb and qf describes the layer that closes at entry k - 1
// (row 0 is unused); cf and cs are each entry's B_sec / F_far coefficients.
template <typename T>
struct Block {
  const T *w = nullptr, *h = nullptr, *a = nullptr;  // element (k, l) at k * stride + l
  int64_t stride = 0, P = 0, p0 = 0, nl = 0, kb = 0;
  T nn[kLanes];  // the lanes' counts
  std::vector<T> store, tail;
  T *lay, *end, *W, *hb, *qf, *cf, *cs;
  T px[NUM_PIXEL * kLanes];

  explicit Block(int64_t K) : store(static_cast<size_t>(7 * (K + 1) * kLanes)) {
    T* q = store.data();
    for (T** x : {&lay, &end, &W, &hb, &qf, &cf, &cs}) {
      *x = q;
      q += (K + 1) * kLanes;
    }
  }

  void select(const T* w_, const T* h_, const T* a_, const int64_t* count, const Layout& lay_,
              int64_t b) {
    P = lay_.P, p0 = b * kLanes, nl = std::min(kLanes, P - p0), kb = 0;
    for (int64_t l = 0; l < kLanes; ++l) {
      const int64_t n = l < nl ? count[p0 + l] : 0;
      nn[l] = static_cast<T>(n);
      kb = std::max(kb, n);
    }
    if (nl == kLanes) {
      const int64_t o = lay_.entry(b, 0);
      w = w_ + o, h = h_ + o, a = a_ + o, stride = lay_.stride();
      return;
    }
    const int64_t rows = std::max<int64_t>(kb, 1);
    tail.assign(static_cast<size_t>(3 * rows * kLanes), T(0));
    const T* srcs[3] = {w_, h_, a_};
    for (int j = 0; j < 3; ++j)
      for (int64_t k = 0; k < kb; ++k)
        std::copy(srcs[j] + k * P + p0, srcs[j] + k * P + p0 + nl,
                  tail.data() + (j * rows + k) * kLanes);
    w = tail.data(), h = w + rows * kLanes, a = h + rows * kLanes;
    stride = kLanes;
  }
};

// Entry kf of a lane with count n, 0 when not listed, loaded (unconditionally) from x[i].
template <typename T>
inline T masked(const T* x, int64_t i, T kf, T n) {
  const T v = x[i];
  return kf < n ? v : T(0);
}

// Forward of one block: eq. 2, the layer walk (sec. 3.2, eqs. 4-5), the far layers and the
// B_sec / F_far coefficients (eqs. 9, 10, 12) into B.px (rows of kLanes), B.cf and B.cs.
// Bitwise & and | on purpose: short-circuit logic would be control flow, which g++ does not
// vectorise.
template <typename T>
void forward_block(Block<T>& B, const Params<T>& q) {
  const T eps = q.eps, tau_h = q.tau_h, sec_rel_scale = q.sec_rel_scale;
  const T mean_weight = q.running_mean ? T(1) : T(0);
  const bool alpha = q.footprint_alpha;
  const bool foot_mean = q.q_foot_mean;
  const int64_t kb = B.kb, st = B.stride;
  const T *w_ = B.w, *h_ = B.h, *a_ = B.a, *nn = B.nn;
  T O[kLanes] = {}, s1[kLanes] = {}, sf[kLanes] = {}, mu[kLanes], s2[kLanes] = {};
  T swd[kLanes] = {};
  for (int64_t k = 0; k < kb; ++k) {
    const T kf = static_cast<T>(k);
#pragma omp simd
    for (int64_t l = 0; l < kLanes; ++l) {
      const T w = masked(w_, k * st + l, kf, nn[l]);
      O[l] += w;
      s1[l] += w * masked(h_, k * st + l, kf, nn[l]);
      sf[l] += alpha ? w * masked(a_, k * st + l, kf, nn[l]) : w;
    }
  }
#pragma omp simd
  for (int64_t l = 0; l < kLanes; ++l) mu[l] = s1[l] / (O[l] + eps);
  for (int64_t k = 0; k < kb; ++k) {
    const T kf = static_cast<T>(k);
#pragma omp simd
    for (int64_t l = 0; l < kLanes; ++l) {
      const T w = masked(w_, k * st + l, kf, nn[l]), d = masked(h_, k * st + l, kf, nn[l]) - mu[l];
      s2[l] += w * d * d;
      swd[l] += w * d;  // d s2 / d mu = -2 swd (~ mu eps, not exactly 0): for the backward
    }
  }

  // Walk: entry k opens a layer when listed and more than tau_h from the reference altitude;
  // the open layer closes at k - 1 when k opens one or is past the lane's count.
  T ref[kLanes], cw[kLanes] = {}, cwh[kLanes] = {}, cwf[kLanes] = {}, nlay[kLanes] = {};
  T best[kLanes] = {}, second[kLanes] = {}, sum_S[kLanes] = {}, H_dom[kLanes] = {};
  T m[kLanes] = {}, dom[kLanes] = {};
  std::fill(ref, ref + kLanes, T(1e30));  // entry 0 always opens
  // Row kb only closes the last layers; it reads (and masks off) row kb - 1: row kb may not
  // exist.
  const int64_t walk_rows = q.layers && kb > 0 ? kb + 1 : 0;
  for (int64_t k = 0; k < walk_rows; ++k) {
    const T kf = static_cast<T>(k);
    const int64_t kr = std::min(k, kb - 1);
    const bool after_first = k > 0;
    T *end = B.end + k * kLanes, *W = B.W + k * kLanes, *hbr = B.hb + k * kLanes;
    T *qfr = B.qf + k * kLanes, *lay = B.lay + k * kLanes;
#pragma omp simd
    for (int64_t l = 0; l < kLanes; ++l) {
      const bool listed = kf < nn[l];
      const T hk = masked(h_, kr * st + l, kf, nn[l]), wk = masked(w_, kr * st + l, kf, nn[l]);
      const T wfk = alpha ? wk * masked(a_, kr * st + l, kf, nn[l]) : wk;
      const bool open = listed & (std::abs(hk - ref[l]) > tau_h);
      const bool close = after_first & (kf <= nn[l]) & (open | !listed);
      const T inv = T(1) / (cw[l] + eps);
      const T hb = cwh[l] * inv, qf = foot_mean ? cwf[l] * inv : cwf[l];
      const T S = (close ? cw[l] : T(0)) * std::sqrt(qf + eps);
      const bool better = S > best[l];  // strictly larger: ties stay with the front-most layer
      H_dom[l] = better ? hb : H_dom[l];
      m[l] = better ? nlay[l] - 1 : m[l];
      dom[l] = better ? kf - 1 : dom[l];
      second[l] = std::max(second[l], std::min(S, best[l]));
      best[l] = std::max(best[l], S);
      sum_S[l] += S;
      end[l] = close ? T(1) : T(0);
      W[l] = cw[l];
      hbr[l] = hb;
      qfr[l] = qf;
      cw[l] = (open ? T(0) : cw[l]) + wk;
      cwh[l] = (open ? T(0) : cwh[l]) + wk * hk;
      cwf[l] = (open ? T(0) : cwf[l]) + wfk;
      nlay[l] += open ? T(1) : T(0);
      lay[l] = nlay[l];
      // The 1e-30 terms give a zero-weight opener its own altitude as the layer's mean.
      const T mean = (cwh[l] + T(1e-30) * hk) / (cw[l] + T(1e-30));
      ref[l] = listed ? mean_weight * mean + (T(1) - mean_weight) * hk : ref[l];
    }
  }

  // Back to front: far layers (eq. 9) and each entry's layer coefficients c_far = M_far,k and
  // c_sec = M_far,k (1 - Q_rel,k) (eqs. 10, 12).
  T nf[kLanes] = {}, ns[kLanes] = {}, sb[kLanes] = {}, sfar[kLanes] = {};
  for (int64_t k = kb - 1; k >= 0; --k) {
    const T kf = static_cast<T>(k);
    const int64_t r = (k + 1) * kLanes;  // the layer closing at entry k
    T *cf = B.cf + k * kLanes, *cs = B.cs + k * kLanes;
    if (!q.layers) {
      std::fill(cf, cf + kLanes, T(0));
      std::fill(cs, cs + kLanes, T(0));
      continue;
    }
#pragma omp simd
    for (int64_t l = 0; l < kLanes; ++l) {
      const bool e = B.end[r + l] > 0;
      const T far = std::abs(B.hb[r + l] - H_dom[l]) > tau_h ? T(1) : T(0);
      // Clamped like the reference (it keeps sqrt's argument off 0).
      const T q_rel = std::sqrt(std::max(B.qf[r + l] * sec_rel_scale, T(1e-30)));
      nf[l] = e ? far : nf[l];
      ns[l] = e ? far * (T(1) - q_rel) : ns[l];
      cf[l] = nf[l];
      cs[l] = ns[l];
      const T w = masked(w_, k * st + l, kf, nn[l]);
      sfar[l] += w * nf[l];
      sb[l] += w * ns[l];
    }
  }

  T* px = B.px;
#pragma omp simd
  for (int64_t l = 0; l < kLanes; ++l) {
    const T D = O[l] + eps, var = s2[l] / D;
    px[PX_O * kLanes + l] = O[l];
    px[PX_SIGMA * kLanes + l] = var > T(1e-12) ? std::sqrt(var) : T(0);
    px[PX_MU * kLanes + l] = mu[l];
    px[PX_VAR * kLanes + l] = var;
    px[PX_Q_FOOT_BAR * kLanes + l] = sf[l] / D;
    px[PX_B_SEC * kLanes + l] = sb[l] / D;
    px[PX_F_FAR * kLanes + l] = sfar[l] / D;
    px[PX_H_DOM * kLanes + l] = H_dom[l];
    px[PX_C_DOM * kLanes + l] = best[l] / (sum_S[l] + eps);
    px[PX_G_DOM * kLanes + l] = (best[l] - second[l]) / (best[l] + eps);
    px[PX_N_LAYERS * kLanes + l] = nlay[l];
    px[PX_M * kLanes + l] = m[l];
    px[PX_DOM_ENTRY * kLanes + l] = dom[l];
    px[PX_SUM_WD * kLanes + l] = swd[l];
  }
}

// The per-entry fields of one block into ent [NUM_ENTRY, K, P] (zero-filled by the caller).
template <typename T>
void write_entries(const Block<T>& B, const Params<T>& q, int64_t K, T* ent) {
  for (int64_t k = 0; k < K; ++k) {
    const T kf = static_cast<T>(k);
    const int64_t r = (k + 1) * kLanes;
    for (int64_t l = 0; l < B.nl; ++l) {
      auto E = [&](int field) -> T& { return ent[(field * K + k) * B.P + B.p0 + l]; };
      const bool listed = q.layers && kf < B.nn[l];
      E(EN_THROUGH) = listed ? B.lay[k * kLanes + l] : B.px[PX_N_LAYERS * kLanes + l];
      if (!listed || !(B.end[r + l] > 0)) continue;
      E(EN_END) = 1;
      E(EN_W) = B.W[r + l];
      E(EN_H_BAR) = B.hb[r + l];
      E(EN_Q_FOOT) = B.qf[r + l];
      E(EN_S) = std::sqrt(B.qf[r + l] + q.eps) * B.W[r + l];
      E(EN_M_FAR) = std::abs(B.hb[r + l] - B.px[PX_H_DOM * kLanes + l]) > q.tau_h ? T(1) : T(0);
      E(EN_Q_REL) = std::sqrt(std::max(B.qf[r + l] * q.sec_rel_scale, T(1e-30)));
    }
  }
}

// Every block of the view, in parallel: select it, run the forward walk, then ``then(B)``. (The
// pixel loops live outside AT_DISPATCH: an OpenMP pragma cannot sit in a macro argument.)
template <typename T, typename Then>
void for_each_block(const Layout& L, const T* pw, const T* ph, const T* pa, const int64_t* pc,
                    const Params<T>& q, Then&& then) {
  const int64_t nb = L.blocks();
#pragma omp parallel num_threads(threads())
  {
    Block<T> B(L.K);
#pragma omp for schedule(static)
    for (int64_t b = 0; b < nb; ++b) {
      B.select(pw, ph, pa, pc, L, b);
      forward_block(B, q);
      then(B);
    }
  }
}

// With ``pcoef`` (else null), each block's B_sec / F_far coefficients of its entries below kb go to
// [K, Pp] rows (Pp: P padded to whole blocks) for the backward, packed into one value each:
// c_far is 0 or 1 and c_sec = 0 when c_far = 0, so v = c_far ? -c_sec : +0 keeps both exactly
// (c_far = sign bit of v, -0 included; c_sec = |v|). Rows past a block's kb are never read.
template <typename T>
void forward_all(const Layout& L, const T* pw, const T* ph, const T* pa, const int64_t* pc,
                 const Params<T>& q, T* ppx, T* pent, T* pcoef) {
  const int64_t P = L.P, K = L.K, Pp = L.padded();
  for_each_block(L, pw, ph, pa, pc, q, [&](const Block<T>& B) {
    for (int f = 0; f < NUM_PIXEL; ++f)
      std::copy(B.px + f * kLanes, B.px + f * kLanes + B.nl, ppx + f * P + B.p0);
    if (q.full) write_entries(B, q, K, pent);
    if (pcoef)
      for (int64_t k = 0; k < B.kb; ++k) {
        const T *cf = B.cf + k * kLanes, *cs = B.cs + k * kLanes;
        T* v = pcoef + k * Pp + B.p0;
#pragma omp simd
        for (int64_t l = 0; l < kLanes; ++l) v[l] = cf[l] > T(0) ? -cs[l] : T(0);
      }
  });
}

// Gradients of O, sigma_h, B_sec and F_far with respect to omega and h, block by block, from the
// forward's pixel rows and entry coefficients (the walk is a constant of the gradient: kept, not
// recomputed).
template <typename T>
void backward_all(const Layout& L, const T* pg, const T* pw, const T* ph, const int64_t* pc,
                  const T* ppx, const T* pcoef, T eps, T* pgw, T* pgh) {
  const int64_t P = L.P, K = L.K, nb = L.blocks(), Pp = L.padded();
#pragma omp parallel num_threads(threads())
  {
    Block<T> B(0);
#pragma omp for schedule(static)
    for (int64_t b = 0; b < nb; ++b) {
      B.select(pw, ph, pw, pc, L, b);
      const T e = eps;
      const int64_t st = B.stride;
      const T *w_ = B.w, *h_ = B.h, *nn = B.nn, *g = pg + B.p0;
      T mu[kLanes], g_D[kLanes], g_s2[kLanes], g_s1[kLanes], g_sb[kLanes], g_sf[kLanes];
      for (int64_t l = 0; l < kLanes; ++l) {
        const bool lane = l < B.nl;
        const int64_t i = B.p0 + l;
        const T g_O = lane ? g[l] : T(0), g_sigma = lane ? g[P + l] : T(0);
        const T g_B = lane ? g[2 * P + l] : T(0), g_F = lane ? g[3 * P + l] : T(0);
        const T D = (lane ? ppx[PX_O * P + i] : T(0)) + e;
        const T sigma = lane ? ppx[PX_SIGMA * P + i] : T(0);
        const T var = lane ? ppx[PX_VAR * P + i] : T(0);
        const T b_sec = lane ? ppx[PX_B_SEC * P + i] : T(0);
        const T f_far = lane ? ppx[PX_F_FAR * P + i] : T(0);
        const T sum_wd = lane ? ppx[PX_SUM_WD * P + i] : T(0);
        mu[l] = lane ? ppx[PX_MU * P + i] : T(0);
        // sigma = sqrt(var) where var > 1e-12, else 0 with no gradient.
        const T g_var = sigma > 0 ? g_sigma / (2 * sigma) : T(0);
        const T g_mu = -2 * (g_var / D) * sum_wd;
        g_s2[l] = g_var / D;
        g_s1[l] = g_mu / D;
        g_sb[l] = g_B / D;
        g_sf[l] = g_F / D;
        // D = O + eps enters var = s2 / D, mu = s1 / D, B_sec = sb / D and F_far = sf / D.
        g_D[l] = g_O - g_var * var / D - g_mu * mu[l] / D - g_B * b_sec / D - g_F * f_far / D;
      }
      for (int64_t k = 0; k < K; ++k) {
        const T kf = static_cast<T>(k);
        T *gw = pgw + L.entry(b, k), *gh = pgh + L.entry(b, k);
        if (k >= B.kb) {
          std::fill(gw, gw + B.nl, T(0));
          std::fill(gh, gh + B.nl, T(0));
          continue;
        }
        // (lanes past nl of the last block read padding, masked off with nn = 0)
        const T* v = pcoef + k * Pp + B.p0;  // packed c_far, c_sec (see forward_all)
        T gwl[kLanes], ghl[kLanes];
#pragma omp simd
        for (int64_t l = 0; l < kLanes; ++l) {
          const bool listed = kf < nn[l];
          const T w = masked(w_, k * st + l, kf, nn[l]), hk = masked(h_, k * st + l, kf, nn[l]);
          const T d = hk - mu[l];
          const T cf = std::signbit(v[l]) ? T(1) : T(0), cs = std::abs(v[l]);
          const T gwi = g_D[l] + g_s2[l] * d * d + g_s1[l] * hk + g_sb[l] * cs + g_sf[l] * cf;
          gwl[l] = listed ? gwi : T(0);
          ghl[l] = listed ? g_s2[l] * 2 * w * d + g_s1[l] * w : T(0);
        }
        std::copy(gwl, gwl + B.nl, gw);
        std::copy(ghl, ghl + B.nl, gh);
      }
    }
  }
}

void same_as_omega(const at::Tensor& x, const at::Tensor& omega, const char* name) {
  TORCH_CHECK(x.device().is_cpu() && x.scalar_type() == omega.scalar_type() && x.is_contiguous() &&
                  x.sizes() == omega.sizes(),
              "layer_statistics(cpu): ", name, " must be a contiguous CPU tensor of omega's shape "
              "and dtype");
}

at::Tensor check_count(const at::Tensor& count, int64_t K, int64_t P) {
  TORCH_CHECK(count.device().is_cpu() && count.scalar_type() == at::kLong &&
                  count.is_contiguous() && count.dim() == 1 && count.size(0) == P,
              "layer_statistics(cpu): count must be a contiguous int64 [P] CPU tensor");
  const int64_t* c = count.data_ptr<int64_t>();
  for (int64_t p = 0; p < P; ++p)
    TORCH_CHECK(c[p] >= 0 && c[p] <= K, "layer_statistics(cpu): count must lie in [0, ", K,
                "], got ", c[p]);
  return count;
}

Params<double> params(double tau_h, bool running_mean, bool footprint_alpha, bool q_foot_mean,
                      double eps, double sec_rel_scale, bool layers, bool full) {
  return Params<double>{tau_h, eps, sec_rel_scale, running_mean, footprint_alpha, q_foot_mean,
                        layers, full};
}

template <typename T>
Params<T> cast(const Params<double>& q) {
  return Params<T>{static_cast<T>(q.tau_h), static_cast<T>(q.eps), static_cast<T>(q.sec_rel_scale),
                   q.running_mean, q.footprint_alpha, q.q_foot_mean, q.layers, q.full};
}

// The layout of omega: entry-major rows [K, P] or tile-major blocks [P / kLanes, K, kLanes].
Layout layout_of(const at::Tensor& omega) {
  if (omega.dim() == 2) return Layout{omega.size(0), omega.size(1), false};
  TORCH_CHECK(omega.dim() == 3 && omega.size(2) == kLanes,
              "layer_statistics(cpu): omega must be [K, P] rows or [blocks, K, ", kLanes, "]");
  return Layout{omega.size(1), omega.size(0) * kLanes, true};
}

at::ScalarType check_inputs(const at::Tensor& omega, const at::Tensor& h, const at::Tensor& alpha,
                            const at::Tensor& count) {
  const Layout L = layout_of(omega);
  const auto st = omega.scalar_type();
  TORCH_CHECK(st == at::kFloat || st == at::kDouble,
              "layer_statistics(cpu): contributors must be float32 or float64");
  same_as_omega(omega, omega, "omega");
  same_as_omega(h, omega, "h");
  same_as_omega(alpha, omega, "alpha");
  check_count(count, L.K, L.P);
  return st;
}

// Returns [pixel [NUM_PIXEL, P], entries [NUM_ENTRY, K, P] (full) or an empty tensor,
// coefficients [K, Pp] (with ``coefficients``: what the backward takes; else empty)].
std::vector<at::Tensor> layer_forward(const at::Tensor& omega, const at::Tensor& h,
                                      const at::Tensor& alpha, const at::Tensor& count,
                                      double tau_h, bool running_mean, bool footprint_alpha,
                                      bool q_foot_mean, double eps, double sec_rel_scale,
                                      bool layers, bool full, bool coefficients) {
  const auto st = check_inputs(omega, h, alpha, count);
  const Layout L = layout_of(omega);
  const int64_t K = L.K, P = L.P;
  const auto q =
      params(tau_h, running_mean, footprint_alpha, q_foot_mean, eps, sec_rel_scale, layers, full);
  const auto opt = omega.options();
  at::Tensor px = at::empty({NUM_PIXEL, P}, opt);
  at::Tensor ent = full ? at::zeros({NUM_ENTRY, K, P}, opt) : at::empty({0}, opt);
  at::Tensor coef = coefficients ? at::empty({K, L.padded()}, opt) : at::empty({0}, opt);
  AT_DISPATCH_FLOATING_TYPES(st, "layer_forward", [&] {
    forward_all<scalar_t>(L, omega.data_ptr<scalar_t>(), h.data_ptr<scalar_t>(),
                          alpha.data_ptr<scalar_t>(), count.data_ptr<int64_t>(), cast<scalar_t>(q),
                          px.data_ptr<scalar_t>(), full ? ent.data_ptr<scalar_t>() : nullptr,
                          coefficients ? coef.data_ptr<scalar_t>() : nullptr);
  });
  return {px, ent, coef};
}

// Gradients of O, sigma_h, B_sec and F_far (rows of grad [4, P]) with respect to omega and h, in
// omega's layout (zero past a pixel's count), from the inputs, pixel rows and coefficients of a
// forward with ``coefficients``.
std::vector<at::Tensor> layer_backward(const at::Tensor& grad, const at::Tensor& omega,
                                       const at::Tensor& h, const at::Tensor& count,
                                       const at::Tensor& pixel, const at::Tensor& coef,
                                       double eps) {
  const auto st = check_inputs(omega, h, omega, count);
  const Layout L = layout_of(omega);
  const int64_t K = L.K, P = L.P, Pp = L.padded();
  TORCH_CHECK(grad.scalar_type() == st && grad.is_contiguous() && grad.dim() == 2 &&
                  grad.size(0) == 4 && grad.size(1) == P,
              "layer_statistics(cpu): grad must be a contiguous [4, P] tensor");
  TORCH_CHECK(pixel.scalar_type() == st && pixel.is_contiguous() && pixel.dim() == 2 &&
                  pixel.size(0) == NUM_PIXEL && pixel.size(1) == P,
              "layer_statistics(cpu): pixel must be the forward's [", NUM_PIXEL, ", P] rows");
  TORCH_CHECK(coef.scalar_type() == st && coef.is_contiguous() && coef.dim() == 2 &&
                  coef.size(0) == K && coef.size(1) == Pp,
              "layer_statistics(cpu): coefficients must be the forward's [K, ", Pp, "] rows");
  at::Tensor gw = at::empty_like(omega), gh = at::empty_like(omega);
  AT_DISPATCH_FLOATING_TYPES(st, "layer_backward", [&] {
    backward_all<scalar_t>(L, grad.data_ptr<scalar_t>(), omega.data_ptr<scalar_t>(),
                           h.data_ptr<scalar_t>(), count.data_ptr<int64_t>(),
                           pixel.data_ptr<scalar_t>(), coef.data_ptr<scalar_t>(),
                           static_cast<scalar_t>(eps), gw.data_ptr<scalar_t>(),
                           gh.data_ptr<scalar_t>());
  });
  return {gw, gh};
}

}  // namespace

TORCH_LIBRARY(hlc_layers, m) {
  m.def(
      "forward(Tensor omega, Tensor h, Tensor alpha, Tensor count, float tau_h, bool running_mean, "
      "bool footprint_alpha, bool q_foot_mean, float eps, float sec_rel_scale, bool layers, "
      "bool full, bool coefficients) -> Tensor[]",
      &layer_forward);
  m.def(
      "backward(Tensor grad, Tensor omega, Tensor h, Tensor count, Tensor pixel, "
      "Tensor coefficients, float eps) -> Tensor[]",
      &layer_backward);
}
