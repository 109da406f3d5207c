// CPU rasterizer, backward (3DGS): each tile back to front from the pairs the forward took,
// transmittance recovered by division, per-rank gradient records accumulated per thread and
// summed per Gaussian in a fixed order (bit-reproducible for a given thread count); listed
// contributors' omega and altitude gradients enter the same pass.
#include <omp.h>

#include "raster_cpu.h"

namespace hlc_raster_cpu {
namespace {

// Backward of one tile, back to front (3DGS): transmittance recovered by division, S the
// weighted feature/opacity gradient of everything behind (initialised with the background's).
// Accumulates per-rank gradient records [mx, my, a, b, c, o, f_0..f_{C-1}] into G (with the
// altitude gradient h before the features when LISTED).
//
// Listed contributors (the first K pairs taken at a pixel, in front-to-back order) may carry
// gradients of their omega = alpha T and altitude h (gw, gh [tiles, K, TP], tile-major as the
// forward writes them; K = 0 when none): a pair's omega gradient adds to its weight gradient fd
// like a feature, its h gradient goes to the Gaussian's altitude (record slot 6). A pair's list
// slot is counted from the back: the pixel's number of taken pairs (ntaken) minus the taken pairs
// behind it, minus one.
template <bool LISTED>
void backward_tile(int t, int tw, int W, int H, int C, const Rec* recs, const float* fs,
                   const int32_t* off, const int32_t* ids, const float* Tf, const int32_t* last_in,
                   const float* gout, const float* gop, const float* bg, int K,
                   const int32_t* ntaken, const float* gw, const float* gh, float* G, float* gF,
                   float* accf) {
  const int X0 = (t % tw) * TILE, Y0 = (t / tw) * TILE;
  const int nx = std::min(TILE, W - X0), ny = std::min(TILE, H - Y0);
  const int F0 = LISTED ? 7 : 6, KG = F0 + C;  // record: [mx, my, a, b, c, o, (h,) f...]
  alignas(64) float T[TP], S[TP], gO[TP];
  alignas(64) int32_t last[TP], slot[TP];
  alignas(64) float xc[TILE];
  for (int lx = 0; lx < TILE; ++lx) xc[lx] = static_cast<float>(X0 + lx) + 0.5f;
  int kmax = 0;
  // per row, 1 + the last list position any of its pixels took: a row is skipped for the pairs
  // behind it (all its lanes would be masked out: bit-identical)
  int32_t row_last[TILE] = {};
  for (int p = 0; p < TP; ++p) {
    T[p] = 1.0f;
    S[p] = gO[p] = 0.0f;
    last[p] = 0;
    slot[p] = -1;  // the list slot of the next taken pair met (back to front)
  }
  std::fill(gF, gF + C * TP, 0.0f);
  for (int ly = 0; ly < ny; ++ly)
    for (int lx = 0; lx < nx; ++lx) {
      const int p = ly * TILE + lx;
      const int64_t q = static_cast<int64_t>(Y0 + ly) * W + X0 + lx;
      float bgdot = 0.0f;
      for (int ch = 0; ch < C; ++ch) {
        gF[ch * TP + p] = gout[q * C + ch];
        bgdot += bg[ch] * gout[q * C + ch];
      }
      T[p] = Tf[q];
      S[p] = Tf[q] * bgdot;
      gO[p] = gop[q];
      last[p] = last_in[q];
      if (K > 0) slot[p] = ntaken[q] - 1;
      kmax = std::max(kmax, last[p]);
      row_last[ly] = std::max(row_last[ly], last[p]);
    }
  // this tile's [K, TP] block of the tile-major listed gradients
  const float* gwt = LISTED ? gw + static_cast<int64_t>(t) * K * TP : nullptr;
  const float* ght = LISTED ? gh + static_cast<int64_t>(t) * K * TP : nullptr;
  if constexpr (LISTED) {
    // Fetched ahead into the cache, in address order: the lookups below jump between entries
    // lane by lane, a pattern the hardware prefetchers do not follow (measured on a 184 x 184
    // view at K = 64: this backward 21.4 -> 19.0 ms).
    int kl = 0;
    for (int p = 0; p < TP; ++p) kl = std::max(kl, slot[p] + 1);
    kl = std::min(kl, K);
    for (int i = 0; i < kl * TP; i += 16) {
      __builtin_prefetch(gwt + i);
      __builtin_prefetch(ght + i);
    }
  }
  const int k0 = off[t];
  for (int k = kmax - 1; k >= 0; --k) {
    const int r = ids[k0 + k];
    if (k >= 4) {  // the records and this thread's gradient record: random ranks
      const int64_t ra = ids[k0 + k - 4];
      __builtin_prefetch(recs + ra);
      __builtin_prefetch(fs + ra * C);
      __builtin_prefetch(G + ra * KG, 1);
      __builtin_prefetch(G + ra * KG + KG - 1, 1);
    }
    const Rec R = recs[r];
    const Span s = clip(R, X0, Y0, nx, ny);
    const float* f = fs + static_cast<int64_t>(r) * C;
    // per-lane moments of dL/dpower (gm::power_vjp_moments) and dL/dopacity
    alignas(64) float mx_[TILE] = {}, my_[TILE] = {}, mxx[TILE] = {}, mxy[TILE] = {},
                      myy[TILE] = {}, so[TILE] = {}, sh[TILE] = {};
    std::fill(accf, accf + C * TILE, 0.0f);
    int any = 0;
    for (int ly = s.ya; ly <= s.yb; ++ly) {
      if (k >= row_last[ly]) continue;
      const float dy = (static_cast<float>(Y0 + ly) + 0.5f) - R.my;
      float* Tr = T + ly * TILE;
      float* Sr = S + ly * TILE;
      const int32_t* ls = last + ly * TILE;
      int32_t* sl = slot + ly * TILE;
      // This row's listed-pair gradients, by lane (lanes whose next taken pair is not listed get
      // 0). Fetched only while some lane's next pair is listed: going back to front, most pairs
      // of a pixel come before its list is reached.
      alignas(64) float gwl[TILE], ghl[TILE];
      const float* gwp = kZeroRow;
      const float* ghp = kZeroRow;
      if constexpr (LISTED) {
        int any_listed = 0;
#pragma omp simd reduction(| : any_listed)
        for (int lx = 0; lx < TILE; ++lx)
          any_listed |= (sl[lx] >= 0 ? 1 : 0) & (sl[lx] < K ? 1 : 0);
        if (any_listed) {
          const float* gwr = gwt + ly * TILE;
          const float* ghr = ght + ly * TILE;
#pragma omp simd
          for (int lx = 0; lx < TILE; ++lx) {
            const int c = sl[lx];
            const int ok = (c >= 0 ? 1 : 0) & (c < K ? 1 : 0);
            const int at = ok ? c * TP + lx : lx;  // (lanes not ok read entry 0, unused)
            gwl[lx] = ok ? gwr[at] : 0.0f;
            ghl[lx] = ok ? ghr[at] : 0.0f;
          }
          gwp = gwl;
          ghp = ghl;
        }
      }
      alignas(64) float fd[TILE], wv[TILE];
      for (int lx = 0; lx < TILE; ++lx) fd[lx] = gO[ly * TILE + lx];
      for (int ch = 0; ch < C; ++ch) {
        const float fc = f[ch];
        const float* g = gF + ch * TP + ly * TILE;
#pragma omp simd
        for (int lx = 0; lx < TILE; ++lx) fd[lx] += fc * g[lx];
      }
      int nin = 0;
#pragma omp simd reduction(+ : nin)
      for (int lx = 0; lx < TILE; ++lx) {
        const float dx = xc[lx] - R.mx;
        const float pw = gm::power(R.a, R.b, R.c, dx, dy);
        const float G = gm::fast_exp(-pw);
        const float alpha = gm::alpha_clamp(gm::alpha_raw(R.o, G));
        const int in = (lx >= s.xa ? 1 : 0) & (lx <= s.xb ? 1 : 0) & (k < ls[lx] ? 1 : 0) &
                       (gm::contributes(pw, alpha) ? 1 : 0);
        const float inv = 1.0f / (1.0f - alpha);
        const float Ti = Tr[lx] * inv;  // transmittance in front of this Gaussian
        const float fdp = fd[lx] + (in ? gwp[lx] : 0.0f);  // + this pair's omega gradient
        const float dLda = gm::dl_dalpha(Ti, fdp, Sr[lx], inv);
        float dLdo;
        float dLdp = gm::alpha_vjp(R.o, G, dLda, &dLdo);
        dLdp = in ? dLdp : 0.0f;  // masked once: every sum below is then unconditional
        const float w = alpha * Ti;
        Tr[lx] = in ? Ti : Tr[lx];
        Sr[lx] = in ? Sr[lx] + w * fdp : Sr[lx];
        if constexpr (LISTED) {
          sl[lx] -= in;
          sh[lx] += in ? ghp[lx] : 0.0f;
        }
        wv[lx] = in ? w : 0.0f;
        const float t1 = dLdp * dx, t2 = dLdp * dy;
        mx_[lx] += t1;
        my_[lx] += t2;
        mxx[lx] += t1 * dx;
        mxy[lx] += t1 * dy;
        myy[lx] += t2 * dy;
        so[lx] += in ? dLdo : 0.0f;
        nin += in;
      }
      if (nin == 0) continue;
      any = 1;
      for (int ch = 0; ch < C; ++ch) {
        const float* g = gF + ch * TP + ly * TILE;
        float* a = accf + ch * TILE;
#pragma omp simd
        for (int lx = 0; lx < TILE; ++lx) a[lx] += wv[lx] * g[lx];
      }
    }
    if (!any) continue;
    float* Gr = G + static_cast<int64_t>(r) * KG;
    float v[6] = {0, 0, 0, 0, 0, 0};
    for (int lx = 0; lx < TILE; ++lx) {
      v[0] += mx_[lx];
      v[1] += my_[lx];
      v[2] += mxx[lx];
      v[3] += mxy[lx];
      v[4] += myy[lx];
      v[5] += so[lx];
    }
    float g5[5];
    gm::power_vjp_moments(R.a, R.b, R.c, v[0], v[1], v[2], v[3], v[4], &g5[0], &g5[1], &g5[2],
                          &g5[3], &g5[4]);
    for (int j = 0; j < 5; ++j) Gr[j] += g5[j];
    Gr[5] += v[5];
    if constexpr (LISTED) {
      float hsum = 0.0f;
      for (int lx = 0; lx < TILE; ++lx) hsum += sh[lx];
      Gr[6] += hsum;
    }
    for (int ch = 0; ch < C; ++ch) {
      float sum = 0.0f;
      for (int lx = 0; lx < TILE; ++lx) sum += accf[ch * TILE + lx];
      Gr[F0 + ch] += sum;
    }
  }
}

}  // namespace

void backward_tiles(const BackwardArgs& a) {
  const int W = a.W, H = a.H, C = a.C, K = a.K, nth = a.nth;
  const int64_t M = a.M;
  const bool listed = K > 0;
  const int F0 = listed ? 7 : 6, KG = F0 + C;  // per-rank record, as in backward_tile
  const int tw = (W + TILE - 1) / TILE, th = (H + TILE - 1) / TILE, nt = tw * th;
  // One gradient record per rank and thread: tiles of one Gaussian run on different threads.
  std::unique_ptr<float[]> buf(new float[static_cast<size_t>(nth) * M * KG]);
  float* pbuf = buf.get();
#pragma omp parallel num_threads(nth)
  {
    DenormalsOff ftz;
    const int tid = omp_get_thread_num(), nthr = omp_get_num_threads();
    float* G = pbuf + static_cast<int64_t>(tid) * M * KG;
    std::fill(G, G + M * KG, 0.0f);
    std::vector<float> gF(static_cast<size_t>(C) * TP), accf(static_cast<size_t>(C) * TILE);
    // Tiles dealt round-robin, not dynamically: each thread's partial sums then add up in a fixed
    // order, so runs are bit-reproducible for a given thread count (measured: no slower here).
#pragma omp for schedule(static, 1)
    for (int t = 0; t < nt; ++t)
      if (listed)
        backward_tile<true>(t, tw, W, H, C, a.recs, a.feats, a.off, a.ids, a.T_final, a.last,
                            a.g_out, a.g_opacity, a.bg, K, a.ntaken, a.g_omega, a.g_h, G,
                            gF.data(), accf.data());
      else
        backward_tile<false>(t, tw, W, H, C, a.recs, a.feats, a.off, a.ids, a.T_final, a.last,
                             a.g_out, a.g_opacity, a.bg, 0, a.ntaken, a.g_omega, a.g_h, G,
                             gF.data(), accf.data());
    // (the implicit barrier of the loop above orders every thread's writes before this sum)
#pragma omp for schedule(static)
    for (int64_t r = 0; r < M; ++r) {
      const int64_t g = a.order[r];
      auto sum = [&](int j) {
        float v = 0.0f;
        for (int u = 0; u < nthr; ++u) v += pbuf[(static_cast<int64_t>(u) * M + r) * KG + j];
        return v;
      };
      a.g_means[2 * g] = sum(0);
      a.g_means[2 * g + 1] = sum(1);
      a.g_conics[3 * g] = sum(2);
      a.g_conics[3 * g + 1] = sum(3);
      a.g_conics[3 * g + 2] = sum(4);
      a.g_opacities[g] = sum(5);
      a.g_altitude[g] = listed ? sum(6) : 0.0f;
      for (int ch = 0; ch < C; ++ch) a.g_features[g * C + ch] = sum(F0 + ch);
    }
  }
}

}  // namespace hlc_raster_cpu
