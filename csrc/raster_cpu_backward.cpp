// CPU rasterizer, backward (3DGS): each tile back to front over the pairs the forward kept
// (Replay): only the rows where a piece kept a pixel, never a listed Gaussian or a pixel the
// forward did not take, so no compositing test and no per-pixel bookkeeping of how far back each
// pixel reaches. A row is one 16-lane vector (`#pragma omp simd`); the per-pixel state
// (transmittance, recovered by division; the suffix sum S; the upstream gradients) lives in the
// tile's rows. Every per-pair value is gauss_math.h's, as in the forward. Each piece writes one
// gradient record to its entry's rank-major slot; a Gaussian's gradient is the sum of its
// (contiguous) records in tile order, so the result depends neither on the thread count nor on
// which thread ran which tile (tiles are dealt dynamically). Listed contributors' omega and
// altitude gradients enter the same pass.
#include <omp.h>

#include "raster_cpu.h"
#include "raster_cpu_lanes.h"

namespace hlc_raster_cpu {
namespace {

using lanes::L;
constexpr int kAhead = 8;  // tile-list entries fetched ahead

inline int round_up(int n) { return (n + L - 1) & ~(L - 1); }

struct BwdState {
  alignas(64) float T[TP], S[TP], gO[TP];
  Aligned<float> gF;         // [C, TP] upstream feature gradients, channel-major rows
  Aligned<float> lanes;      // [KGP, L] per-lane sums of the current piece's record
};

// Backward of one tile. A gradient record per entry: [mx, my, a, b, c, o, (h,) f...], zero for
// an entry without kept pairs. Listed contributors (the first K pairs taken at a pixel, in
// front-to-back order) may carry gradients of their omega = alpha T and altitude h (gw, gh
// [tiles, K, TP], tile-major as the forward writes them): a pair's omega gradient adds to its
// weight gradient like a feature, its h gradient goes to the Gaussian's altitude (record slot 6).
// The pair's slot is the forward's.
template <bool LISTED>
void backward_tile(int t, int tw, const BackwardArgs& a, int KGP, BwdState& st, float* G2,
                   Counters& cn) {
  const int W = a.W, H = a.H, C = a.C, K = a.K;
  const int X0 = (t % tw) * TILE, Y0 = (t / tw) * TILE;
  const int nx = std::min(TILE, W - X0), ny = std::min(TILE, H - Y0);
  constexpr int F0 = LISTED ? 7 : 6;
  float* gF = st.gF.data();
  std::fill(st.T, st.T + TP, 1.0f);  // pixels outside the image: no pair reads them
  std::fill(st.S, st.S + TP, 0.0f);
  std::fill(st.gO, st.gO + TP, 0.0f);
  std::fill(gF, gF + static_cast<size_t>(C) * TP, 0.0f);
  for (int ly = 0; ly < ny; ++ly)
    for (int lx = 0; lx < nx; ++lx) {
      const int p = ly * TILE + lx;
      const int64_t q = static_cast<int64_t>(Y0 + ly) * W + X0 + lx;
      float bgdot = 0.0f;
      for (int ch = 0; ch < C; ++ch) {
        gF[ch * TP + p] = a.g_out[q * C + ch];
        bgdot += a.bg[ch] * a.g_out[q * C + ch];
      }
      st.T[p] = a.T_final[q];
      st.S[p] = a.T_final[q] * bgdot;
      st.gO[p] = a.g_opacity[q];
    }
  const float* gwt = LISTED ? a.g_omega + static_cast<int64_t>(t) * K * TP : nullptr;
  const float* ght = LISTED ? a.g_h + static_cast<int64_t>(t) * K * TP : nullptr;
  const int k0 = a.off[t], k1 = a.off[t + 1];
  if constexpr (LISTED) {
    // The listed gradients' rows in use, fetched into the cache in address order: the lookups
    // below jump between entry rows lane by lane, a pattern the hardware prefetchers do not
    // follow.
    int kl = 0;
    for (int k = k0; k < k1; ++k) kl += a.rp.kept[k] > 0 ? 1 : 0;  // (bounds the slots in use)
    kl = std::min(kl, K);
    for (int i = 0; i < kl * TP; i += L) {
      __builtin_prefetch(gwt + i);
      __builtin_prefetch(ght + i);
    }
  }
  int64_t mm = a.rp.mask_off[t + 1];               // row masks, walked back
  int64_t mp = LISTED ? a.rp.pair_off[t + 1] : 0;  // kept pairs' slots, walked back
  float* lanes = st.lanes.data();
  alignas(64) float xc[L];
  for (int lx = 0; lx < L; ++lx) xc[lx] = static_cast<float>(X0 + lx) + 0.5f;
  for (int k = k1 - 1; k >= k0; --k) {
    float* Gr = G2 + static_cast<int64_t>(a.entry_slot[k]) * KGP;
    const int n = a.rp.kept[k];
    if (n == 0) {
      std::fill(Gr, Gr + KGP, 0.0f);
      continue;
    }
    if (k - kAhead >= k0) {  // the records of pieces to come: random ranks
      const int64_t ra = a.ids[k - kAhead];
      __builtin_prefetch(a.recs + ra);
      __builtin_prefetch(a.feats + ra * C);
      __builtin_prefetch(G2 + static_cast<int64_t>(a.entry_slot[k - kAhead]) * KGP, 1);
    }
    const int first = a.rp.rows[k] & 0xff, nrow = a.rp.rows[k] >> 8;
    mm -= nrow;
    const uint16_t* masks = a.rp.masks + mm;
    mp -= LISTED ? n : 0;
    const int16_t* sp = LISTED ? a.rp.slots + mp : nullptr;
    const int r = a.ids[k];
    const Rec R = a.recs[r];
    const float* f = a.feats + static_cast<int64_t>(r) * C;
    cn.bwd_pieces += 1;
    cn.bwd_pairs += n;
    // per-lane sums of the record: moments of dL/dpower (gm::power_vjp_moments) in rows 0-4,
    // dL/dopacity 5, (dL/dh 6,) dL/df from row F0
    // (the first ones as local arrays: no aliasing with the state rows)
    std::fill(lanes + F0 * L, lanes + (F0 + C) * L, 0.0f);
    alignas(64) float mx_[L] = {}, my_[L] = {}, mxx[L] = {}, mxy[L] = {}, myy[L] = {}, so[L] = {},
                      sh[L] = {};
    alignas(64) float dxr[L];
    for (int l = 0; l < L; ++l) dxr[l] = xc[l] - R.mx;
    for (int j = 0; j < nrow; ++j) {
      const uint32_t m = masks[j];
      if (!m) continue;
      cn.bwd_rows += 1;
      cn.bwd_lanes += L;
      const int ly = first + j;
      const float dy = (static_cast<float>(Y0 + ly) + 0.5f) - R.my;
      float* Tr = st.T + ly * TILE;
      float* Sr = st.S + ly * TILE;
      alignas(64) float fd[L], wv[L];
      alignas(64) int32_t slot[L];
      // fd = dL/dO + f . dL/dF at each lane's pixel
      const float* go = st.gO + ly * TILE;
#pragma omp simd
      for (int l = 0; l < L; ++l) fd[l] = go[l];
      for (int ch = 0; ch < C; ++ch) {
        const float fc = f[ch];
        const float* g = gF + ch * TP + ly * TILE;
#pragma omp simd
        for (int l = 0; l < L; ++l) fd[l] += fc * g[l];
      }
      if constexpr (LISTED) {  // this row's pairs' list slots, at their lanes
        lanes::expand_i16(m, sp, kSlotNone, slot);
        sp += lanes::popcount(m);
      }
#pragma omp simd
      for (int l = 0; l < L; ++l) {
        const int valid = static_cast<int>(m >> l & 1u);
        const float dx = dxr[l];
        const float pw = gm::power(R.a, R.b, R.c, dx, dy);
        const float G = gm::fast_exp(-pw);
        const float alpha = gm::alpha_clamp(gm::alpha_raw(R.o, G));
        const float inv = 1.0f / (1.0f - alpha);
        const float Ti = Tr[l] * inv;  // transmittance in front of this Gaussian
        float gw = 0.0f, gh = 0.0f;
        if constexpr (LISTED) {
          const int s = slot[l];
          const int listed = valid & (s < K ? 1 : 0);
          const int at = listed ? s * TP + ly * TILE + l : 0;
          gw = listed ? gwt[at] : 0.0f;  // this pair's omega gradient
          gh = listed ? ght[at] : 0.0f;
        }
        const float fdp = fd[l] + gw;
        const float dLda = gm::dl_dalpha(Ti, fdp, Sr[l], inv);
        float dLdo;
        float dLdp = gm::alpha_vjp(R.o, G, dLda, &dLdo);
        dLdp = valid ? dLdp : 0.0f;  // masked once: every sum below is then unconditional
        const float w = alpha * Ti;
        Tr[l] = valid ? Ti : Tr[l];
        Sr[l] = valid ? Sr[l] + w * fdp : Sr[l];
        wv[l] = valid ? w : 0.0f;
        const float t1 = dLdp * dx, t2 = dLdp * dy;
        mx_[l] += t1;
        my_[l] += t2;
        mxx[l] += t1 * dx;
        mxy[l] += t1 * dy;
        myy[l] += t2 * dy;
        so[l] += valid ? dLdo : 0.0f;
        if constexpr (LISTED) sh[l] += gh;
      }
      for (int ch = 0; ch < C; ++ch) {
        const float* g = gF + ch * TP + ly * TILE;
        float* sf = lanes + (F0 + ch) * L;
#pragma omp simd
        for (int l = 0; l < L; ++l) sf[l] += wv[l] * g[l];
      }
    }
    float* const acc7[7] = {mx_, my_, mxx, mxy, myy, so, sh};
    for (int j = 0; j < F0; ++j) std::copy(acc7[j], acc7[j] + L, lanes + j * L);
    for (int j0 = 0; j0 < KGP; j0 += L) lanes::lane_sums16(lanes + j0 * L, Gr + j0);
    gm::power_vjp_moments(R.a, R.b, R.c, Gr[0], Gr[1], Gr[2], Gr[3], Gr[4], &Gr[0], &Gr[1],
                          &Gr[2], &Gr[3], &Gr[4]);
  }
}

}  // namespace

Counters backward_tiles(const BackwardArgs& a) {
  const int W = a.W, H = a.H, C = a.C, K = a.K, nth = a.nth;
  const bool listed = K > 0;
  const int F0 = listed ? 7 : 6, KG = F0 + C;  // per-entry record, as in backward_tile
  const int KGP = round_up(KG);                // padded to whole cache lines
  const int tw = (W + TILE - 1) / TILE, th = (H + TILE - 1) / TILE, nt = tw * th;
  const int64_t P = a.off[nt];
  Aligned<float>& buf = backward_scratch();
  buf.reserve(static_cast<size_t>(std::max<int64_t>(P, 1)) * KGP);
  float* G2 = buf.data();
  std::vector<Counters> cns(nth);
#pragma omp parallel num_threads(nth)
  {
    DenormalsOff ftz;
    const int tid = omp_get_thread_num();
    std::unique_ptr<BwdState> st(new BwdState);
    st->gF.reserve(static_cast<size_t>(C) * TP);
    st->lanes.reserve(static_cast<size_t>(KGP) * L);
    std::fill(st->lanes.data(), st->lanes.data() + KGP * L, 0.0f);  // (padding rows stay 0)
#pragma omp for schedule(dynamic, 1)
    for (int t = 0; t < nt; ++t)
      if (listed)
        backward_tile<true>(t, tw, a, KGP, *st, G2, cns[tid]);
      else
        backward_tile<false>(t, tw, a, KGP, *st, G2, cns[tid]);
    // (the implicit barrier of the loop above orders every thread's records before the sums)
    // Each Gaussian's records are contiguous: summed in tile order, written in id order.
    alignas(64) float sum[64];
    std::vector<float> big(KGP > 64 ? KGP : 0);
    float* acc = KGP > 64 ? big.data() : sum;
#pragma omp for schedule(static)
    for (int64_t g = 0; g < a.N; ++g) {
      std::fill(acc, acc + KGP, 0.0f);
      for (int64_t j = a.gauss_off[g]; j < a.gauss_off[g + 1]; ++j) {
        const float* Gr = G2 + j * KGP;
#pragma omp simd
        for (int i = 0; i < KGP; ++i) acc[i] += Gr[i];
      }
      a.g_means[2 * g] = acc[0];
      a.g_means[2 * g + 1] = acc[1];
      a.g_conics[3 * g] = acc[2];
      a.g_conics[3 * g + 1] = acc[3];
      a.g_conics[3 * g + 2] = acc[4];
      a.g_opacities[g] = acc[5];
      a.g_altitude[g] = listed ? acc[6] : 0.0f;
      for (int ch = 0; ch < C; ++ch) a.g_features[g * C + ch] = acc[F0 + ch];
    }
  }
  Counters total;
  for (const Counters& c : cns) total.add(c);
  return total;
}

}  // namespace hlc_raster_cpu
