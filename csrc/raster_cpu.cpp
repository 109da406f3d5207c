// CPU (OpenMP) backend of the differentiable Gaussian rasterizer (eogs-spec.md section 3.2,
// 3DGS tile rasterizer): parallel binning into 16 x 16 tiles (front to back by decreasing
// altitude), forward front to back with early termination, per-pixel contributor lists, and the
// 3DGS backward back to front. The inner loops run over one tile row (16 pixels) with
// `#pragma omp simd` so that g++ vectorises them (one AVX-512 register per row); all per-pair math
// comes from gauss_math.h, which the CUDA backend shares.
//
// Ops (namespace hlc_raster, loaded with torch.ops.load_library by methods/native/build.py):
//   forward(means2d, conics, opacities, features, altitude, background, width, height, K,
//           contributor_ids)
//   backward(<saved forward state>, grad_features, grad_opacity, background, ntaken,
//            grad_listed_omega, grad_listed_h, N)
//   contrib_weights_forward / contrib_weights_backward: per-contributor alpha, T, omega, h
//     (HLC-GS section 3.2) from the contributor lists, and their gradients
// Inputs are float32, contiguous, on the CPU; the Python glue checks shapes for the user.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>
#include <omp.h>
#if defined(__SSE__)
#include <xmmintrin.h>
#endif

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstring>
#include <memory>
#include <vector>

#include "gauss_math.h"

namespace {

using gm::TILE;
constexpr int TP = TILE * TILE;  // pixels per tile

// One Gaussian in front-to-back rank order: 2-D mean, conic, opacity and its inclusive pixel box.
struct Rec {
  float mx, my, a, b, c, o;
  int32_t x0, x1, y0, y1;
};
static_assert(sizeof(Rec) == 10 * sizeof(int32_t), "Rec must pack into 10 int32");

int threads() { return std::max(1, at::get_num_threads()); }

alignas(64) const float kZeroRow[16] = {};

// Wall-clock milliseconds of the last call's phases: binning, forward tiles, backward (for
// benchmarks; not synchronised across concurrent calls).
double g_phase_ms[3] = {0.0, 0.0, 0.0};
double now_ms() {
  return std::chrono::duration<double, std::milli>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

// Flush denormals to zero inside the kernels (restored on scope exit). The lanes of a tile row
// outside a Gaussian's support compute exp(-power) ~ 1e-38 and products of it, whose denormal
// results would otherwise cost a microcode assist each; no kept value is anywhere near 1e-38.
struct DenormalsOff {
#if defined(__SSE__)
  unsigned int saved = _mm_getcsr();
  DenormalsOff() { _mm_setcsr(saved | 0x8040u); }  // FTZ | DAZ
  ~DenormalsOff() { _mm_setcsr(saved); }
#endif
};

int64_t chunk_begin(int64_t n, int chunks, int c) { return n * c / chunks; }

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

struct Binning {
  at::Tensor recs;     // [M, 10] int32 holding Rec, by rank (front to back)
  at::Tensor order;    // [M] int32, rank -> Gaussian id
  at::Tensor feats;    // [M, C] float32, features by rank
  at::Tensor offsets;  // [num_tiles + 1] int32
  at::Tensor ids;      // [P] int32 ranks; tile t's list is ids[offsets[t] : offsets[t + 1]]
};

const char* kInputNames[] = {"means2d", "conics", "opacities", "features", "altitude"};

Binning bin(const at::Tensor& means, const at::Tensor& conics, const at::Tensor& opac,
            const at::Tensor& feats, const at::Tensor& alt, int W, int H, int nth) {
  const int64_t N = means.size(0);
  const int C = static_cast<int>(feats.size(1));
  const int tw = (W + TILE - 1) / TILE, th = (H + TILE - 1) / TILE, nt = tw * th;
  const float* m = means.data_ptr<float>();
  const float* cn = conics.data_ptr<float>();
  const float* op = opac.data_ptr<float>();
  const float* f = feats.data_ptr<float>();
  const float* al = alt.data_ptr<float>();

  // 1. Per Gaussian, in id order (streaming reads): input check, support box, sort key, and
  //    the packed record that the rank-order pass below gathers in one access.
  std::unique_ptr<Rec[]> rec_by_id(new Rec[N > 0 ? N : 1]);
  std::vector<uint8_t> valid(N);
  std::vector<uint32_t> key_all(N);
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
  for (int i = 0; i < 5; ++i)
    TORCH_CHECK(!(bad & (1 << i)), "rasterize: ", kInputNames[i], " has non-finite values");

  // 2. Compact the Gaussians that can touch a pixel, sort them front to back (stable: ties keep
  //    the id order, as torch.argsort(stable=True) in the torch backend).
  std::vector<int32_t> order;
  std::vector<uint32_t> key;
  order.reserve(N);
  key.reserve(N);
  for (int64_t g = 0; g < N; ++g)
    if (valid[g]) {
      order.push_back(static_cast<int32_t>(g));
      key.push_back(key_all[g]);
    }
  radix_sort(key, order);
  const int64_t M = static_cast<int64_t>(order.size());

  // 3. Gather records and features into rank order (prefetched: random reads) while counting
  //    (tile, rank) pairs per chunk of ranks; a prefix over (tile, chunk) gives each chunk its
  //    slots, so the scatter below keeps every tile list in rank order (a parallel stable
  //    counting sort).
  const int chunks = static_cast<int>(std::min<int64_t>(nth, std::max<int64_t>(1, M / 2048)));
  std::vector<int64_t> hist(static_cast<size_t>(chunks) * nt, 0);
  Binning out;
  out.recs = at::empty({M, 10}, at::kInt);
  out.order = at::empty({M}, at::kInt);
  out.feats = at::empty({M, C}, at::kFloat);
  Rec* recs = reinterpret_cast<Rec*>(out.recs.data_ptr<int32_t>());
  int32_t* ord = out.order.data_ptr<int32_t>();
  float* fs = out.feats.data_ptr<float>();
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
  out.offsets = at::empty({nt + 1}, at::kInt);
  int32_t* off = out.offsets.data_ptr<int32_t>();
  int64_t run = 0;
  for (int t = 0; t < nt; ++t) {
    off[t] = static_cast<int32_t>(run);
    for (int c = 0; c < chunks; ++c) {
      const int64_t v = hist[static_cast<int64_t>(nt) * c + t];
      hist[static_cast<int64_t>(nt) * c + t] = run;
      run += v;
    }
  }
  TORCH_CHECK(run < INT32_MAX, "rasterize: more than 2^31 (Gaussian, tile) pairs");
  off[nt] = static_cast<int32_t>(run);
  out.ids = at::empty({run}, at::kInt);
  int32_t* ids = out.ids.data_ptr<int32_t>();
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
  return out;
}

// Clip a Gaussian's pixel box to tile (X0, Y0) of nx x ny valid pixels, in tile-local indices.
struct Span {
  int xa, xb, ya, yb;
};
inline Span clip(const Rec& R, int X0, int Y0, int nx, int ny) {
  return {std::max(R.x0 - X0, 0), std::min(R.x1 - X0, nx - 1), std::max(R.y0 - Y0, 0),
          std::min(R.y1 - Y0, ny - 1)};
}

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
  const int npx = nx * ny;
  // per-lane counters: no horizontal reduction inside the row loop
  alignas(64) int32_t lane_done[TILE] = {}, lane_taken[TILE] = {};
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
      const float dy = (static_cast<float>(Y0 + ly) + 0.5f) - R.my;
      float* Tr = T + ly * TILE;
      int32_t* dn = done + ly * TILE;
      int32_t* ls = last + ly * TILE;
      alignas(64) float wv[TILE], av[TILE];
      // CONTRIB: each lane's list slot and whether this pair enters the list (K counts per pixel)
      alignas(64) int32_t slot[TILE], lst[TILE];
      int32_t* cr = CONTRIB ? cnt + ly * TILE : nullptr;
      int listing = 0;
#pragma omp simd reduction(| : listing)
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
        lane_done[lx] += stop;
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
    int ndone = 0;
    for (int lx = 0; lx < TILE; ++lx) ndone += lane_done[lx];
    if (ndone == npx) break;  // every pixel of the tile has terminated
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

void check_input(const at::Tensor& x, const char* name, int64_t dim) {
  TORCH_CHECK(x.device().is_cpu(), "rasterize(cpu): ", name, " must be on the CPU");
  TORCH_CHECK(x.scalar_type() == at::kFloat, "rasterize(cpu): ", name, " must be float32");
  TORCH_CHECK(x.is_contiguous(), "rasterize(cpu): ", name, " must be contiguous");
  TORCH_CHECK(x.dim() == dim, "rasterize(cpu): ", name, " must have ", dim, " dimensions");
}

// Returns [features [H,W,C], opacity [H,W], T_final [H,W], last [H,W] int32, contributors
// [H,W,K] int64 (empty when K = 0 or without contributor_ids), num_contributors [H,W] int32
// (empty when K = 0), the listed contributors' alpha, omega and altitude [tiles,K,TP] (tile-major:
// tiles row-major over the image, each tile's K entry rows of TP lanes, row-major in the tile;
// 0 past a lane's count and outside the image) with the lanes' list lengths [tiles,TP] int64,
// the pairs taken per pixel [H,W] int32 (for the backward) (all four empty when K = 0),
// stats [2] int64 (pairs taken, (Gaussian, tile) pairs), then the binning the backward takes
// back: recs, order, sorted features, offsets, ids].
std::vector<at::Tensor> forward(const at::Tensor& means, const at::Tensor& conics,
                                const at::Tensor& opac, const at::Tensor& feats,
                                const at::Tensor& alt, const at::Tensor& bg, int64_t width,
                                int64_t height, int64_t num_contrib, bool contributor_ids) {
  check_input(means, "means2d", 2);
  check_input(conics, "conics", 2);
  check_input(opac, "opacities", 1);
  check_input(feats, "features", 2);
  check_input(alt, "altitude", 1);
  check_input(bg, "background", 1);
  const int W = static_cast<int>(width), H = static_cast<int>(height);
  const int C = static_cast<int>(feats.size(1)), K = static_cast<int>(num_contrib);
  TORCH_CHECK(W > 0 && H > 0 && K >= 0, "rasterize(cpu): bad width/height/num_contributors");
  TORCH_CHECK(bg.size(0) == C, "rasterize(cpu): background must have C entries");
  const int nth = threads();
  double t0 = now_ms();
  Binning bn = bin(means, conics, opac, feats, alt, W, H, nth);
  g_phase_ms[0] = now_ms() - t0;
  t0 = now_ms();
  const int tw = (W + TILE - 1) / TILE, th = (H + TILE - 1) / TILE, nt = tw * th;

  auto out = at::empty({H, W, C}, at::kFloat);
  auto opacity = at::empty({H, W}, at::kFloat);
  auto Tf = at::empty({H, W}, at::kFloat);
  auto last = at::empty({H, W}, at::kInt);
  const bool with_ids = K > 0 && contributor_ids;
  auto contrib = with_ids ? at::empty({H, W, K}, at::kLong) : at::empty({0}, at::kLong);
  auto ncontrib = K > 0 ? at::empty({H, W}, at::kInt) : at::empty({0}, at::kInt);
  const auto listed_shape = K > 0 ? std::vector<int64_t>{nt, K, TP} : std::vector<int64_t>{0};
  auto calpha = at::empty(listed_shape, at::kFloat);
  auto comega = at::empty(listed_shape, at::kFloat);
  auto ch = at::empty(listed_shape, at::kFloat);
  auto lcount = K > 0 ? at::empty({nt, TP}, at::kLong) : at::empty({0}, at::kLong);
  auto ntaken = K > 0 ? at::empty({H, W}, at::kInt) : at::empty({0}, at::kInt);
  const Rec* recs = reinterpret_cast<const Rec*>(bn.recs.data_ptr<int32_t>());
  const float* fs = bn.feats.data_ptr<float>();
  const int32_t* order = bn.order.data_ptr<int32_t>();
  const int32_t* off = bn.offsets.data_ptr<int32_t>();
  const int32_t* ids = bn.ids.data_ptr<int32_t>();
  const float* pbg = bg.data_ptr<float>();
  float* pout = out.data_ptr<float>();
  float* pop = opacity.data_ptr<float>();
  float* pT = Tf.data_ptr<float>();
  int32_t* plast = last.data_ptr<int32_t>();
  int64_t* pc = with_ids ? contrib.data_ptr<int64_t>() : nullptr;
  int32_t* pnc = K > 0 ? ncontrib.data_ptr<int32_t>() : nullptr;
  float* pca = K > 0 ? calpha.data_ptr<float>() : nullptr;
  float* pcw = K > 0 ? comega.data_ptr<float>() : nullptr;
  float* pch = K > 0 ? ch.data_ptr<float>() : nullptr;
  int64_t* plc = K > 0 ? lcount.data_ptr<int64_t>() : nullptr;
  int32_t* pnt = K > 0 ? ntaken.data_ptr<int32_t>() : nullptr;
  const float* palt = alt.data_ptr<float>();
  int64_t taken = 0;
#pragma omp parallel num_threads(nth) reduction(+ : taken)
  {
    DenormalsOff ftz;
    std::vector<float> acc(static_cast<size_t>(C) * TP);
    std::vector<int32_t> cbuf(static_cast<size_t>(K) * TP);
    std::vector<float> abuf(static_cast<size_t>(K) * TP);
#pragma omp for schedule(dynamic, 1)
    for (int t = 0; t < nt; ++t) {
      taken += K > 0 ? forward_tile<true>(t, tw, W, H, C, K, recs, fs, order, off, ids, pbg, pout,
                                          pop, pT, plast, pc, pnc, pnt, palt, pca, pcw, pch,
                                          plc, acc.data(), cbuf.data(), abuf.data())
                     : forward_tile<false>(t, tw, W, H, C, K, recs, fs, order, off, ids, pbg,
                                           pout, pop, pT, plast, pc, pnc, nullptr, palt, nullptr,
                                           nullptr, nullptr, nullptr, acc.data(), nullptr,
                                           nullptr);
    }
  }
  g_phase_ms[1] = now_ms() - t0;
  auto stats = at::empty({2}, at::kLong);
  stats.data_ptr<int64_t>()[0] = taken;
  stats.data_ptr<int64_t>()[1] = static_cast<int64_t>(bn.ids.size(0));
  return {out, opacity, Tf, last, contrib, ncontrib, calpha, comega, ch, lcount, ntaken, stats,
          bn.recs, bn.order, bn.feats, bn.offsets, bn.ids};
}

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

// Returns [grad_means2d [N,2], grad_conics [N,3], grad_opacities [N], grad_features [N,C],
// grad_altitude [N]]; grad_omega / grad_h [tiles,K,TP] of the listed contributors may be empty
// (none).
std::vector<at::Tensor> backward(const at::Tensor& recs_t, const at::Tensor& order_t,
                                 const at::Tensor& feats_t, const at::Tensor& offsets_t,
                                 const at::Tensor& ids_t, const at::Tensor& Tf_t,
                                 const at::Tensor& last_t, const at::Tensor& gout_t,
                                 const at::Tensor& gop_t, const at::Tensor& bg_t,
                                 const at::Tensor& ntaken_t, const at::Tensor& gw_t,
                                 const at::Tensor& gh_t, int64_t n) {
  check_input(gout_t, "grad_features", 3);
  check_input(gop_t, "grad_opacity", 2);
  const int H = static_cast<int>(Tf_t.size(0)), W = static_cast<int>(Tf_t.size(1));
  const int C = static_cast<int>(feats_t.size(1));
  const bool listed = gw_t.numel() > 0;
  const int F0 = listed ? 7 : 6, KG = F0 + C;  // per-rank record, as in backward_tile
  const int tw = (W + TILE - 1) / TILE, th = (H + TILE - 1) / TILE, nt = tw * th;
  if (listed) {
    check_input(gw_t, "grad_omega", 3);
    check_input(gh_t, "grad_h", 3);
    TORCH_CHECK(gw_t.size(0) == nt && gw_t.size(2) == TP && gh_t.sizes() == gw_t.sizes() &&
                    ntaken_t.numel() == static_cast<int64_t>(H) * W,
                "rasterize(cpu): listed gradients must be [tiles, K, ", TP,
                "] of a render with K > 0");
  }
  const int K = listed ? static_cast<int>(gw_t.size(1)) : 0;
  static const float kZero = 0.0f;
  static const int32_t kNone = 0;
  const float* gw = listed ? gw_t.data_ptr<float>() : &kZero;
  const float* gh = listed ? gh_t.data_ptr<float>() : &kZero;
  const int32_t* ntaken = listed ? ntaken_t.data_ptr<int32_t>() : &kNone;
  const int64_t M = recs_t.size(0);
  const int nth = threads();
  auto gm_ = at::zeros({n, 2}, at::kFloat);
  auto gc_ = at::zeros({n, 3}, at::kFloat);
  auto go_ = at::zeros({n}, at::kFloat);
  auto gf_ = at::zeros({n, C}, at::kFloat);
  auto ga_ = at::zeros({n}, at::kFloat);
  if (M == 0) return {gm_, gc_, go_, gf_, ga_};
  const double t0 = now_ms();
  const Rec* recs = reinterpret_cast<const Rec*>(recs_t.data_ptr<int32_t>());
  const int32_t* order = order_t.data_ptr<int32_t>();
  const float* fs = feats_t.data_ptr<float>();
  const int32_t* off = offsets_t.data_ptr<int32_t>();
  const int32_t* ids = ids_t.data_ptr<int32_t>();
  const float* Tf = Tf_t.data_ptr<float>();
  const int32_t* last = last_t.data_ptr<int32_t>();
  const float* gout = gout_t.data_ptr<float>();
  const float* gop = gop_t.data_ptr<float>();
  const float* bg = bg_t.data_ptr<float>();
  // One gradient record per rank and thread: tiles of one Gaussian run on different threads.
  std::unique_ptr<float[]> buf(new float[static_cast<size_t>(nth) * M * KG]);
  float* pbuf = buf.get();
  float* pgm = gm_.data_ptr<float>();
  float* pgc = gc_.data_ptr<float>();
  float* pgo = go_.data_ptr<float>();
  float* pgf = gf_.data_ptr<float>();
  float* pga = ga_.data_ptr<float>();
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
        backward_tile<true>(t, tw, W, H, C, recs, fs, off, ids, Tf, last, gout, gop, bg, K,
                            ntaken, gw, gh, G, gF.data(), accf.data());
      else
        backward_tile<false>(t, tw, W, H, C, recs, fs, off, ids, Tf, last, gout, gop, bg, 0,
                             ntaken, gw, gh, G, gF.data(), accf.data());
    // (the implicit barrier of the loop above orders every thread's writes before this sum)
#pragma omp for schedule(static)
    for (int64_t r = 0; r < M; ++r) {
      const int64_t g = order[r];
      auto sum = [&](int j) {
        float v = 0.0f;
        for (int u = 0; u < nthr; ++u) v += pbuf[(static_cast<int64_t>(u) * M + r) * KG + j];
        return v;
      };
      pgm[2 * g] = sum(0);
      pgm[2 * g + 1] = sum(1);
      pgc[3 * g] = sum(2);
      pgc[3 * g + 1] = sum(3);
      pgc[3 * g + 2] = sum(4);
      pgo[g] = sum(5);
      pga[g] = listed ? sum(6) : 0.0f;
      for (int ch = 0; ch < C; ++ch) pgf[g * C + ch] = sum(F0 + ch);
    }
  }
  g_phase_ms[2] = now_ms() - t0;
  return {gm_, gc_, go_, gf_, ga_};
}

// ---- contributor weights (HLC-GS section 3.2): alpha, T, omega, h of each listed contributor ----
// The native twin of raster_torch.contributor_weights (float32). Pixels are taken 16 at a time in
// row-major order, one SIMD lane each, and the entries k = 0..K-1 walked front to back, so the
// cumulative product along K runs per lane. Outputs are entry-major [K, H, W] (contiguous rows of
// pixels per entry; the Python glue returns them as [H, W, K] views), which is also the layout of
// the layer statistics' rows. Padding (id < 0) gives zeros and takes no gradient.
constexpr int CW_LANES = 16;
// Per-Gaussian record [mx, my, a, b, c, o, altitude, 0] (32 bytes): one cache line per entry's
// gather instead of four arrays.
constexpr int CW_REC = 8;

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

void check_cw(const at::Tensor& x, const char* name, int64_t dim) {
  TORCH_CHECK(x.device().is_cpu() && x.scalar_type() == at::kFloat && x.is_contiguous() &&
                  x.dim() == dim,
              "contributor_weights(cpu): ", name, " must be a contiguous float32 CPU tensor with ",
              dim, " dimensions");
}

// Returns [alpha, T, omega, h], each [K, H, W] float32, and the packed records [N, 8] that the
// backward takes back.
std::vector<at::Tensor> contrib_weights_forward(const at::Tensor& ids_t, const at::Tensor& means,
                                                const at::Tensor& conics, const at::Tensor& opac,
                                                const at::Tensor& alt) {
  TORCH_CHECK(ids_t.device().is_cpu() && ids_t.is_contiguous() && ids_t.dim() == 3 &&
                  (ids_t.scalar_type() == at::kLong || ids_t.scalar_type() == at::kInt),
              "contributor_weights(cpu): contributors must be a contiguous int64/int32 [H, W, K] "
              "CPU tensor");
  check_cw(means, "means2d", 2);
  check_cw(conics, "conics", 2);
  check_cw(opac, "opacities", 1);
  check_cw(alt, "altitude", 1);
  const int H = static_cast<int>(ids_t.size(0)), W = static_cast<int>(ids_t.size(1));
  const int K = static_cast<int>(ids_t.size(2));
  const int64_t HW = static_cast<int64_t>(H) * W, N = means.size(0);
  auto A = at::empty({K, H, W}, at::kFloat), T = at::empty({K, H, W}, at::kFloat);
  auto Om = at::empty({K, H, W}, at::kFloat), Hh = at::empty({K, H, W}, at::kFloat);
  const float *m = means.data_ptr<float>(), *cn = conics.data_ptr<float>();
  const float *op = opac.data_ptr<float>(), *al = alt.data_ptr<float>();
  auto pk_t = at::empty({N, CW_REC}, at::kFloat);
  float* pk = pk_t.data_ptr<float>();
#pragma omp parallel for num_threads(threads()) schedule(static)
  for (int64_t g = 0; g < N; ++g) {
    const float r[CW_REC] = {m[2 * g], m[2 * g + 1], cn[3 * g], cn[3 * g + 1], cn[3 * g + 2],
                             op[g], al[g], 0.0f};
    std::memcpy(pk + g * CW_REC, r, sizeof r);
  }
  float *pa = A.data_ptr<float>(), *pt = T.data_ptr<float>();
  float *pw = Om.data_ptr<float>(), *ph = Hh.data_ptr<float>();
  const int64_t nb = (HW + CW_LANES - 1) / CW_LANES;
  const bool i64 = ids_t.scalar_type() == at::kLong;
  const int64_t* id64 = i64 ? ids_t.data_ptr<int64_t>() : nullptr;
  const int32_t* id32 = i64 ? nullptr : ids_t.data_ptr<int32_t>();
  int bad = 0;
#pragma omp parallel for num_threads(threads()) schedule(static) reduction(| : bad)
  for (int64_t b = 0; b < nb; ++b) {
    DenormalsOff ftz;
    const int64_t q0 = b * CW_LANES;
    const int n = static_cast<int>(std::min<int64_t>(CW_LANES, HW - q0));
    if (i64)
      cw_forward_block(q0, n, W, HW, K, N, id64, pk, pa, pt, pw, ph, &bad);
    else
      cw_forward_block(q0, n, W, HW, K, N, id32, pk, pa, pt, pw, ph, &bad);
  }
  TORCH_CHECK(!bad, "contributor_weights: contributors holds ids >= N = ", N);
  return {A, T, Om, Hh, pk_t};
}

// Strided view of one upstream gradient [H, W, K] (stride 0 everywhere for an absent one).
struct GradView {
  const float* p;
  int64_t sy, sx, sk;
};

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

// Returns [grad_means2d [N,2], grad_conics [N,3], grad_opacities [N], grad_altitude [N]].
std::vector<at::Tensor> contrib_weights_backward(const at::Tensor& ids_t, const at::Tensor& pk_t,
                                                 const at::Tensor& A_t,
                                                 const at::Tensor& T_t, const at::Tensor& g_alpha,
                                                 const at::Tensor& g_T, const at::Tensor& g_omega,
                                                 const at::Tensor& g_h) {
  const int H = static_cast<int>(ids_t.size(0)), W = static_cast<int>(ids_t.size(1));
  const int K = static_cast<int>(ids_t.size(2));
  const int64_t HW = static_cast<int64_t>(H) * W, N = pk_t.size(0);
  check_cw(pk_t, "saved records", 2);
  check_cw(A_t, "saved alpha", 3);
  check_cw(T_t, "saved T", 3);
  GradView gv[4];
  const at::Tensor* gs[4] = {&g_alpha, &g_T, &g_omega, &g_h};
  for (int j = 0; j < 4; ++j) {
    const at::Tensor& g = *gs[j];
    TORCH_CHECK(g.device().is_cpu() && g.scalar_type() == at::kFloat && g.dim() == 3 &&
                    g.size(0) == H && g.size(1) == W && g.size(2) == K,
                "contributor_weights(cpu): gradient ", j, " must be float32 [H, W, K]");
    gv[j] = GradView{g.data_ptr<float>(), g.stride(0), g.stride(1), g.stride(2)};
  }
  auto gm_ = at::empty({N, 2}, at::kFloat), gc_ = at::empty({N, 3}, at::kFloat);
  auto go_ = at::empty({N}, at::kFloat), gh_ = at::empty({N}, at::kFloat);
  const float *pk = pk_t.data_ptr<float>(), *pa = A_t.data_ptr<float>();
  const float* pt = T_t.data_ptr<float>();
  const bool i64 = ids_t.scalar_type() == at::kLong;
  const int64_t* id64 = i64 ? ids_t.data_ptr<int64_t>() : nullptr;
  const int32_t* id32 = i64 ? nullptr : ids_t.data_ptr<int32_t>();
  const int64_t nb = (HW + CW_LANES - 1) / CW_LANES;
  const int nth = threads();
  std::unique_ptr<float[]> buf(new float[static_cast<size_t>(nth) * std::max<int64_t>(N, 1) * 8]);
  float* pbuf = buf.get();
  float *pgm = gm_.data_ptr<float>(), *pgc = gc_.data_ptr<float>();
  float *pgo = go_.data_ptr<float>(), *pgh = gh_.data_ptr<float>();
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
  return {gm_, gc_, go_, gh_};
}

at::Tensor phase_ms() {
  auto t = at::empty({3}, at::kDouble);
  std::copy(g_phase_ms, g_phase_ms + 3, t.data_ptr<double>());
  return t;
}

}  // namespace

TORCH_LIBRARY(hlc_raster, m) {
  m.def(
      "forward(Tensor means2d, Tensor conics, Tensor opacities, Tensor features, Tensor altitude, "
      "Tensor background, int width, int height, int num_contributors, bool contributor_ids) "
      "-> Tensor[]",
      &forward);
  m.def(
      "backward(Tensor recs, Tensor order, Tensor features_sorted, Tensor offsets, Tensor ids, "
      "Tensor T_final, Tensor last, Tensor grad_features, Tensor grad_opacity, Tensor background, "
      "Tensor ntaken, Tensor grad_omega, Tensor grad_h, int n) -> Tensor[]",
      &backward);
  m.def("phase_ms() -> Tensor", &phase_ms);
  m.def(
      "contrib_weights_forward(Tensor contributors, Tensor means2d, Tensor conics, "
      "Tensor opacities, Tensor altitude) -> Tensor[]",
      &contrib_weights_forward);
  m.def(
      "contrib_weights_backward(Tensor contributors, Tensor records, Tensor alpha, Tensor T, "
      "Tensor grad_alpha, Tensor grad_T, "
      "Tensor grad_omega, Tensor grad_h) -> Tensor[]",
      &contrib_weights_backward);
}
