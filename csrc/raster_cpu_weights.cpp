// CPU rasterizer, contributor weights (HLC-GS section 3.2): alpha, T, omega, h of each listed
// contributor, and their backward. The native twin of raster_torch.contributor_weights (float32).
// Pixels are taken 16 at a time in row-major order, one SIMD lane each, and the entries
// k = 0..K-1 walked front to back, so the cumulative product along K runs per lane. Outputs are
// entry-major [K, H, W] (contiguous rows of pixels per entry; the Python glue returns them as
// [H, W, K] views), which is also the layout of the layer statistics' rows. Padding (id < 0)
// gives zeros and takes no gradient.
#include <omp.h>

#include <cstring>

#include "raster_cpu.h"

namespace hlc_raster_cpu {
namespace {

constexpr int CW_LANES = 16;

template <typename I>
void cw_forward_block(int64_t q0, int n, int W, int64_t HW, int K, int64_t N, const I* ids,
                      const float* pk, float* A, float* T, float* Om, float* Hh, int* bad) {
  alignas(64) float px[CW_LANES], py[CW_LANES], Tc[CW_LANES];
  for (int l = 0; l < n; ++l) {
    px[l] = static_cast<float>((q0 + l) % W) + 0.5f;
    py[l] = static_cast<float>((q0 + l) / W) + 0.5f;
    Tc[l] = 1.0f;
  }
  int flag = 0;
  for (int k = 0; k < K; ++k) {
    const int64_t o0 = k * HW + q0;
#pragma omp simd reduction(| : flag)
    for (int l = 0; l < n; ++l) {
      const int64_t id = static_cast<int64_t>(ids[(q0 + l) * K + k]);
      const int valid = (id >= 0 ? 1 : 0) & (id < N ? 1 : 0);
      flag |= id >= N ? 1 : 0;
      const float* R = pk + (valid ? id : 0) * CW_REC;
      const float dx = px[l] - R[0], dy = py[l] - R[1];
      const float pw = gm::power(R[2], R[3], R[4], dx, dy);
      const float a = valid ? gm::alpha_clamp(gm::alpha_raw(R[5], gm::fast_exp(-pw))) : 0.0f;
      const float t = Tc[l];
      A[o0 + l] = a;
      T[o0 + l] = valid ? t : 0.0f;
      Om[o0 + l] = a * t;
      Hh[o0 + l] = valid ? R[6] : 0.0f;
      Tc[l] = t * (1.0f - a);
    }
  }
  *bad |= flag;
}

// Backward of one block of lanes, back to front along K (gm::contrib_dl_dalpha), then through
// alpha = min(0.99, o exp(-power)) and the power to the mean and conic; each entry's gradient
// record [mx, my, a, b, c, o, altitude, -] goes into this thread's buffer G [N, 8].
template <typename I>
void cw_backward_block(int64_t q0, int n, int W, int64_t HW, int K, const I* ids,
                       const float* pk, const float* A, const float* T, const GradView* gv,
                       float* G) {
  alignas(64) float px[CW_LANES], py[CW_LANES], S[CW_LANES];
  alignas(64) int64_t base[4][CW_LANES];
  for (int l = 0; l < n; ++l) {
    const int64_t x = (q0 + l) % W, y = (q0 + l) / W;
    px[l] = static_cast<float>(x) + 0.5f;
    py[l] = static_cast<float>(y) + 0.5f;
    S[l] = 0.0f;
    for (int j = 0; j < 4; ++j) base[j][l] = y * gv[j].sy + x * gv[j].sx;
  }
  const float *ga = gv[0].p, *gT = gv[1].p, *gw = gv[2].p, *gh = gv[3].p;
  // Lanes whose upstream gradient is zero at every entry take no gradient (S stays 0 and every
  // term vanishes): skip them. HLC-GS's loss weights are exactly 0 at most pixels (R_HLC = 0
  // wherever rho_sigma = U_dom = 0), so this skips most of the work there.
  int act[CW_LANES], na = 0;
  for (int l = 0; l < n; ++l) {
    bool any = false;
    for (int k = 0; k < K && !any; ++k)
      any = ga[base[0][l] + k * gv[0].sk] != 0.0f || gT[base[1][l] + k * gv[1].sk] != 0.0f ||
            gw[base[2][l] + k * gv[2].sk] != 0.0f || gh[base[3][l] + k * gv[3].sk] != 0.0f;
    if (any) act[na++] = l;
  }
  if (!na) return;
  for (int k = K - 1; k >= 0; --k) {
    const int64_t o0 = k * HW + q0;
    const int64_t ka = k * gv[0].sk, kT = k * gv[1].sk, kw = k * gv[2].sk, kh = k * gv[3].sk;
    for (int j = 0; j < na; ++j) {
      const int l = act[j];
      const int64_t id = static_cast<int64_t>(ids[(q0 + l) * K + k]);
      if (id < 0) continue;  // padding; ids < N: checked by the forward
      const float* R = pk + id * CW_REC;
      const float a = A[o0 + l], t = T[o0 + l];
      const float gwl = gw[base[2][l] + kw];
      const float inv = 1.0f / (1.0f - a);
      const float dLda = gm::contrib_dl_dalpha(ga[base[0][l] + ka], gwl, t, S[l], inv);
      S[l] += gm::contrib_suffix_term(gT[base[1][l] + kT], gwl, a, t);
      const float dx = px[l] - R[0], dy = py[l] - R[1];
      const float ca = R[2], cb = R[3], cc = R[4];
      const float Gf = gm::fast_exp(-gm::power(ca, cb, cc, dx, dy));
      float dLdo, gmx, gmy, gca, gcb, gcc;
      const float dLdp = gm::alpha_vjp(R[5], Gf, dLda, &dLdo);
      gm::power_vjp(ca, cb, cc, dx, dy, dLdp, &gmx, &gmy, &gca, &gcb, &gcc);
      float* Gr = G + id * 8;  // ids repeat across lanes: a scalar scatter
      Gr[0] += gmx;
      Gr[1] += gmy;
      Gr[2] += gca;
      Gr[3] += gcb;
      Gr[4] += gcc;
      Gr[5] += dLdo;
      Gr[6] += gh[base[3][l] + kh];
    }
  }
}

}  // namespace

void pack_weight_records(int64_t N, const float* m, const float* cn, const float* op,
                         const float* al, float* pk, int nth) {
#pragma omp parallel for num_threads(nth) schedule(static)
  for (int64_t g = 0; g < N; ++g) {
    const float r[CW_REC] = {m[2 * g], m[2 * g + 1], cn[3 * g], cn[3 * g + 1], cn[3 * g + 2],
                             op[g], al[g], 0.0f};
    std::memcpy(pk + g * CW_REC, r, sizeof r);
  }
}

int contrib_weights(ContributorIds ids, int H, int W, int K, int64_t N, const float* pk,
                    float* pa, float* pt, float* pw, float* ph, int nth) {
  const int64_t HW = static_cast<int64_t>(H) * W;
  const int64_t nb = (HW + CW_LANES - 1) / CW_LANES;
  const bool i64 = ids.i64 != nullptr;
  const int64_t* id64 = ids.i64;
  const int32_t* id32 = ids.i32;
  int bad = 0;
#pragma omp parallel for num_threads(nth) schedule(static) reduction(| : bad)
  for (int64_t b = 0; b < nb; ++b) {
    DenormalsOff ftz;
    const int64_t q0 = b * CW_LANES;
    const int n = static_cast<int>(std::min<int64_t>(CW_LANES, HW - q0));
    if (i64)
      cw_forward_block(q0, n, W, HW, K, N, id64, pk, pa, pt, pw, ph, &bad);
    else
      cw_forward_block(q0, n, W, HW, K, N, id32, pk, pa, pt, pw, ph, &bad);
  }
  return bad;
}

void contrib_weights_grad(ContributorIds ids, int H, int W, int K, int64_t N, const float* pk,
                          const float* pa, const float* pt, const GradView* gv, float* pgm,
                          float* pgc, float* pgo, float* pgh, int nth) {
  const int64_t HW = static_cast<int64_t>(H) * W;
  const bool i64 = ids.i64 != nullptr;
  const int64_t* id64 = ids.i64;
  const int32_t* id32 = ids.i32;
  const int64_t nb = (HW + CW_LANES - 1) / CW_LANES;
  std::unique_ptr<float[]> buf(new float[static_cast<size_t>(nth) * std::max<int64_t>(N, 1) * 8]);
  float* pbuf = buf.get();
#pragma omp parallel num_threads(nth)
  {
    DenormalsOff ftz;
    const int tid = omp_get_thread_num(), nthr = omp_get_num_threads();
    float* G = pbuf + static_cast<int64_t>(tid) * N * 8;
    std::fill(G, G + N * 8, 0.0f);
#pragma omp barrier
#pragma omp for schedule(static)
    for (int64_t b = 0; b < nb; ++b) {
      const int64_t q0 = b * CW_LANES;
      const int n = static_cast<int>(std::min<int64_t>(CW_LANES, HW - q0));
      if (i64)
        cw_backward_block(q0, n, W, HW, K, id64, pk, pa, pt, gv, G);
      else
        cw_backward_block(q0, n, W, HW, K, id32, pk, pa, pt, gv, G);
    }
#pragma omp for schedule(static)
    for (int64_t g = 0; g < N; ++g) {
      float r[7] = {0, 0, 0, 0, 0, 0, 0};
      for (int u = 0; u < nthr; ++u) {
        const float* Gr = pbuf + (static_cast<int64_t>(u) * N + g) * 8;
        for (int j = 0; j < 7; ++j) r[j] += Gr[j];
      }
      pgm[2 * g] = r[0];
      pgm[2 * g + 1] = r[1];
      pgc[3 * g] = r[2];
      pgc[3 * g + 1] = r[3];
      pgc[3 * g + 2] = r[4];
      pgo[g] = r[5];
      pgh[g] = r[6];
    }
  }
}

}  // namespace hlc_raster_cpu
