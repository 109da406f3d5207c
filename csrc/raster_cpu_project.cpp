// CPU rasterizer, projection: every Gaussian through the affine camera (forward) and its
// vector-Jacobian product (backward), one OpenMP loop each over the Gaussians. The per-Gaussian
// math is gauss_math.h's project_one / project_one_vjp, the CUDA backend's too.
#include <omp.h>

#include "raster_cpu.h"

namespace hlc_raster_cpu {

void project_forward(const ProjectInputs& in, float* means2d, float* conics, float* altitude,
                     int32_t* radii, int nth) {
  float M[6];
  gm::camera_rows(in.A, in.W, in.H, M);
#pragma omp parallel for num_threads(nth) schedule(static)
  for (int64_t i = 0; i < in.N; ++i)
    gm::project_one(in.A, in.b, M, in.W, in.H, in.means + 3 * i, in.log_scales + 3 * i,
                    in.quats + 4 * i, means2d + 2 * i, conics + 3 * i, altitude + i, radii + i);
}

void project_backward(const ProjectInputs& in, const float* g_means2d, const float* g_conics,
                      const float* g_altitude, float* g_means, float* g_log_scales,
                      float* g_quats, int nth) {
  float M[6];
  gm::camera_rows(in.A, in.W, in.H, M);
#pragma omp parallel for num_threads(nth) schedule(static)
  for (int64_t i = 0; i < in.N; ++i)
    gm::project_one_vjp(in.A, M, in.W, in.H, in.log_scales + 3 * i, in.quats + 4 * i,
                        g_means2d + 2 * i, g_conics + 3 * i, g_altitude[i], g_means + 3 * i,
                        g_log_scales + 3 * i, g_quats + 4 * i);
}

}  // namespace hlc_raster_cpu
