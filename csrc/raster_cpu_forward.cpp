// CPU rasterizer, forward: each 16 x 16 tile composited front to back over its list of ranks,
// with a per-pixel stop at the transmittance floor, and (K > 0) each pixel's first K
// contributors: their ids and the listed alpha, omega = alpha T and altitude, tile-major.
//
// Per tile-list entry (a "piece": its Gaussian's pixels in the tile), only the rows where its
// exact span from the conic (gm::row_lo, row_hi) holds a pixel still compositing are evaluated, each
// as one 16-lane vector (`#pragma omp simd`, one AVX-512 register; the per-pixel state lives in
// the tile's rows, read and written as whole aligned vectors, which the store-to-load forwarding
// between consecutive pieces handles). Every per-pair value is gauss_math.h's (the CUDA
// backend's too), computed by the same expressions in the same order per pixel as the kernels
// before: the outputs are bit-identical to theirs. The pairs taken are recorded for the backward
// (Replay), which then replays only them.
#include <omp.h>

#include <cstring>

#include "raster_cpu.h"
#include "raster_cpu_lanes.h"

namespace hlc_raster_cpu {
namespace {

using lanes::L;
constexpr int kAhead = 8;  // tile-list entries fetched ahead

// Per-thread state of the tile being composited.
struct TileState {
  alignas(64) float T[TP];      // transmittance
  alignas(64) int32_t cnt[TP];  // pairs taken per pixel (K > 0)
  alignas(64) int32_t live[TILE];  // per row, the pixels still compositing (bit lx)
  Aligned<float> acc;           // [C, TP] feature sums, channel-major rows
  Aligned<int32_t> cbuf;        // [K + 1, TP] listed ids (row K: slots past K)
  Aligned<float> abuf;          // [K + 1, TP] listed alphas
};

// The candidate pixels of record R in the tile, per row of its clipped box: the row's exact span
// (gm::row_lo, row_hi, widened by 0.01 px and the rounding of the mean) less the pixels that have
// stopped (bit lx of cand[ly]; 0 for rows outside the box).
void piece_candidates(const Rec& R, int X0, int Y0, const Span& s, const int32_t* live,
                      int32_t* cand) {
  // (fields copied out: g++ does not vectorise the loop reading them through the reference)
  const float base = R.mx - (static_cast<float>(X0) + 0.5f);  // lx = dx + base
  const float my = R.my, sq = R.sq, det = R.det, b = R.b, inv_a = R.inv_a;
  const int sxa = s.xa, sxb = s.xb, sya = s.ya, syb = s.yb;
#pragma omp simd
  for (int ly = 0; ly < TILE; ++ly) {
    const float dy = (static_cast<float>(Y0 + ly) + 0.5f) - my;  // the per-pair test's dy
    const float D = gm::row_disc(sq, det, dy);
    const float lo = gm::row_lo(D, b, inv_a, dy), hi = gm::row_hi(D, b, inv_a, dy);
    const float slack = 0.01f + 1e-6f * (std::fabs(base) + std::fabs(lo) + std::fabs(hi));
    const float fa = std::ceil(gm::fmin_(gm::fmax_(base + lo - slack, -1.0f), 16.0f));
    const float fb = std::floor(gm::fmin_(gm::fmax_(base + hi + slack, -1.0f), 16.0f));
    const int ia = static_cast<int>(fa), ib = static_cast<int>(fb);
    const int xa = ia > sxa ? ia : sxa;
    const int xb = lo <= hi ? (ib < sxb ? ib : sxb) : -1;
    const int in = (ly >= sya ? 1 : 0) & (ly <= syb ? 1 : 0) & (xa <= xb ? 1 : 0);
    const int ua = in ? xa : 0, ub = in ? xb : 0;
    cand[ly] = in ? ((2 << ub) - (1 << ua)) & live[ly] : 0;
  }
}

// Forward of one tile; appends its kept pairs' row masks (and slots) to this thread's buffers.
template <bool CONTRIB>
void forward_tile(int t, int tw, const ForwardArgs& a, TileState& st, ForwardPairs::Chunk& out,
                  Counters& cn) {
  const int W = a.W, H = a.H, C = a.C, K = a.K;
  const int X0 = (t % tw) * TILE, Y0 = (t / tw) * TILE;
  const int nx = std::min(TILE, W - X0), ny = std::min(TILE, H - Y0);
  float* acc = st.acc.data();
  std::fill(st.T, st.T + TP, 1.0f);
  std::fill(acc, acc + static_cast<size_t>(C) * TP, 0.0f);
  if (CONTRIB) std::fill(st.cnt, st.cnt + TP, 0);
  for (int ly = 0; ly < TILE; ++ly) st.live[ly] = ly < ny ? (1 << nx) - 1 : 0;
  int live_px = nx * ny;
  const int k0 = a.off[t], k1 = a.off[t + 1];
  std::fill(a.kept + k0, a.kept + k1, static_cast<int16_t>(0));
  std::fill(a.rows + k0, a.rows + k1, static_cast<int16_t>(0));
  alignas(64) float xc[L];
  for (int lx = 0; lx < L; ++lx) xc[lx] = static_cast<float>(X0 + lx) + 0.5f;
  for (int k = k0; k < k1 && live_px > 0; ++k) {
    const int r = a.ids[k];
    if (k + kAhead < k1) {  // tile lists jump through the rank order: fetch ahead
      __builtin_prefetch(a.recs + a.ids[k + kAhead]);
      __builtin_prefetch(a.feats + static_cast<int64_t>(a.ids[k + kAhead]) * C);
    }
    const Rec R = a.recs[r];
    const Span s = clip(R, X0, Y0, nx, ny);
    alignas(64) int32_t cand[TILE];
    piece_candidates(R, X0, Y0, s, st.live, cand);
    cn.fwd_pieces += 1;
    const float* f = a.feats + static_cast<int64_t>(r) * C;
    const int32_t id = CONTRIB ? a.order[r] : 0;
    uint16_t kept_row[TILE] = {};
    int nkept = 0, first = TILE, last = -1;
    int16_t* slots = CONTRIB ? out.slots.room(TP + L) : nullptr;
    for (int ly = s.ya; ly <= s.yb; ++ly) {
      const uint32_t cm = static_cast<uint32_t>(cand[ly]);
      if (!cm) continue;
      cn.fwd_rows += 1;
      cn.fwd_lanes += L;
      cn.fwd_candidates += lanes::popcount(cm);
      const float dy = (static_cast<float>(Y0 + ly) + 0.5f) - R.my;
      float* Tr = st.T + ly * TILE;
      alignas(64) float wv[L];
      alignas(64) int32_t tk[L], sp[L];
      // every value as the kernels before computed it (same expressions, same order per pixel)
#pragma omp simd
      for (int l = 0; l < L; ++l) {
        const float dx = xc[l] - R.mx;
        const float pw = gm::power(R.a, R.b, R.c, dx, dy);
        const float alpha = gm::alpha_clamp(gm::alpha_raw(R.o, gm::fast_exp(-pw)));
        // int masks, not bools: g++ vectorises int & int but not some bool combinations
        const int in = static_cast<int>(cm >> l & 1u) & (gm::contributes(pw, alpha) ? 1 : 0);
        const float T0 = Tr[l];
        const float tT = T0 * (1.0f - alpha);
        const int take = in & (tT < gm::T_EPS ? 0 : 1);
        sp[l] = in & (tT < gm::T_EPS ? 1 : 0);
        tk[l] = take;
        wv[l] = take ? alpha * T0 : 0.0f;
        Tr[l] = take ? tT : T0;
        if (CONTRIB) tk[l] = take ? __builtin_bit_cast(int32_t, alpha) : 0;  // alpha > 0
      }
      const uint32_t kb = lanes::lane_bits(tk), sb = lanes::lane_bits(sp);
      if (sb) {  // pixels that reached the floor leave every later piece's candidates
        st.live[ly] &= ~static_cast<int32_t>(sb);
        live_px -= lanes::popcount(sb);
      }
      if (!kb) continue;
      for (int ch = 0; ch < C; ++ch) {
        const float fc = f[ch];
        float* A = acc + ch * TP + ly * TILE;
#pragma omp simd
        for (int l = 0; l < L; ++l) A[l] += wv[l] * fc;
      }
      kept_row[ly] = static_cast<uint16_t>(kb);
      first = std::min(first, ly);
      last = ly;
      if (CONTRIB) {
        // Branch-free masked scatter into entry-major [K + 1, TP] tile buffers of ids and
        // alphas (slots past K land in the dump row K); the slots go to the replay. Taken lanes
        // hold their alpha's bits in tk.
        int32_t* cr = st.cnt + ly * TILE;
        lanes::compress_i16(kb, cr, slots + nkept);
        int32_t* cb = st.cbuf.data() + ly * TILE;
        float* ab = st.abuf.data() + ly * TILE;
#pragma omp simd
        for (int l = 0; l < L; ++l) {
          if (tk[l]) {
            const int e = std::min(cr[l], K);
            cb[e * TP + l] = id;
            ab[e * TP + l] = __builtin_bit_cast(float, tk[l]);
            cr[l] += 1;
          }
        }
      }
      nkept += lanes::popcount(kb);
    }
    if (nkept == 0) continue;
    a.kept[k] = static_cast<int16_t>(nkept);
    a.rows[k] = static_cast<int16_t>(first | (last - first + 1) << 8);
    cn.fwd_kept += nkept;
    uint16_t* masks = out.masks.room(TILE);
    for (int ly = first; ly <= last; ++ly) masks[ly - first] = kept_row[ly];
    out.masks.n += last - first + 1;
    if (CONTRIB) out.slots.n += nkept;
  }
  // per-pixel outputs
  for (int ly = 0; ly < ny; ++ly)
    for (int lx = 0; lx < nx; ++lx) {
      const int p = ly * TILE + lx;
      const int64_t q = static_cast<int64_t>(Y0 + ly) * W + X0 + lx;
      for (int ch = 0; ch < C; ++ch) a.out[q * C + ch] = acc[ch * TP + p] + st.T[p] * a.bg[ch];
      a.opacity[q] = 1.0f - st.T[p];
      a.T_final[q] = st.T[p];
      if (CONTRIB) {
        const int nl = std::min(st.cnt[p], K);
        a.ncontrib[q] = nl;
        if (a.contrib) {
          int64_t* dst = a.contrib + q * K;
          for (int j = 0; j < K; ++j)
            dst[j] = j < nl ? static_cast<int64_t>(st.cbuf.data()[static_cast<size_t>(j) * TP + p]) : -1;
        }
      }
    }
  if (CONTRIB) {  // listed alpha, omega = alpha T and altitude h of this tile: its [K, TP] block
                  // of the tile-major [tiles, K, TP] outputs (0 past a lane's count and outside
                  // the image), and the lanes' list lengths
    const int64_t base = static_cast<int64_t>(t) * K * TP;
    float *pa = a.l_alpha + base, *pw = a.l_omega + base, *ph = a.l_h + base;
    int kt = 0;  // entries listed in some pixel of the tile
    for (int p = 0; p < TP; ++p) {
      const int nl = std::min(st.cnt[p], K);
      a.l_count[static_cast<int64_t>(t) * TP + p] = nl;
      kt = std::max(kt, nl);
    }
    // Transmittances are not kept: recomputed from the listed alphas, the same products in the
    // same order as the compositing (bit-identical).
    alignas(64) float Tl[TP];
    std::fill(Tl, Tl + TP, 1.0f);
    for (int j = 0; j < kt; ++j) {
      const int32_t* cb = st.cbuf.data() + static_cast<size_t>(j) * TP;
      const float* as = st.abuf.data() + static_cast<size_t>(j) * TP;
      float *a_j = pa + j * TP, *w_j = pw + j * TP, *h_j = ph + j * TP;
#pragma omp simd
      for (int p = 0; p < TP; ++p) {
        const int listed = j < st.cnt[p] ? 1 : 0;
        const float al = listed ? as[p] : 0.0f;
        a_j[p] = al;
        w_j[p] = al * Tl[p];
        h_j[p] = listed ? a.altitude[listed ? cb[p] : 0] : 0.0f;
        Tl[p] = Tl[p] * (1.0f - al);
      }
    }
    std::fill(pa + kt * TP, pa + K * TP, 0.0f);
    std::fill(pw + kt * TP, pw + K * TP, 0.0f);
    std::fill(ph + kt * TP, ph + K * TP, 0.0f);
  }
}

}  // namespace

ForwardPairs& forward_scratch() {
  thread_local ForwardPairs pairs;
  return pairs;
}

Aligned<float>& backward_scratch() {
  thread_local Aligned<float> records;
  return records;
}

void forward_tiles(const ForwardArgs& a, ForwardPairs& pairs) {
  const int W = a.W, H = a.H, C = a.C, K = a.K;
  const int tw = (W + TILE - 1) / TILE, th = (H + TILE - 1) / TILE, nt = tw * th;
  pairs.threads.resize(std::max<size_t>(pairs.threads.size(), a.nth));  // (buffers kept)
  for (ForwardPairs::Chunk& c : pairs.threads) c.masks.n = c.slots.n = 0;
  pairs.tile_thread.assign(nt, 0);
  for (auto* v : {&pairs.mask_at, &pairs.mask_n, &pairs.pair_at, &pairs.pair_n}) v->assign(nt, 0);
  std::vector<Counters> cns(a.nth);
#pragma omp parallel num_threads(a.nth)
  {
    DenormalsOff ftz;
    const int tid = omp_get_thread_num();
    std::unique_ptr<TileState> st(new TileState);
    st->acc.reserve(static_cast<size_t>(C) * TP);
    if (K > 0) {
      st->cbuf.reserve(static_cast<size_t>(K + 1) * TP);
      st->abuf.reserve(static_cast<size_t>(K + 1) * TP);
    }
    ForwardPairs::Chunk& out = pairs.threads[tid];
#pragma omp for schedule(dynamic, 1)
    for (int t = 0; t < nt; ++t) {
      const int64_t m0 = static_cast<int64_t>(out.masks.n), p0 = static_cast<int64_t>(out.slots.n);
      if (K > 0)
        forward_tile<true>(t, tw, a, *st, out, cns[tid]);
      else
        forward_tile<false>(t, tw, a, *st, out, cns[tid]);
      pairs.tile_thread[t] = tid;
      pairs.mask_at[t] = m0;
      pairs.mask_n[t] = static_cast<int64_t>(out.masks.n) - m0;
      pairs.pair_at[t] = p0;
      pairs.pair_n[t] = static_cast<int64_t>(out.slots.n) - p0;
    }
  }
  pairs.counters = Counters{};
  for (const Counters& c : cns) pairs.counters.add(c);
}

std::pair<int64_t, int64_t> replay_offsets(const ForwardPairs& pairs, Replay& rp) {
  const int64_t nt = static_cast<int64_t>(pairs.tile_thread.size());
  int64_t nm = 0, np = 0;
  for (int64_t t = 0; t < nt; ++t) {
    rp.mask_off[t] = nm;
    rp.pair_off[t] = np;
    nm += pairs.mask_n[t];
    np += pairs.pair_n[t];
  }
  rp.mask_off[nt] = nm;
  rp.pair_off[nt] = np;
  return {nm, np};
}

void replay_copy(const ForwardPairs& pairs, const Replay& rp, int nth) {
  const int64_t nt = static_cast<int64_t>(pairs.tile_thread.size());
#pragma omp parallel for num_threads(nth) schedule(static)
  for (int64_t t = 0; t < nt; ++t) {
    const ForwardPairs::Chunk& ch = pairs.threads[pairs.tile_thread[t]];
    if (const int64_t n = pairs.mask_n[t])
      std::memcpy(rp.masks + rp.mask_off[t], ch.masks.v.data() + pairs.mask_at[t],
                  n * sizeof(uint16_t));
    if (const int64_t n = pairs.pair_n[t]; n && rp.slots)
      std::memcpy(rp.slots + rp.pair_off[t], ch.slots.v.data() + pairs.pair_at[t],
                  n * sizeof(int16_t));
  }
}

}  // namespace hlc_raster_cpu
