// CUDA backend of the differentiable Gaussian rasterizer: projection (forward + backward), tile
// binning by a radix sort of (tile << 32 | altitude key), forward with per-pixel contributor
// lists, backward back to front as in 3DGS. Torch-free (raw pointers + a stream, see
// raster_cuda.h); every per-pair formula comes from gauss_math.h, shared with the CPU backend, so
// the two backends and the torch reference follow one rule (methods/eogs/raster_torch.py).
#include <cub/cub.cuh>

#include <cstdint>

#include "gauss_math.h"
#include "raster_cuda.h"

namespace hlc_cuda {
namespace {

constexpr int TILE = gm::TILE;
constexpr int BLOCK = TILE * TILE;
constexpr unsigned FULL_MASK = 0xffffffffu;

struct Rec {
  float mx, my, a, b, c, o;
  int32_t x0, x1, y0, y1;
};
static_assert(sizeof(Rec) == 40, "Rec must pack into 10 int32 (same layout as the CPU backend)");

inline int blocks_for(int64_t n, int threads) { return static_cast<int>((n + threads - 1) / threads); }

// ------------------------------------------------------------------------------- projection
// One thread per Gaussian; the math is gauss_math.h's project_one / project_one_vjp, which the
// CPU backend runs too.
__global__ void k_project(ProjectArgs a) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= a.n) return;
  float M[6];
  gm::camera_rows(a.A, a.width, a.height, M);
  gm::project_one(a.A, a.b, M, a.width, a.height, a.means + 3 * i, a.log_scales + 3 * i,
                  a.quats + 4 * i, a.means2d + 2 * i, a.conics + 3 * i, a.altitude + i,
                  a.radii + i);
}

__global__ void k_project_backward(ProjectGradArgs g) {
  const ProjectArgs& a = g.fwd;
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= a.n) return;
  float M[6];
  gm::camera_rows(a.A, a.width, a.height, M);
  gm::project_one_vjp(a.A, M, a.width, a.height, a.log_scales + 3 * i, a.quats + 4 * i,
                      g.g_means2d + 2 * i, g.g_conics + 3 * i, g.g_altitude[i],
                      g.g_means + 3 * i, g.g_log_scales + 3 * i, g.g_quats + 4 * i);
}

// ---------------------------------------------------------------------------------- binning
__global__ void k_prepare(ForwardArgs a, Rec* recs, int64_t* touched, int* bad) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= a.n) return;
  const float mx = a.means2d[2 * i], my = a.means2d[2 * i + 1];
  const float ca = a.conics[3 * i], cb = a.conics[3 * i + 1], cc = a.conics[3 * i + 2];
  const float o = a.opacities[i];
  int flag = 0;
  if (!isfinite(mx) || !isfinite(my)) flag |= 1;
  if (!isfinite(ca) || !isfinite(cb) || !isfinite(cc)) flag |= 2;
  if (!isfinite(o)) flag |= 4;
  for (int ch = 0; ch < a.channels; ++ch)
    if (!isfinite(a.features[static_cast<int64_t>(i) * a.channels + ch])) flag |= 8;
  if (!isfinite(a.altitude[i])) flag |= 16;
  if (flag) atomicOr(bad, flag);
  double rx, ry;
  int x0 = 0, x1 = -1, y0 = 0, y1 = -1;
  if (!flag && gm::support_extent(ca, cb, cc, o, &rx, &ry)) {
    gm::pixel_range(mx, rx, a.width, &x0, &x1);
    gm::pixel_range(my, ry, a.height, &y0, &y1);
  }
  recs[i] = Rec{mx, my, ca, cb, cc, o, x0, x1, y0, y1};
  touched[i] = (x0 <= x1 && y0 <= y1)
                   ? static_cast<int64_t>(x1 / TILE - x0 / TILE + 1) * (y1 / TILE - y0 / TILE + 1)
                   : 0;
}

__global__ void k_duplicate(const ForwardArgs a, const Rec* recs, const int64_t* offsets,
                            uint64_t* keys, int32_t* vals, int tw) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= a.n) return;
  const Rec R = recs[i];
  if (R.x1 < R.x0 || R.y1 < R.y0) return;
  int64_t j = i == 0 ? 0 : offsets[i - 1];
  const uint64_t low = gm::altitude_key(a.altitude[i]);
  for (int ty = R.y0 / TILE; ty <= R.y1 / TILE; ++ty)
    for (int tx = R.x0 / TILE; tx <= R.x1 / TILE; ++tx, ++j) {
      keys[j] = (static_cast<uint64_t>(ty * tw + tx) << 32) | low;
      vals[j] = i;
    }
}

__global__ void k_ranges(const uint64_t* keys, int64_t P, int2* ranges) {
  const int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= P) return;
  const int tile = static_cast<int>(keys[i] >> 32);
  if (i == 0) {
    ranges[tile].x = 0;
  } else {
    const int prev = static_cast<int>(keys[i - 1] >> 32);
    if (prev != tile) {
      ranges[prev].y = static_cast<int>(i);
      ranges[tile].x = static_cast<int>(i);
    }
  }
  if (i == P - 1) ranges[tile].y = static_cast<int>(P);
}

// ---------------------------------------------------------------------------------- render
// Shared batch of BLOCK Gaussians: 6 floats of geometry, the id, C features.
__device__ inline void load_batch(const Rec* recs, const float* features, int C, int g, int tr,
                                  float* s_geo, int* s_id, float* s_f) {
  const Rec R = recs[g];
  s_geo[6 * tr] = R.mx;
  s_geo[6 * tr + 1] = R.my;
  s_geo[6 * tr + 2] = R.a;
  s_geo[6 * tr + 3] = R.b;
  s_geo[6 * tr + 4] = R.c;
  s_geo[6 * tr + 5] = R.o;
  s_id[tr] = g;
  for (int ch = 0; ch < C; ++ch) s_f[tr * C + ch] = features[static_cast<int64_t>(g) * C + ch];
}

template <int CMAX>
__global__ void __launch_bounds__(BLOCK)
    k_render_forward(const ForwardArgs a, const Rec* recs, const int2* ranges, const int32_t* ids,
                     int tw, unsigned long long* taken_total) {
  extern __shared__ float smem[];
  float* s_geo = smem;
  int* s_id = reinterpret_cast<int*>(smem + 6 * BLOCK);
  float* s_f = smem + 7 * BLOCK;
  const int C = a.channels, K = a.num_contributors;
  const int px = blockIdx.x * TILE + threadIdx.x, py = blockIdx.y * TILE + threadIdx.y;
  const int tr = threadIdx.y * TILE + threadIdx.x;
  const bool inside = px < a.width && py < a.height;
  const int64_t q = static_cast<int64_t>(py) * a.width + px;
  const int2 range = ranges[blockIdx.y * tw + blockIdx.x];
  const float fx = static_cast<float>(px) + 0.5f, fy = static_cast<float>(py) + 0.5f;
  float acc[CMAX];
#pragma unroll
  for (int ch = 0; ch < CMAX; ++ch) acc[ch] = 0.0f;
  float T = 1.0f;
  bool done = !inside;
  int last = 0, cnt = 0, position = 0, todo = range.y - range.x;
  for (int base = range.x; base < range.y; base += BLOCK, todo -= BLOCK) {
    if (__syncthreads_count(done) == BLOCK) break;  // also orders the previous batch's reads
    if (base + tr < range.y) load_batch(recs, a.features, C, ids[base + tr], tr, s_geo, s_id, s_f);
    __syncthreads();
    const int nj = min(BLOCK, todo);
    for (int j = 0; !done && j < nj; ++j) {
      ++position;
      const float* G = s_geo + 6 * j;
      const float pw = gm::power(G[2], G[3], G[4], fx - G[0], fy - G[1]);
      const float alpha = gm::alpha_clamp(gm::alpha_raw(G[5], gm::fast_exp(-pw)));
      if (!gm::contributes(pw, alpha)) continue;
      const float tT = T * (1.0f - alpha);
      if (tT < gm::T_EPS) {
        done = true;
        continue;
      }
      const float w = alpha * T;
#pragma unroll
      for (int ch = 0; ch < CMAX; ++ch)
        if (ch < C) acc[ch] += w * s_f[j * C + ch];
      if (cnt < K) a.contributors[q * K + cnt] = s_id[j];
      ++cnt;
      T = tT;
      last = position;
    }
  }
  if (!inside) return;
#pragma unroll
  for (int ch = 0; ch < CMAX; ++ch)
    if (ch < C) a.out[q * C + ch] = acc[ch] + T * a.background[ch];
  a.opacity[q] = 1.0f - T;
  a.T_final[q] = T;
  a.last[q] = last;
  if (K > 0) a.num_contrib[q] = min(cnt, K);
  if (taken_total != nullptr && cnt > 0) atomicAdd(taken_total, static_cast<unsigned long long>(cnt));
}

__device__ inline float warp_sum(float v) {
#pragma unroll
  for (int off = 16; off > 0; off >>= 1) v += __shfl_down_sync(FULL_MASK, v, off);
  return v;
}

template <int CMAX>
__global__ void __launch_bounds__(BLOCK)
    k_render_backward(const BackwardArgs a, const Rec* recs, const int2* ranges,
                      const int32_t* ids, int tw) {
  extern __shared__ float smem[];
  float* s_geo = smem;
  int* s_id = reinterpret_cast<int*>(smem + 6 * BLOCK);
  float* s_f = smem + 7 * BLOCK;
  __shared__ int s_max_last;
  const int C = a.channels;
  const int px = blockIdx.x * TILE + threadIdx.x, py = blockIdx.y * TILE + threadIdx.y;
  const int tr = threadIdx.y * TILE + threadIdx.x;
  const bool inside = px < a.width && py < a.height;
  const int64_t q = static_cast<int64_t>(py) * a.width + px;
  const int2 range = ranges[blockIdx.y * tw + blockIdx.x];
  const float fx = static_cast<float>(px) + 0.5f, fy = static_cast<float>(py) + 0.5f;
  float gF[CMAX];
  float T = 1.0f, gO = 0.0f, bgdot = 0.0f;
  int last = 0;
#pragma unroll
  for (int ch = 0; ch < CMAX; ++ch) gF[ch] = 0.0f;
  if (inside) {
#pragma unroll
    for (int ch = 0; ch < CMAX; ++ch)
      if (ch < C) {
        gF[ch] = a.g_out[q * C + ch];
        bgdot += a.background[ch] * gF[ch];
      }
    T = a.T_final[q];
    gO = a.g_opacity[q];
    last = a.last[q];
  }
  float S = T * bgdot;  // gradient weight of everything behind (here: the background)
  if (tr == 0) s_max_last = 0;
  __syncthreads();
  atomicMax(&s_max_last, last);
  __syncthreads();
  const int todo_all = s_max_last;  // positions >= max(last) were taken by no pixel
  int position = todo_all;          // walks back to front
  for (int done_n = 0; done_n < todo_all; done_n += BLOCK) {
    __syncthreads();
    const int idx = range.x + todo_all - 1 - done_n - tr;
    if (idx >= range.x) load_batch(recs, a.features, C, ids[idx], tr, s_geo, s_id, s_f);
    __syncthreads();
    const int nj = min(BLOCK, todo_all - done_n);
    for (int j = 0; j < nj; ++j) {
      --position;
      const float* G = s_geo + 6 * j;
      const float dx = fx - G[0], dy = fy - G[1];
      const float pw = gm::power(G[2], G[3], G[4], dx, dy);
      const float Gv = gm::fast_exp(-pw);
      const float alpha = gm::alpha_clamp(gm::alpha_raw(G[5], Gv));
      const bool active = position < last && gm::contributes(pw, alpha);
      float v[6 + CMAX];
#pragma unroll
      for (int k = 0; k < 6 + CMAX; ++k) v[k] = 0.0f;
      if (active) {
        const float inv = 1.0f / (1.0f - alpha);
        const float Ti = T * inv;
        float fdot = gO;
#pragma unroll
        for (int ch = 0; ch < CMAX; ++ch)
          if (ch < C) fdot += s_f[j * C + ch] * gF[ch];
        const float dLda = gm::dl_dalpha(Ti, fdot, S, inv);
        const float w = alpha * Ti;
        T = Ti;
        S += w * fdot;
        float dLdo;
        const float dLdp = gm::alpha_vjp(G[5], Gv, dLda, &dLdo);
        gm::power_vjp(G[2], G[3], G[4], dx, dy, dLdp, &v[0], &v[1], &v[2], &v[3], &v[4]);
        v[5] = dLdo;
#pragma unroll
        for (int ch = 0; ch < CMAX; ++ch)
          if (ch < C) v[6 + ch] = w * gF[ch];
      }
      if (__ballot_sync(FULL_MASK, active) == 0) continue;  // uniform over the warp
#pragma unroll
      for (int k = 0; k < 6 + CMAX; ++k)
        if (k < 6 + C) v[k] = warp_sum(v[k]);
      if ((tr & 31) == 0) {
        const int64_t g = s_id[j];
        atomicAdd(a.g_means2d + 2 * g, v[0]);
        atomicAdd(a.g_means2d + 2 * g + 1, v[1]);
        atomicAdd(a.g_conics + 3 * g, v[2]);
        atomicAdd(a.g_conics + 3 * g + 1, v[3]);
        atomicAdd(a.g_conics + 3 * g + 2, v[4]);
        atomicAdd(a.g_opacities + g, v[5]);
#pragma unroll
        for (int ch = 0; ch < CMAX; ++ch)
          if (ch < C) atomicAdd(a.g_features + g * C + ch, v[6 + ch]);
      }
    }
  }
}

inline size_t render_smem(int C) { return sizeof(float) * BLOCK * (7 + C); }

template <int CMAX>
cudaError_t launch_forward(const ForwardArgs& a, const Rec* recs, const int2* ranges,
                           const int32_t* ids, int tw, int th, unsigned long long* taken,
                           cudaStream_t stream) {
  const size_t smem = render_smem(a.channels);
  if (smem > 48 * 1024) {
    const cudaError_t e = cudaFuncSetAttribute(
        k_render_forward<CMAX>, cudaFuncAttributeMaxDynamicSharedMemorySize, (int)smem);
    if (e != cudaSuccess) return e;
  }
  k_render_forward<CMAX><<<dim3(tw, th), dim3(TILE, TILE), smem, stream>>>(a, recs, ranges, ids,
                                                                           tw, taken);
  return cudaGetLastError();
}

template <int CMAX>
cudaError_t launch_backward(const BackwardArgs& a, const Rec* recs, const int2* ranges,
                            const int32_t* ids, int tw, int th, cudaStream_t stream) {
  const size_t smem = render_smem(a.channels);
  if (smem > 48 * 1024) {
    const cudaError_t e = cudaFuncSetAttribute(
        k_render_backward<CMAX>, cudaFuncAttributeMaxDynamicSharedMemorySize, (int)smem);
    if (e != cudaSuccess) return e;
  }
  k_render_backward<CMAX><<<dim3(tw, th), dim3(TILE, TILE), smem, stream>>>(a, recs, ranges,
                                                                            ids, tw);
  return cudaGetLastError();
}

}  // namespace

cudaError_t project_forward(const ProjectArgs& a, cudaStream_t stream) {
  if (a.n == 0) return cudaSuccess;
  k_project<<<blocks_for(a.n, 256), 256, 0, stream>>>(a);
  return cudaGetLastError();
}

cudaError_t project_backward(const ProjectGradArgs& a, cudaStream_t stream) {
  if (a.fwd.n == 0) return cudaSuccess;
  k_project_backward<<<blocks_for(a.fwd.n, 256), 256, 0, stream>>>(a);
  return cudaGetLastError();
}

ForwardState rasterize_forward(const ForwardArgs& a, AllocFn alloc, void* ctx,
                               cudaStream_t stream) {
  ForwardState st;
  auto fail = [&st](cudaError_t e) {
    st.error = e;
    return st;
  };
  if (a.channels < 1 || a.channels > kMaxChannels || a.width <= 0 || a.height <= 0 ||
      a.num_contributors < 0 || a.n < 0)
    return fail(cudaErrorInvalidValue);
  const int tw = (a.width + TILE - 1) / TILE, th = (a.height + TILE - 1) / TILE;
  const int nt = tw * th;
  const int64_t n = a.n;
  Rec* recs = static_cast<Rec*>(alloc(ctx, sizeof(Rec) * (n > 0 ? n : 1), kRecords));
  int2* ranges = static_cast<int2*>(alloc(ctx, sizeof(int2) * nt, kRanges));
  int64_t* touched = static_cast<int64_t*>(alloc(ctx, sizeof(int64_t) * (n > 0 ? n : 1), kScratch));
  int64_t* offsets = static_cast<int64_t*>(alloc(ctx, sizeof(int64_t) * (n > 0 ? n : 1), kScratch));
  int* d_bad = static_cast<int*>(alloc(ctx, 256, kScratch));
  unsigned long long* d_taken = reinterpret_cast<unsigned long long*>(a.taken);
  static_assert(sizeof(unsigned long long) == sizeof(int64_t), "atomicAdd on int64 counts");
  if (!recs || !ranges || !touched || !offsets || !d_bad) return fail(cudaErrorMemoryAllocation);
  cudaError_t e;
  if ((e = cudaMemsetAsync(d_bad, 0, 256, stream)) != cudaSuccess) return fail(e);
  if ((e = cudaMemsetAsync(ranges, 0, sizeof(int2) * nt, stream)) != cudaSuccess) return fail(e);
  if (a.taken && (e = cudaMemsetAsync(a.taken, 0, sizeof(int64_t), stream)) != cudaSuccess)
    return fail(e);
  if (a.num_contributors > 0 &&
      (e = cudaMemsetAsync(a.contributors, 0xff,
                           sizeof(int64_t) * static_cast<size_t>(a.width) * a.height *
                               a.num_contributors,
                           stream)) != cudaSuccess)  // all bits set: int64 -1
    return fail(e);
  int64_t P = 0;
  int bad = 0;
  if (n > 0) {
    k_prepare<<<blocks_for(n, 256), 256, 0, stream>>>(a, recs, touched, d_bad);
    size_t temp_bytes = 0;
    if ((e = cub::DeviceScan::InclusiveSum(nullptr, temp_bytes, touched, offsets, (int)n,
                                           stream)) != cudaSuccess)
      return fail(e);
    void* temp = alloc(ctx, temp_bytes > 0 ? temp_bytes : 1, kScratch);
    if (!temp) return fail(cudaErrorMemoryAllocation);
    if ((e = cub::DeviceScan::InclusiveSum(temp, temp_bytes, touched, offsets, (int)n,
                                           stream)) != cudaSuccess)
      return fail(e);
    if ((e = cudaMemcpyAsync(&P, offsets + n - 1, sizeof(P), cudaMemcpyDeviceToHost, stream)) !=
        cudaSuccess)
      return fail(e);
  }
  if ((e = cudaMemcpyAsync(&bad, d_bad, sizeof(bad), cudaMemcpyDeviceToHost, stream)) !=
      cudaSuccess)
    return fail(e);
  if ((e = cudaStreamSynchronize(stream)) != cudaSuccess) return fail(e);
  st.bad_inputs = bad;
  st.records = reinterpret_cast<const int32_t*>(recs);
  st.ranges = reinterpret_cast<const int32_t*>(ranges);
  st.num_pairs = P;
  if (bad) return st;
  if (P >= INT32_MAX) return fail(cudaErrorInvalidValue);
  int32_t* ids = static_cast<int32_t*>(alloc(ctx, sizeof(int32_t) * (P > 0 ? P : 1), kPairIds));
  if (!ids) return fail(cudaErrorMemoryAllocation);
  st.pair_ids = ids;
  if (P > 0) {
    uint64_t* keys_in = static_cast<uint64_t*>(alloc(ctx, sizeof(uint64_t) * P, kScratch));
    uint64_t* keys_out = static_cast<uint64_t*>(alloc(ctx, sizeof(uint64_t) * P, kScratch));
    int32_t* vals_in = static_cast<int32_t*>(alloc(ctx, sizeof(int32_t) * P, kScratch));
    if (!keys_in || !keys_out || !vals_in) return fail(cudaErrorMemoryAllocation);
    k_duplicate<<<blocks_for(n, 256), 256, 0, stream>>>(a, recs, offsets, keys_in, vals_in, tw);
    int tile_bits = 1;
    while ((1 << tile_bits) < nt) ++tile_bits;
    size_t temp_bytes = 0;
    if ((e = cub::DeviceRadixSort::SortPairs(nullptr, temp_bytes, keys_in, keys_out, vals_in, ids,
                                             (int)P, 0, 32 + tile_bits, stream)) != cudaSuccess)
      return fail(e);
    void* temp = alloc(ctx, temp_bytes > 0 ? temp_bytes : 1, kScratch);
    if (!temp) return fail(cudaErrorMemoryAllocation);
    if ((e = cub::DeviceRadixSort::SortPairs(temp, temp_bytes, keys_in, keys_out, vals_in, ids,
                                             (int)P, 0, 32 + tile_bits, stream)) != cudaSuccess)
      return fail(e);
    k_ranges<<<blocks_for(P, 256), 256, 0, stream>>>(keys_out, P, ranges);
  }
  const int C = a.channels;
  e = C <= 4    ? launch_forward<4>(a, recs, ranges, ids, tw, th, d_taken, stream)
      : C <= 8  ? launch_forward<8>(a, recs, ranges, ids, tw, th, d_taken, stream)
      : C <= 16 ? launch_forward<16>(a, recs, ranges, ids, tw, th, d_taken, stream)
                : launch_forward<kMaxChannels>(a, recs, ranges, ids, tw, th, d_taken, stream);
  if (e != cudaSuccess) return fail(e);
  return st;
}

cudaError_t rasterize_backward(const BackwardArgs& a, const ForwardState& st,
                               cudaStream_t stream) {
  if (a.channels < 1 || a.channels > kMaxChannels) return cudaErrorInvalidValue;
  if (a.n == 0 || st.num_pairs == 0) return cudaSuccess;
  const int tw = (a.width + TILE - 1) / TILE, th = (a.height + TILE - 1) / TILE;
  const Rec* recs = reinterpret_cast<const Rec*>(st.records);
  const int2* ranges = reinterpret_cast<const int2*>(st.ranges);
  const int C = a.channels;
  return C <= 4    ? launch_backward<4>(a, recs, ranges, st.pair_ids, tw, th, stream)
         : C <= 8  ? launch_backward<8>(a, recs, ranges, st.pair_ids, tw, th, stream)
         : C <= 16 ? launch_backward<16>(a, recs, ranges, st.pair_ids, tw, th, stream)
                   : launch_backward<kMaxChannels>(a, recs, ranges, st.pair_ids, tw, th, stream);
}

}  // namespace hlc_cuda
