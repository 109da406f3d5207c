// Torch-free host API of the CUDA surfel kernels (csrc/surfel_cuda.cu): the per-tile forward and
// backward of the surfel rasterizer on device pointers, the same rule and per-pair math as the
// CPU backend (surfel_math.h). Input is the binned state the CPU forward builds (rank-order
// records [M, 10], normals [M, 3] and features [M, C], tile offsets [tiles + 1] and tile lists
// of ranks, in rank order). No torch glue and no device binning yet: the kernels are compiled
// by tests/test_surfels_cuda_build.py and have not been run on a GPU (docs/surfels.md).
#pragma once

#include <cuda_runtime_api.h>

#include <cstdint>

namespace hlc_surfel_cuda {

struct Binned {
  int M = 0, C = 0, width = 0, height = 0;
  const float* recs = nullptr;      // [M, 10] cx, cy, B^-1 (4), q_a, e_u,a, e_v,a, opacity
  const float* normals = nullptr;   // [M, 3]
  const float* features = nullptr;  // [M, C]
  const int32_t* offsets = nullptr;  // [tiles + 1]
  const int32_t* ids = nullptr;      // ranks, per tile in rank order
  const float* background = nullptr;  // [C]
  float depth_offset = 0.0f, depth_scale = 1.0f;
};

struct ForwardOut {
  float *out = nullptr, *opacity = nullptr, *altitude = nullptr, *normal = nullptr,
        *distortion = nullptr;  // [H, W, C], [H, W], [H, W], [H, W, 3], [H, W]
  float *T_final = nullptr, *M1 = nullptr, *M2 = nullptr;  // [H, W] backward state
  int32_t* last = nullptr;                                  // [H, W] list entries processed
};

struct BackwardIn {
  const float *g_out = nullptr, *g_opacity = nullptr, *g_altitude = nullptr,
              *g_normal = nullptr, *g_distortion = nullptr;
  const float *T_final = nullptr, *M0 = nullptr, *M1 = nullptr, *M2 = nullptr;
  const int32_t* last = nullptr;
  float* g_ranked = nullptr;  // [M, 13 + C] zeroed by the caller: record, normal, features
};

cudaError_t forward(const Binned& b, const ForwardOut& o, cudaStream_t stream);
cudaError_t backward(const Binned& b, const BackwardIn& g, cudaStream_t stream);

}  // namespace hlc_surfel_cuda
