// Torch-free internals of the CPU (OpenMP) rasterizer, shared by its translation units:
//   raster_cpu_binning.cpp   sort front to back and bin into 16 x 16 tiles
//   raster_cpu_forward.cpp   forward per tile over exact row spans, contributor lists, the kept
//                            pairs for the backward
//   raster_cpu_backward.cpp  3DGS backward per tile, back to front over the kept pairs
//   raster_cpu_weights.cpp   contributor weights (alpha, T, omega, h of listed contributors)
//   raster_cpu_lanes.h       moving a piece's pixels between tile rows and packed vectors
//   raster_cpu_ops.cpp       the ATen glue: input checks, output tensors, op registration
//   raster_cpu_project.cpp   projection of the 3-D Gaussians through the affine camera
// Only the glue includes ATen (one heavy header parse per build instead of one per file); the
// kernels see raw pointers and sizes, like the CUDA backend behind raster_cuda.h.
#pragma once

#include <algorithm>
#include <cstdint>
#include <memory>
#include <utility>
#include <vector>
#if defined(__SSE__)
#include <xmmintrin.h>
#endif

#include "gauss_math.h"

namespace hlc_raster_cpu {

using gm::TILE;
constexpr int TP = TILE * TILE;  // pixels per tile

// One Gaussian in front-to-back rank order (one cache line): 2-D mean, conic, opacity, its
// inclusive pixel box and its row-span data (gm::row_disc, row_lo, row_hi: sq = 2 a P,
// det = ac - b^2, inv_a = 1 / a; for a near-degenerate conic sq = 1e30, det = 0, inv_a = 1,
// a span wider than any row: every pixel of the box's rows is a candidate).
struct alignas(64) Rec {
  float mx, my, a, b, c, o;
  int32_t x0, x1, y0, y1;
  float sq, det, inv_a;
  int32_t pad[3];
};
constexpr int REC_INTS = 16;
static_assert(sizeof(Rec) == REC_INTS * sizeof(int32_t), "Rec must pack into 16 int32");

// Flush denormals to zero inside the kernels (restored on scope exit). Lanes outside a Gaussian's
// support (span margins, padding lanes) compute exp(-power) ~ 1e-38 and products of it, whose
// denormal results would otherwise cost a microcode assist each; no kept value is anywhere near
// 1e-38.
struct DenormalsOff {
#if defined(__SSE__)
  unsigned int saved = _mm_getcsr();
  DenormalsOff() { _mm_setcsr(saved | 0x8040u); }  // FTZ | DAZ
  ~DenormalsOff() { _mm_setcsr(saved); }
#endif
};

inline int64_t chunk_begin(int64_t n, int chunks, int c) { return n * c / chunks; }

// A buffer of at least n values (not initialised) aligned to a cache line: the kernels' rows are
// read and written as whole 64-byte vectors, which must not straddle two lines (a split store
// does not forward to the next load). reserve keeps the memory it has when that is enough.
template <typename T>
class Aligned {
 public:
  void reserve(size_t n) {
    if (n <= cap_ && data_) return;
    buf_.reset(new T[n + 64 / sizeof(T)]);
    cap_ = n;
    const uintptr_t p = reinterpret_cast<uintptr_t>(buf_.get());
    data_ = reinterpret_cast<T*>((p + 63) & ~static_cast<uintptr_t>(63));
  }
  T* data() { return data_; }
  const T* data() const { return data_; }

 private:
  std::unique_ptr<T[]> buf_;
  size_t cap_ = 0;
  T* data_ = nullptr;
};

// Scratch memory of the tile kernels, reused from call to call by the calling thread
// (raster_cpu_forward.cpp). On the machines measured the first touch of freshly allocated memory
// (page faults) costs about ten times a write to memory already touched, which for the large
// per-call buffers of a render (the kept pairs, the gradient records) was a sizeable part of its
// time; they are therefore kept, at the size of the largest render so far.
struct ForwardPairs;
ForwardPairs& forward_scratch();
Aligned<float>& backward_scratch();
struct Ranking;
Ranking& ranking_scratch();

// Clip a Gaussian's pixel box to tile (X0, Y0) of nx x ny valid pixels, in tile-local indices.
struct Span {
  int xa, xb, ya, yb;
};
inline Span clip(const Rec& R, int X0, int Y0, int nx, int ny) {
  return {std::max(R.x0 - X0, 0), std::min(R.x1 - X0, nx - 1), std::max(R.y0 - Y0, 0),
          std::min(R.y1 - Y0, ny - 1)};
}

// ---- projection (raster_cpu_project.cpp): camera A [3, 3], b [3] (no gradient to them).
struct ProjectInputs {
  const float *means, *log_scales, *quats, *A, *b;  // [N, 3], [N, 3], [N, 4] (w, x, y, z)
  int64_t N;
  int W, H;
};
void project_forward(const ProjectInputs& in, float* means2d, float* conics, float* altitude,
                     int32_t* radii, int nth);
// Gradients overwrite g_means [N, 3], g_log_scales [N, 3], g_quats [N, 4].
void project_backward(const ProjectInputs& in, const float* g_means2d, const float* g_conics,
                      const float* g_altitude, float* g_means, float* g_log_scales,
                      float* g_quats, int nth);

// ---- binning (raster_cpu_binning.cpp), in the glue's order: gaussian_records, (input check),
// sort_front_to_back, (rank-order outputs) gather_ranked, (tile lists) scatter_tile_lists.
struct GaussianInputs {
  const float *means, *conics, *opacities, *features, *altitude;
  int64_t N;
  int C;
};

// State carried between the binning steps.
struct Ranking {
  Aligned<Rec> rec_by_id;            // [N] packed records in id order
  std::vector<uint8_t> valid;        // [N] touches a pixel
  std::vector<uint32_t> key_all;     // [N] altitude sort keys
  std::vector<int32_t> order;        // [M] rank -> Gaussian id (front to back)
  std::vector<uint32_t> key;         // [M]
  std::vector<int64_t> hist;         // [chunks, tiles] (tile, rank) pairs, then their slots
  std::vector<uint32_t> key2;        // the radix sort's second buffers
  std::vector<int32_t> val2;
  std::vector<int32_t> tiles_by_id;  // [N] tiles each Gaussian's box touches (0: none)
  std::vector<int64_t> rank_base;    // [M] each rank's first entry slot
  int64_t M = 0;
  int chunks = 1;
};


// 1. Records, support boxes and sort keys of every Gaussian; returns the non-finite flags (bit i:
//    input i of means2d, conics, opacities, features, altitude).
int gaussian_records(const GaussianInputs& in, int W, int H, int nth, Ranking& rk);
// 2. The Gaussians that touch a pixel, sorted front to back (stable); returns their count M.
int64_t sort_front_to_back(Ranking& rk);
// 3. Records [M], ids [M] and features [M, C] in rank order, the tile offsets off[0..tiles-1] and
//    each Gaussian's first entry slot gauss_off[0..N] (id order: Gaussian g's entries are slots
//    gauss_off[g] ... gauss_off[g+1]-1, none for one that touches no pixel); returns the number
//    of (tile, rank) pairs (off[tiles] is the caller's).
int64_t gather_ranked(const GaussianInputs& in, int W, int H, int nth, Ranking& rk, Rec* recs,
                      int32_t* order, float* feats, int32_t* off, int64_t* gauss_off);
// 4. Each tile's list of ranks, in rank order, into ids [pairs], and each entry's slot (its
//    Gaussian's slots in tile order) into entry_slot [pairs].
void scatter_tile_lists(Ranking& rk, int W, int H, const Rec* recs, int32_t* ids,
                        int32_t* entry_slot);

// ---- the kept pairs (written by the forward, replayed by the backward). A tile-list entry's
// "piece" is its Gaussian's pixels in that tile. Per entry: how many pairs the forward kept
// (took) there and the rows they lie in; per tile, in compositing order entry by entry, each
// such row's kept pixels as a 16-bit mask and (when contributors are listed) each kept pair's
// list slot (its position among its pixel's taken pairs, capped at kSlotNone), pairs in
// row-major order within a piece. The backward walks them back to front and never looks at a
// pair the forward did not take.
constexpr int16_t kSlotNone = INT16_MAX;
struct Replay {
  int16_t* kept = nullptr;       // [P] pairs kept per tile-list entry (<= TP)
  int16_t* rows = nullptr;       // [P] their rows: first | count << 8
  int64_t* mask_off = nullptr;   // [tiles + 1] offsets of the tiles' row masks
  uint16_t* masks = nullptr;     // [rows] kept pixels of each row (bit lx)
  int64_t* pair_off = nullptr;   // [tiles + 1] offsets of the tiles' kept pairs
  int16_t* slots = nullptr;      // [pairs] list slots (K > 0), else null
};

// Counters of the tile kernels (the last call's): pieces, their rows, candidate pixels of the
// exact spans, vector lanes the per-pair maths ran on (whole 16-lane vectors), pairs kept; the
// backward's pieces, rows, replayed pairs and lanes.
struct Counters {
  int64_t fwd_pieces = 0, fwd_rows = 0, fwd_candidates = 0, fwd_lanes = 0, fwd_kept = 0;
  int64_t bwd_pieces = 0, bwd_rows = 0, bwd_pairs = 0, bwd_lanes = 0;
  void add(const Counters& c) {
    fwd_pieces += c.fwd_pieces, fwd_rows += c.fwd_rows, fwd_candidates += c.fwd_candidates;
    fwd_lanes += c.fwd_lanes, fwd_kept += c.fwd_kept;
    bwd_pieces += c.bwd_pieces, bwd_rows += c.bwd_rows, bwd_pairs += c.bwd_pairs;
    bwd_lanes += c.bwd_lanes;
  }
};

// ---- forward (raster_cpu_forward.cpp): every tile. With K = 0 the contributor outputs are null.
// The row masks and slots go to per-thread buffers (ForwardPairs); replay_copy then lays them
// out tile by tile into the Replay arrays, once their totals are known.
struct ForwardArgs {
  int W, H, C, K, nth;
  const Rec* recs;
  const float* feats;
  const int32_t *order, *off, *ids;
  const float *bg, *altitude;
  float *out, *opacity, *T_final;
  int64_t* contrib;  // [H, W, K] ids, or null (K = 0 or no contributor ids)
  int32_t* ncontrib;
  float *l_alpha, *l_omega, *l_h;  // tile-major [tiles, K, TP]
  int64_t* l_count;                // [tiles, TP]
  int16_t *kept, *rows;            // [P] (Replay::kept, Replay::rows)
};
struct ForwardPairs {
  // A growing buffer whose first n entries are in use; room() makes space for `more` past them
  // (without zeroing what is written next).
  template <typename T>
  struct Buffer {
    std::vector<T> v;
    size_t n = 0;
    T* room(size_t more) {
      if (n + more > v.size()) v.resize(std::max(2 * v.size(), n + more + 4096));
      return v.data() + n;
    }
  };
  struct Chunk {
    Buffer<uint16_t> masks;
    Buffer<int16_t> slots;
  };
  std::vector<Chunk> threads;        // one per thread
  std::vector<int32_t> tile_thread;  // [tiles] which thread's buffers hold the tile's
  std::vector<int64_t> mask_at, mask_n, pair_at, pair_n;  // [tiles] where in them, how many
  Counters counters;
};
void forward_tiles(const ForwardArgs& a, ForwardPairs& pairs);
// Fills rp.mask_off and rp.pair_off; returns the totals (row masks, kept pairs).
std::pair<int64_t, int64_t> replay_offsets(const ForwardPairs& pairs, Replay& rp);
// Copies the row masks (and slots when rp.slots is non-null) into rp.
void replay_copy(const ForwardPairs& pairs, const Replay& rp, int nth);

// ---- backward (raster_cpu_backward.cpp): per-Gaussian gradients (every output entry written).
// Each piece's gradient record is written once, to its entry's slot; a Gaussian's gradient then
// sums its (contiguous) records in tile order, so the result depends neither on the thread count
// nor on which thread ran which tile.
struct BackwardArgs {
  int W, H, C, K, nth;  // K = 0: no listed-contributor gradients
  int64_t N;
  const Rec* recs;
  const int32_t *off, *ids;
  const int32_t* entry_slot;  // [P] each tile-list entry's slot
  const int64_t* gauss_off;   // [N + 1] Gaussian g's slots are gauss_off[g] ... gauss_off[g+1]-1
  const float *feats, *T_final;
  Replay rp;
  const float *g_out, *g_opacity, *bg;
  const float *g_omega, *g_h;  // tile-major [tiles, K, TP]
  float *g_means, *g_conics, *g_opacities, *g_features, *g_altitude;
};
Counters backward_tiles(const BackwardArgs& a);

// ---- contributor weights (raster_cpu_weights.cpp)
// Per-Gaussian record [mx, my, a, b, c, o, altitude, 0] (32 bytes): one cache line per entry's
// gather instead of four arrays.
constexpr int CW_REC = 8;

// Contributor ids [H, W, K], int64 or int32.
struct ContributorIds {
  const int64_t* i64;
  const int32_t* i32;
};

// Strided view of one upstream gradient [H, W, K] (stride 0 everywhere for an absent one).
struct GradView {
  const float* p;
  int64_t sy, sx, sk;
};

void pack_weight_records(int64_t N, const float* means, const float* conics,
                         const float* opacities, const float* altitude, float* pk, int nth);
// alpha, T, omega, h [K, H, W]; returns nonzero when an id is >= N.
int contrib_weights(ContributorIds ids, int H, int W, int K, int64_t N, const float* pk,
                    float* A, float* T, float* Om, float* Hh, int nth);
void contrib_weights_grad(ContributorIds ids, int H, int W, int K, int64_t N, const float* pk,
                          const float* A, const float* T, const GradView* gv, float* g_means,
                          float* g_conics, float* g_opacities, float* g_altitude, int nth);

}  // namespace hlc_raster_cpu
