// Torch-free host API of the CUDA rasterizer (csrc/raster_cuda.cu). Raw device pointers and a
// stream in, raw device pointers out; the torch glue (raster_cuda_glue.cpp) allocates through the
// callback below. Same rule and math as the CPU backend (gauss_math.h).
#pragma once

#include <cuda_runtime_api.h>

#include <cstddef>
#include <cstdint>

namespace hlc_cuda {

// Device buffers the forward pass needs: kept ones are handed back to the backward pass.
enum BufferTag : int {
  kRecords = 0,  // Gaussian records (10 x int32 each, by id)
  kRanges = 1,   // per tile [start, end) into the sorted pair list (2 x int32 each)
  kPairIds = 2,  // Gaussian id of every (tile, Gaussian) pair, tiles in order, front to back
  kScratch = 3,  // temporary; may be freed when rasterize_forward returns
};
// Returns `bytes` of device memory (256-byte aligned) that lives at least as long as the caller
// needs it, or nullptr.
using AllocFn = void* (*)(void* ctx, size_t bytes, int tag);

struct ProjectArgs {
  int n = 0, width = 0, height = 0;
  const float* means = nullptr;       // [n, 3]
  const float* log_scales = nullptr;  // [n, 3]
  const float* quats = nullptr;       // [n, 4] (w, x, y, z), normalised inside
  const float* A = nullptr;           // [3, 3] device
  const float* b = nullptr;           // [3] device
  float* means2d = nullptr;           // [n, 2] out
  float* conics = nullptr;            // [n, 3] out
  float* altitude = nullptr;          // [n] out
  int32_t* radii = nullptr;           // [n] out
};

struct ProjectGradArgs {
  ProjectArgs fwd;                   // inputs as in the forward call (outputs unused)
  const float* g_means2d = nullptr;  // [n, 2]
  const float* g_conics = nullptr;   // [n, 3]
  const float* g_altitude = nullptr;  // [n]
  float* g_means = nullptr;          // [n, 3] out (overwritten)
  float* g_log_scales = nullptr;     // [n, 3] out (overwritten)
  float* g_quats = nullptr;          // [n, 4] out (overwritten)
};

struct ForwardArgs {
  int n = 0, channels = 0, width = 0, height = 0, num_contributors = 0;
  const float* means2d = nullptr;
  const float* conics = nullptr;
  const float* opacities = nullptr;
  const float* features = nullptr;  // [n, channels]
  const float* altitude = nullptr;
  const float* background = nullptr;  // [channels]
  float* out = nullptr;               // [H, W, channels]
  float* opacity = nullptr;           // [H, W]
  float* T_final = nullptr;           // [H, W]
  int32_t* last = nullptr;            // [H, W] 1 + tile-list position of the last pair taken
  int64_t* contributors = nullptr;    // [H, W, K] or nullptr when K == 0 (filled with -1 here)
  int32_t* num_contrib = nullptr;     // [H, W] or nullptr when K == 0
  int64_t* taken = nullptr;           // [1] out: contributing (Gaussian, pixel) pairs, or nullptr
};

struct ForwardState {
  const int32_t* records = nullptr;
  const int32_t* ranges = nullptr;
  const int32_t* pair_ids = nullptr;
  int64_t num_pairs = 0;  // (tile, Gaussian) pairs
  int bad_inputs = 0;     // bit i: input i (means2d, conics, opacities, features, altitude) has
                          // non-finite values; nothing was rendered
  cudaError_t error = cudaSuccess;
};

struct BackwardArgs {
  int n = 0, channels = 0, width = 0, height = 0;
  const float* features = nullptr;
  const float* background = nullptr;
  const float* T_final = nullptr;
  const int32_t* last = nullptr;
  const float* g_out = nullptr;      // [H, W, channels]
  const float* g_opacity = nullptr;  // [H, W]
  float* g_means2d = nullptr;        // [n, 2] accumulated into: zero them first
  float* g_conics = nullptr;         // [n, 3]
  float* g_opacities = nullptr;      // [n]
  float* g_features = nullptr;       // [n, channels]
};

constexpr int kMaxChannels = 64;

cudaError_t project_forward(const ProjectArgs& a, cudaStream_t stream);
cudaError_t project_backward(const ProjectGradArgs& a, cudaStream_t stream);
// Synchronises the stream once (to size the pair list). channels <= kMaxChannels.
ForwardState rasterize_forward(const ForwardArgs& a, AllocFn alloc, void* ctx,
                               cudaStream_t stream);
cudaError_t rasterize_backward(const BackwardArgs& a, const ForwardState& st,
                               cudaStream_t stream);

}  // namespace hlc_cuda
