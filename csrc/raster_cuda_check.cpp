// Host driver linked against raster_cuda.o by tests/test_raster_cuda_build.py: proves the CUDA
// sources compile and link without torch, evaluates the shared math of gauss_math.h on the host
// (fast_exp; project_one and project_one_vjp, which the test compares with the torch projection) and,
// where a GPU exists, runs a tiny scene through the torch-free API. Prints one JSON object.
#include <cuda_runtime_api.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <vector>

#include "gauss_math.h"
#include "raster_cuda.h"

namespace {

double exp_error() {
  double worst = 0.0;
  for (int i = 0; i <= 100000; ++i) {
    const float x = -87.0f * i / 100000.0f;
    const double ref = std::exp(static_cast<double>(x));
    worst = std::fmax(worst, std::fabs(gm::fast_exp(x) - ref) / ref);
  }
  return worst;
}

void* device_alloc(void* ctx, size_t bytes, int) {
  void* p = nullptr;
  if (cudaMalloc(&p, bytes) != cudaSuccess) return nullptr;
  static_cast<std::vector<void*>*>(ctx)->push_back(p);
  return p;
}

// One Gaussian (alpha 0.5 at pixel (3, 3) of an 8 x 8 image) through forward + backward.
int gpu_smoke(double* centre_opacity, double* grad_opacity) {
  const int n = 1, W = 8, H = 8;
  const float host[] = {3.5f, 3.5f, 0.5f, 0.0f, 0.5f, 0.5f, 1.0f, 10.0f, 0.0f};
  float* d = nullptr;
  if (cudaMalloc(reinterpret_cast<void**>(&d), sizeof(float) * (9 + 4 * W * H + 8)) != cudaSuccess)
    return 1;
  cudaMemcpy(d, host, sizeof host, cudaMemcpyHostToDevice);
  std::vector<void*> bufs;
  hlc_cuda::ForwardArgs a;
  a.n = n, a.channels = 1, a.width = W, a.height = H;
  a.means2d = d, a.conics = d + 2, a.opacities = d + 5, a.features = d + 6, a.altitude = d + 7;
  a.background = d + 8;
  float* out = d + 9;
  a.out = out, a.opacity = out + W * H, a.T_final = out + 2 * W * H;
  a.last = reinterpret_cast<int32_t*>(out + 3 * W * H);
  const hlc_cuda::ForwardState st = hlc_cuda::rasterize_forward(a, &device_alloc, &bufs, nullptr);
  if (st.error != cudaSuccess || st.bad_inputs) return 2;
  float* g = out + 4 * W * H;  // g_out = 0, g_opacity = 1, then 4 gradient slots
  std::vector<float> ones(W * H, 1.0f);
  float* g_out = nullptr;
  cudaMalloc(reinterpret_cast<void**>(&g_out), sizeof(float) * W * H * 2);
  cudaMemset(g_out, 0, sizeof(float) * W * H);
  cudaMemcpy(g_out + W * H, ones.data(), sizeof(float) * W * H, cudaMemcpyHostToDevice);
  cudaMemset(g, 0, sizeof(float) * 8);
  hlc_cuda::BackwardArgs b;
  b.n = n, b.channels = 1, b.width = W, b.height = H;
  b.features = a.features, b.background = a.background, b.T_final = a.T_final, b.last = a.last;
  b.g_out = g_out, b.g_opacity = g_out + W * H;
  b.g_means2d = g, b.g_conics = g + 2, b.g_opacities = g + 5, b.g_features = g + 6;
  if (hlc_cuda::rasterize_backward(b, st, nullptr) != cudaSuccess) return 3;
  float op[W * H], go[8];
  cudaMemcpy(op, a.opacity, sizeof op, cudaMemcpyDeviceToHost);
  cudaMemcpy(go, g, sizeof go, cudaMemcpyDeviceToHost);
  *centre_opacity = op[3 * W + 3];
  *grad_opacity = go[5];
  for (void* p : bufs) cudaFree(p);
  cudaFree(g_out);
  cudaFree(d);
  return cudaDeviceSynchronize() == cudaSuccess ? 0 : 4;
}

}  // namespace

int main(int argc, char** argv) {
  std::printf("{\"fast_exp_rel_error\": %.3e", exp_error());
  // Optional: one Gaussian on the command line (A row-major 9, b 3, mean 3, log-scales 3,
  // quaternion 4, W, H): its projection with the shared math, and the gradients of the loss
  // 0.7 a - 1.3 b + 0.4 c of its conic w.r.t. the quaternion and the log-scales, for comparison
  // with the torch projection (tests/test_raster_cuda_build.py).
  if (argc == 1 + 24) {
    float v[24];
    for (int i = 0; i < 24; ++i) v[i] = static_cast<float>(std::atof(argv[1 + i]));
    const float *A = v, *b = v + 9, *mu = v + 12, *ls = v + 15, *q = v + 18;
    const int W = static_cast<int>(v[22]), H = static_cast<int>(v[23]);
    float M[6], m2[2], conic[3], alt, gmu[3], gls[3], gq[4];
    int32_t radius;
    gm::camera_rows(A, W, H, M);
    gm::project_one(A, b, M, W, H, mu, ls, q, m2, conic, &alt, &radius);
    const float g_m2[2] = {0.f, 0.f}, g_conic[3] = {0.7f, -1.3f, 0.4f};
    gm::project_one_vjp(A, M, W, H, ls, q, g_m2, g_conic, 0.f, gmu, gls, gq);
    std::printf(", \"means2d\": [%.9g, %.9g], \"conic\": [%.9g, %.9g, %.9g]", m2[0], m2[1],
                conic[0], conic[1], conic[2]);
    std::printf(", \"grad_quat\": [%.9g, %.9g, %.9g, %.9g], \"grad_log_scales\": [%.9g, %.9g, %.9g]",
                gq[0], gq[1], gq[2], gq[3], gls[0], gls[1], gls[2]);
  }
  int count = 0;
  const cudaError_t e = cudaGetDeviceCount(&count);
  if (e != cudaSuccess || count == 0) {
    std::printf(", \"gpu\": false}\n");
    return 0;
  }
  double op = 0.0, go = 0.0;
  const int rc = gpu_smoke(&op, &go);
  std::printf(", \"gpu\": true, \"gpu_rc\": %d, \"centre_opacity\": %.7g, \"grad_opacity\": %.7g}\n",
              rc, op, go);
  return rc;
}
