// CPU rasterizer, forward: each 16 x 16 tile composited front to back over its list of ranks,
// with early termination, and (K > 0) each pixel's first K contributors: their ids and the
// listed alpha, omega = alpha T and altitude, tile-major. The inner loops run over one tile row
// (16 pixels) with `#pragma omp simd` so that g++ vectorises them (one AVX-512 register per row);
// all per-pair math comes from gauss_math.h, which the CUDA backend shares.
#include <omp.h>

#include "raster_cpu.h"

namespace hlc_raster_cpu {
namespace {

// Forward of one tile. State per pixel p (tile-local, row-major 16 x 16): transmittance T, feature
// sums acc (channel-major), last = 1 + position in the tile list of the last pair taken (the
// backward starts there), done flag, contributor count.
template <bool CONTRIB>
int64_t forward_tile(int t, int tw, int W, int H, int C, int K, const Rec* recs,
                     const float* fs, const int32_t* order, const int32_t* off,
                     const int32_t* ids, const float* bg, float* out, float* opacity, float* Tf,
                     int32_t* last_out, int64_t* contrib, int32_t* ncontrib, int32_t* ntaken,
                     const float* alt, float* calpha, float* comega, float* ch,
                     int64_t* lcount, float* acc, int32_t* cbuf, float* abuf) {
  const int X0 = (t % tw) * TILE, Y0 = (t / tw) * TILE;
  const int nx = std::min(TILE, W - X0), ny = std::min(TILE, H - Y0);
  alignas(64) float T[TP];
  alignas(64) int32_t last[TP], done[TP], cnt[TP];
  alignas(64) float xc[TILE];
  for (int p = 0; p < TP; ++p) {
    T[p] = 1.0f;
    last[p] = done[p] = cnt[p] = 0;
  }
  std::fill(acc, acc + C * TP, 0.0f);
  for (int lx = 0; lx < TILE; ++lx) xc[lx] = static_cast<float>(X0 + lx) + 0.5f;
  // Pixels still compositing per row: a row whose pixels have all terminated is skipped (its
  // lanes would all be masked out: bit-identical), the tile stops when no row is left.
  int32_t row_live[TILE];
  for (int ly = 0; ly < TILE; ++ly) row_live[ly] = ly < ny ? nx : 0;
  int live_rows = ny;
  // per-lane counter: no horizontal reduction inside the row loop
  alignas(64) int32_t lane_taken[TILE] = {};
  const int k0 = off[t], k1 = off[t + 1];
  for (int k = k0; k < k1; ++k) {
    const int r = ids[k];
    if (k + 4 < k1) {  // tile lists jump through the rank order: fetch ahead
      __builtin_prefetch(recs + ids[k + 4]);
      __builtin_prefetch(fs + static_cast<int64_t>(ids[k + 4]) * C);
    }
    const Rec R = recs[r];
    const Span s = clip(R, X0, Y0, nx, ny);
    const float* f = fs + static_cast<int64_t>(r) * C;
    const int32_t kk = k - k0 + 1;
    for (int ly = s.ya; ly <= s.yb; ++ly) {
      if (row_live[ly] == 0) continue;
      const float dy = (static_cast<float>(Y0 + ly) + 0.5f) - R.my;
      float* Tr = T + ly * TILE;
      int32_t* dn = done + ly * TILE;
      int32_t* ls = last + ly * TILE;
      alignas(64) float wv[TILE], av[TILE];
      // CONTRIB: each lane's list slot and whether this pair enters the list (K counts per pixel)
      alignas(64) int32_t slot[TILE], lst[TILE];
      int32_t* cr = CONTRIB ? cnt + ly * TILE : nullptr;
      int listing = 0, stops = 0;
#pragma omp simd reduction(| : listing) reduction(+ : stops)
      for (int lx = 0; lx < TILE; ++lx) {
        const float dx = xc[lx] - R.mx;
        const float pw = gm::power(R.a, R.b, R.c, dx, dy);
        const float alpha = gm::alpha_clamp(gm::alpha_raw(R.o, gm::fast_exp(-pw)));
        // int masks, not bools: g++ vectorises int & int but not some bool combinations
        const int in = (lx >= s.xa ? 1 : 0) & (lx <= s.xb ? 1 : 0) & (dn[lx] == 0 ? 1 : 0) &
                       (gm::contributes(pw, alpha) ? 1 : 0);
        const float T0 = Tr[lx];
        const float tT = T0 * (1.0f - alpha);
        const int stop = in & (tT < gm::T_EPS ? 1 : 0);
        const int take = in & (tT < gm::T_EPS ? 0 : 1);
        wv[lx] = take ? alpha * T0 : 0.0f;
        Tr[lx] = take ? tT : T0;
        ls[lx] = take ? kk : ls[lx];
        dn[lx] = dn[lx] | stop;
        stops += stop;
        lane_taken[lx] += take;
        if (CONTRIB) {
          const int32_t c = cr[lx];
          const int enter = take & (c < K ? 1 : 0);
          av[lx] = alpha;
          slot[lx] = c;
          lst[lx] = enter;
          listing |= enter;
          cr[lx] = c + take;
        }
      }
      if (stops) {
        row_live[ly] -= stops;
        live_rows -= row_live[ly] == 0 ? 1 : 0;
      }
      for (int ch = 0; ch < C; ++ch) {
        const float fc = f[ch];
        float* A = acc + ch * TP + ly * TILE;
#pragma omp simd
        for (int lx = 0; lx < TILE; ++lx) A[lx] += wv[lx] * fc;
      }
      if (CONTRIB && listing) {
        // Branch-free (a masked scatter into entry-major [K, TP] tile buffers of Gaussian ids and
        // alphas; lanes outside the span have take = 0): the former per-lane branchy loop cost
        // more than the whole forward. Transmittances are not kept: the epilogue recomputes them
        // from the listed alphas, the same products in the same order (bit-identical).
        // Once a row's lists are full (most of a pixel's pairs come after its first K), only
        // the counts move (above): the scatter is skipped.
        const int32_t id = order[r];
        int32_t* cb = cbuf + ly * TILE;
        float* ab = abuf + ly * TILE;
#pragma omp simd
        for (int lx = 0; lx < TILE; ++lx) {
          if (lst[lx]) {
            cb[slot[lx] * TP + lx] = id;
            ab[slot[lx] * TP + lx] = av[lx];
          }
        }
      }
    }
    if (live_rows == 0) break;  // every pixel of the tile has terminated
  }
  int64_t taken = 0;
  for (int lx = 0; lx < TILE; ++lx) taken += lane_taken[lx];
  for (int ly = 0; ly < ny; ++ly)
    for (int lx = 0; lx < nx; ++lx) {
      const int p = ly * TILE + lx;
      const int64_t q = static_cast<int64_t>(Y0 + ly) * W + X0 + lx;
      for (int ch = 0; ch < C; ++ch) out[q * C + ch] = acc[ch * TP + p] + T[p] * bg[ch];
      opacity[q] = 1.0f - T[p];
      Tf[q] = T[p];
      last_out[q] = last[p];
      if (CONTRIB) {
        const int n = std::min(cnt[p], K);
        ncontrib[q] = n;
        ntaken[q] = cnt[p];
        if (contrib) {
          int64_t* dst = contrib + q * K;
          for (int j = 0; j < K; ++j) dst[j] = j < n ? static_cast<int64_t>(cbuf[j * TP + p]) : -1;
        }
      }
    }
  if (CONTRIB) {  // listed alpha, omega = alpha T and altitude h of this tile: its [K, TP] block
                  // of the tile-major [tiles, K, TP] outputs (0 past a lane's count and outside
                  // the image), and the lanes' list lengths
    const int64_t base = static_cast<int64_t>(t) * K * TP;
    float *pa = calpha + base, *pw = comega + base, *ph = ch + base;
    int kt = 0;  // entries listed in some pixel of the tile
    for (int p = 0; p < TP; ++p) {
      const int n = std::min(cnt[p], K);
      lcount[static_cast<int64_t>(t) * TP + p] = n;
      kt = std::max(kt, n);
    }
    alignas(64) float Tl[TP];
    std::fill(Tl, Tl + TP, 1.0f);
    for (int j = 0; j < kt; ++j) {
      const int32_t* cb = cbuf + j * TP;
      const float* as = abuf + j * TP;
      float *a_j = pa + j * TP, *w_j = pw + j * TP, *h_j = ph + j * TP;
#pragma omp simd
      for (int p = 0; p < TP; ++p) {
        const int listed = j < cnt[p] ? 1 : 0;
        const float a = listed ? as[p] : 0.0f;
        a_j[p] = a;
        w_j[p] = a * Tl[p];
        h_j[p] = listed ? alt[listed ? cb[p] : 0] : 0.0f;
        Tl[p] = Tl[p] * (1.0f - a);
      }
    }
    std::fill(pa + kt * TP, pa + K * TP, 0.0f);
    std::fill(pw + kt * TP, pw + K * TP, 0.0f);
    std::fill(ph + kt * TP, ph + K * TP, 0.0f);
  }
  return taken;
}

}  // namespace

int64_t forward_tiles(const ForwardArgs& a) {
  const int W = a.W, H = a.H, C = a.C, K = a.K;
  const int tw = (W + TILE - 1) / TILE, th = (H + TILE - 1) / TILE, nt = tw * th;
  int64_t taken = 0;
#pragma omp parallel num_threads(a.nth) reduction(+ : taken)
  {
    DenormalsOff ftz;
    std::vector<float> acc(static_cast<size_t>(C) * TP);
    std::vector<int32_t> cbuf(static_cast<size_t>(K) * TP);
    std::vector<float> abuf(static_cast<size_t>(K) * TP);
#pragma omp for schedule(dynamic, 1)
    for (int t = 0; t < nt; ++t) {
      taken += K > 0 ? forward_tile<true>(t, tw, W, H, C, K, a.recs, a.feats, a.order, a.off,
                                          a.ids, a.bg, a.out, a.opacity, a.T_final, a.last,
                                          a.contrib, a.ncontrib, a.ntaken, a.altitude, a.l_alpha,
                                          a.l_omega, a.l_h, a.l_count, acc.data(), cbuf.data(),
                                          abuf.data())
                     : forward_tile<false>(t, tw, W, H, C, K, a.recs, a.feats, a.order, a.off,
                                           a.ids, a.bg, a.out, a.opacity, a.T_final, a.last,
                                           a.contrib, a.ncontrib, nullptr, a.altitude, nullptr,
                                           nullptr, nullptr, nullptr, acc.data(), nullptr,
                                           nullptr);
    }
  }
  return taken;
}

}  // namespace hlc_raster_cpu
