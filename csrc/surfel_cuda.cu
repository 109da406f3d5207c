// CUDA twin of the CPU surfel rasterizer (surfel_cpu.cpp): one 16 x 16 block per tile, one
// thread per pixel, the tile's list read front to back (forward) and back to front (backward)
// with the per-pair math of surfel_math.h; gradients by atomicAdd into rank-order rows (so CUDA
// results are not bit-reproducible, as the 3-D CUDA backend). Torch-free: see surfel_cuda.h.
#include "surfel_cuda.h"
#include "surfel_math.h"

namespace hlc_surfel_cuda {
namespace {

constexpr int TILE = gm::TILE;
constexpr int REC = sf::REC;
constexpr int MAXC = 16;  // channels held in registers

__global__ void forward_kernel(Binned b, ForwardOut o) {
  const int tw = (b.width + TILE - 1) / TILE;
  const int tile = blockIdx.x;
  const int x = (tile % tw) * TILE + threadIdx.x, y = (tile / tw) * TILE + threadIdx.y;
  if (x >= b.width || y >= b.height) return;
  const float px = x + 0.5f, py = y + 0.5f;
  const int s = b.offsets[tile], e = b.offsets[tile + 1];
  float T = 1.0f, A = 0.0f, M1 = 0.0f, M2 = 0.0f, D = 0.0f, Dist = 0.0f;
  float n3[3] = {0.0f, 0.0f, 0.0f}, acc[MAXC];
  for (int ch = 0; ch < MAXC; ++ch) acc[ch] = 0.0f;
  int j = s;
  for (; j < e; ++j) {
    const int k = b.ids[j];
    sf::Pair q;
    if (!sf::eval(b.recs + (int64_t)k * REC, px, py, q)) continue;
    const float test_T = T * (1.0f - q.alpha);
    if (test_T < gm::T_EPS) break;
    const float w = q.alpha * T;
    const float m = (q.alt - b.depth_offset) * b.depth_scale;
    Dist += w * (m * m * A + M2 - 2.0f * m * M1);
    A += w;
    M1 += w * m;
    M2 += w * m * m;
    D += w * q.alt;
    for (int ch = 0; ch < 3; ++ch) n3[ch] += w * b.normals[3 * k + ch];
    for (int ch = 0; ch < b.C && ch < MAXC; ++ch) acc[ch] += w * b.features[(int64_t)k * b.C + ch];
    T = test_T;
  }
  const int64_t p = (int64_t)y * b.width + x;
  for (int ch = 0; ch < b.C && ch < MAXC; ++ch) o.out[p * b.C + ch] = acc[ch] + T * b.background[ch];
  o.opacity[p] = A;
  o.altitude[p] = D;
  for (int ch = 0; ch < 3; ++ch) o.normal[3 * p + ch] = n3[ch];
  o.distortion[p] = Dist;
  o.T_final[p] = T;
  o.M1[p] = M1;
  o.M2[p] = M2;
  o.last[p] = j - s;
}

__global__ void backward_kernel(Binned b, BackwardIn g) {
  const int tw = (b.width + TILE - 1) / TILE;
  const int tile = blockIdx.x;
  const int x = (tile % tw) * TILE + threadIdx.x, y = (tile / tw) * TILE + threadIdx.y;
  if (x >= b.width || y >= b.height) return;
  const int64_t p = (int64_t)y * b.width + x;
  const float px = x + 0.5f, py = y + 0.5f;
  const int NG = REC + 3 + b.C;
  const float TN = g.T_final[p], Atot = g.M0[p], M1 = g.M1[p], M2 = g.M2[p];
  const float ga = g.g_opacity[p], gd = g.g_altitude[p], gx = g.g_distortion[p];
  float gbg = 0.0f;
  for (int ch = 0; ch < b.C; ++ch) gbg += g.g_out[p * b.C + ch] * b.background[ch];
  float Rsum = TN * gbg, T = TN;
  const int s = b.offsets[tile];
  for (int j = s + g.last[p] - 1; j >= s; --j) {
    const int k = b.ids[j];
    const float* r = b.recs + (int64_t)k * REC;
    sf::Pair q;
    if (!sf::eval(r, px, py, q)) continue;
    T = T / (1.0f - q.alpha);
    const float w = q.alpha * T;
    const float m = (q.alt - b.depth_offset) * b.depth_scale;
    float* gk = g.g_ranked + (int64_t)k * NG;
    float gw = ga + gd * q.alt + gx * (m * m * Atot - 2.0f * m * M1 + M2);
    for (int ch = 0; ch < 3; ++ch) {
      gw += g.g_normal[3 * p + ch] * b.normals[3 * k + ch];
      atomicAdd(gk + REC + ch, g.g_normal[3 * p + ch] * w);
    }
    for (int ch = 0; ch < b.C; ++ch) {
      gw += g.g_out[p * b.C + ch] * b.features[(int64_t)k * b.C + ch];
      atomicAdd(gk + REC + 3 + ch, g.g_out[p * b.C + ch] * w);
    }
    const float g_alpha = T * gw - Rsum / (1.0f - q.alpha);
    const float g_alt = gd * w + gx * 2.0f * w * (m * Atot - M1) * b.depth_scale;
    Rsum += gw * w;
    float loc[REC];
    for (int i = 0; i < REC; ++i) loc[i] = 0.0f;
    sf::eval_vjp(r, q, g_alpha, g_alt, loc);
    for (int i = 0; i < REC; ++i) atomicAdd(gk + i, loc[i]);
  }
}

int tiles(const Binned& b) {
  return ((b.width + TILE - 1) / TILE) * ((b.height + TILE - 1) / TILE);
}

}  // namespace

cudaError_t forward(const Binned& b, const ForwardOut& o, cudaStream_t stream) {
  if (b.C > MAXC) return cudaErrorInvalidValue;
  forward_kernel<<<tiles(b), dim3(TILE, TILE), 0, stream>>>(b, o);
  return cudaGetLastError();
}

cudaError_t backward(const Binned& b, const BackwardIn& g, cudaStream_t stream) {
  backward_kernel<<<tiles(b), dim3(TILE, TILE), 0, stream>>>(b, g);
  return cudaGetLastError();
}

}  // namespace hlc_surfel_cuda
