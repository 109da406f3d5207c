// CPU rasterizer, binning: every Gaussian's record, support box and altitude key; the Gaussians
// that touch a pixel sorted front to back (decreasing altitude, stable) by an LSD radix sort;
// records and features gathered into rank order; each 16 x 16 tile's list of ranks, in rank
// order (a parallel stable counting sort). The glue (raster_cpu_ops.cpp) runs the four steps.
#include <omp.h>

#include <cmath>
#include <cstring>

#include "raster_cpu.h"

namespace hlc_raster_cpu {
namespace {

// Stable LSD radix sort of (key, value) by ascending key, 11-bit digits (3 passes at most, the
// 2048-bucket histograms stay in L1), digits equal over all keys skipped. Serial on purpose: it
// costs ~1 ms for 150k keys, less than the fork/join of a parallel version on a loaded machine.
void radix_sort(std::vector<uint32_t>& key, std::vector<int32_t>& val) {
  const int64_t n = static_cast<int64_t>(key.size());
  if (n < 2) return;
  constexpr int BITS = 11, NB = 1 << BITS;
  uint32_t any_or = 0, all_and = ~0u;
  for (int64_t i = 0; i < n; ++i) {
    any_or |= key[i];
    all_and &= key[i];
  }
  const uint32_t varying = any_or ^ all_and;
  std::vector<uint32_t> key2(n);
  std::vector<int32_t> val2(n);
  std::vector<int64_t> pos(NB);
  for (int shift = 0; shift < 32; shift += BITS) {
    if (((varying >> shift) & (NB - 1)) == 0) continue;
    std::fill(pos.begin(), pos.end(), 0);
    for (int64_t i = 0; i < n; ++i) ++pos[(key[i] >> shift) & (NB - 1)];
    int64_t run = 0;
    for (int d = 0; d < NB; ++d) {
      const int64_t v = pos[d];
      pos[d] = run;
      run += v;
    }
    for (int64_t i = 0; i < n; ++i) {
      const int64_t j = pos[(key[i] >> shift) & (NB - 1)]++;
      key2[j] = key[i];
      val2[j] = val[i];
    }
    key.swap(key2);
    val.swap(val2);
  }
}

}  // namespace

int gaussian_records(const GaussianInputs& in, int W, int H, int nth, Ranking& rk) {
  const int64_t N = in.N;
  const int C = in.C;
  const float* m = in.means;
  const float* cn = in.conics;
  const float* op = in.opacities;
  const float* f = in.features;
  const float* al = in.altitude;

  // 1. Per Gaussian, in id order (streaming reads): input check, support box, sort key, and
  //    the packed record that the rank-order pass below gathers in one access.
  rk.rec_by_id.reset(new Rec[N > 0 ? N : 1]);
  rk.valid.assign(N, 0);
  rk.key_all.assign(N, 0);
  Rec* rec_by_id = rk.rec_by_id.get();
  uint8_t* valid = rk.valid.data();
  uint32_t* key_all = rk.key_all.data();
  int bad = 0;
#pragma omp parallel for num_threads(nth) schedule(static) reduction(| : bad)
  for (int64_t g = 0; g < N; ++g) {
    const float mx = m[2 * g], my = m[2 * g + 1];
    const float a = cn[3 * g], b = cn[3 * g + 1], c = cn[3 * g + 2], o = op[g];
    int flag = 0;
    if (!std::isfinite(mx) || !std::isfinite(my)) flag |= 1;
    if (!std::isfinite(a) || !std::isfinite(b) || !std::isfinite(c)) flag |= 2;
    if (!std::isfinite(o)) flag |= 4;
    for (int ch = 0; ch < C; ++ch)
      if (!std::isfinite(f[g * C + ch])) flag |= 8;
    if (!std::isfinite(al[g])) flag |= 16;
    bad |= flag;
    double rx, ry;
    int x0 = 0, x1 = -1, y0 = 0, y1 = -1;
    if (!flag && gm::support_extent(a, b, c, o, &rx, &ry)) {
      gm::pixel_range(mx, rx, W, &x0, &x1);
      gm::pixel_range(my, ry, H, &y0, &y1);
    }
    valid[g] = x0 <= x1 && y0 <= y1;
    rec_by_id[g] = Rec{mx, my, a, b, c, o, x0, x1, y0, y1};
    key_all[g] = gm::altitude_key(al[g]);
  }
  return bad;
}

int64_t sort_front_to_back(Ranking& rk) {
  // 2. Compact the Gaussians that can touch a pixel, sort them front to back (stable: ties keep
  //    the id order, as torch.argsort(stable=True) in the torch backend).
  const int64_t N = static_cast<int64_t>(rk.valid.size());
  std::vector<int32_t>& order = rk.order;
  std::vector<uint32_t>& key = rk.key;
  order.clear();
  key.clear();
  order.reserve(N);
  key.reserve(N);
  for (int64_t g = 0; g < N; ++g)
    if (rk.valid[g]) {
      order.push_back(static_cast<int32_t>(g));
      key.push_back(rk.key_all[g]);
    }
  radix_sort(key, order);
  rk.M = static_cast<int64_t>(order.size());
  return rk.M;
}

int64_t gather_ranked(const GaussianInputs& in, int W, int H, int nth, Ranking& rk, Rec* recs,
                      int32_t* ord, float* fs, int32_t* off) {
  // 3. Gather records and features into rank order (prefetched: random reads) while counting
  //    (tile, rank) pairs per chunk of ranks; a prefix over (tile, chunk) gives each chunk its
  //    slots, so the scatter below keeps every tile list in rank order (a parallel stable
  //    counting sort).
  const int C = in.C;
  const float* f = in.features;
  const int64_t M = rk.M;
  const int tw = (W + TILE - 1) / TILE, th = (H + TILE - 1) / TILE, nt = tw * th;
  const int chunks = static_cast<int>(std::min<int64_t>(nth, std::max<int64_t>(1, M / 2048)));
  rk.chunks = chunks;
  rk.hist.assign(static_cast<size_t>(chunks) * nt, 0);
  std::vector<int64_t>& hist = rk.hist;
  const std::vector<int32_t>& order = rk.order;
  const Rec* rec_by_id = rk.rec_by_id.get();
  constexpr int64_t kAhead = 16;
#pragma omp parallel for num_threads(chunks) schedule(static, 1)
  for (int c = 0; c < chunks; ++c) {
    int64_t* h = hist.data() + static_cast<int64_t>(nt) * c;
    const int64_t r1 = chunk_begin(M, chunks, c + 1);
    for (int64_t r = chunk_begin(M, chunks, c); r < r1; ++r) {
      if (r + kAhead < r1) {
        const int64_t ga = order[r + kAhead];
        __builtin_prefetch(&rec_by_id[ga]);
        __builtin_prefetch(f + ga * C);
      }
      const int64_t g = order[r];
      const Rec& R = rec_by_id[g];
      for (int ty = R.y0 / TILE; ty <= R.y1 / TILE; ++ty)
        for (int tx = R.x0 / TILE; tx <= R.x1 / TILE; ++tx) ++h[ty * tw + tx];
      recs[r] = R;
      ord[r] = static_cast<int32_t>(g);
      std::memcpy(fs + r * C, f + g * C, sizeof(float) * C);
    }
  }
  int64_t run = 0;
  for (int t = 0; t < nt; ++t) {
    off[t] = static_cast<int32_t>(run);
    for (int c = 0; c < chunks; ++c) {
      const int64_t v = hist[static_cast<int64_t>(nt) * c + t];
      hist[static_cast<int64_t>(nt) * c + t] = run;
      run += v;
    }
  }
  return run;
}

void scatter_tile_lists(Ranking& rk, int W, int H, const Rec* recs, int32_t* ids) {
  const int64_t M = rk.M;
  const int chunks = rk.chunks;
  const int tw = (W + TILE - 1) / TILE, th = (H + TILE - 1) / TILE, nt = tw * th;
  std::vector<int64_t>& hist = rk.hist;
#pragma omp parallel for num_threads(chunks) schedule(static, 1)
  for (int c = 0; c < chunks; ++c) {
    int64_t* h = hist.data() + static_cast<int64_t>(nt) * c;
    for (int64_t r = chunk_begin(M, chunks, c); r < chunk_begin(M, chunks, c + 1); ++r) {
      const Rec& R = recs[r];
      for (int ty = R.y0 / TILE; ty <= R.y1 / TILE; ++ty)
        for (int tx = R.x0 / TILE; tx <= R.x1 / TILE; ++tx)
          ids[h[ty * tw + tx]++] = static_cast<int32_t>(r);
    }
  }
}

}  // namespace hlc_raster_cpu
