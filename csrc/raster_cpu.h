// Torch-free internals of the CPU (OpenMP) rasterizer, shared by its translation units:
//   raster_cpu_binning.cpp   sort front to back and bin into 16 x 16 tiles
//   raster_cpu_forward.cpp   forward per tile, per-pixel contributor lists
//   raster_cpu_backward.cpp  3DGS backward per tile, back to front
//   raster_cpu_weights.cpp   contributor weights (alpha, T, omega, h of listed contributors)
//   raster_cpu_ops.cpp       the ATen glue: input checks, output tensors, op registration
//   raster_cpu_project.cpp   projection of the 3-D Gaussians through the affine camera
// Only the glue includes ATen (one heavy header parse per build instead of one per file); the
// kernels see raw pointers and sizes, like the CUDA backend behind raster_cuda.h.
#pragma once

#include <algorithm>
#include <cstdint>
#include <memory>
#include <vector>
#if defined(__SSE__)
#include <xmmintrin.h>
#endif

#include "gauss_math.h"

namespace hlc_raster_cpu {

using gm::TILE;
constexpr int TP = TILE * TILE;  // pixels per tile

// One Gaussian in front-to-back rank order: 2-D mean, conic, opacity and its inclusive pixel box.
struct Rec {
  float mx, my, a, b, c, o;
  int32_t x0, x1, y0, y1;
};
static_assert(sizeof(Rec) == 10 * sizeof(int32_t), "Rec must pack into 10 int32");

alignas(64) inline constexpr float kZeroRow[16] = {};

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

inline int64_t chunk_begin(int64_t n, int chunks, int c) { return n * c / chunks; }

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
  std::unique_ptr<Rec[]> rec_by_id;  // [N] packed records in id order
  std::vector<uint8_t> valid;        // [N] touches a pixel
  std::vector<uint32_t> key_all;     // [N] altitude sort keys
  std::vector<int32_t> order;        // [M] rank -> Gaussian id (front to back)
  std::vector<uint32_t> key;         // [M]
  std::vector<int64_t> hist;         // [chunks, tiles] (tile, rank) pairs, then their slots
  int64_t M = 0;
  int chunks = 1;
};

// 1. Records, support boxes and sort keys of every Gaussian; returns the non-finite flags (bit i:
//    input i of means2d, conics, opacities, features, altitude).
int gaussian_records(const GaussianInputs& in, int W, int H, int nth, Ranking& rk);
// 2. The Gaussians that touch a pixel, sorted front to back (stable); returns their count M.
int64_t sort_front_to_back(Ranking& rk);
// 3. Records [M], ids [M] and features [M, C] in rank order, the tile offsets off[0..tiles-1];
//    returns the number of (tile, rank) pairs (off[tiles] is the caller's).
int64_t gather_ranked(const GaussianInputs& in, int W, int H, int nth, Ranking& rk, Rec* recs,
                      int32_t* order, float* feats, int32_t* off);
// 4. Each tile's list of ranks, in rank order, into ids [pairs].
void scatter_tile_lists(Ranking& rk, int W, int H, const Rec* recs, int32_t* ids);

// ---- forward (raster_cpu_forward.cpp): every tile; returns the pairs taken. With K = 0 the
// contributor outputs are null.
struct ForwardArgs {
  int W, H, C, K, nth;
  const Rec* recs;
  const float* feats;
  const int32_t *order, *off, *ids;
  const float *bg, *altitude;
  float *out, *opacity, *T_final;
  int32_t* last;
  int64_t* contrib;  // [H, W, K] ids, or null (K = 0 or no contributor ids)
  int32_t *ncontrib, *ntaken;
  float *l_alpha, *l_omega, *l_h;  // tile-major [tiles, K, TP]
  int64_t* l_count;                // [tiles, TP]
};
int64_t forward_tiles(const ForwardArgs& a);

// ---- backward (raster_cpu_backward.cpp): per-Gaussian gradients (zero-initialised outputs).
struct BackwardArgs {
  int W, H, C, K, nth;  // K = 0: no listed-contributor gradients
  int64_t M;
  const Rec* recs;
  const int32_t *order, *off, *ids;
  const float *feats, *T_final;
  const int32_t* last;
  const float *g_out, *g_opacity, *bg;
  const int32_t* ntaken;
  const float *g_omega, *g_h;  // tile-major [tiles, K, TP]
  float *g_means, *g_conics, *g_opacities, *g_features, *g_altitude;
};
void backward_tiles(const BackwardArgs& a);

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
