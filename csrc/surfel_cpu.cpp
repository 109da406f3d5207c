// CPU (OpenMP) backend of the surfel (2-D Gaussian) rasterizer on the affine camera
// (methods/surfels/raster_torch.py states the rule; the per-pair math is surfel_math.h, shared
// with the CUDA kernels). The 3-D rasterizer's tile scheme: surfels sorted front to back by
// decreasing centre altitude (stable), binned into 16 x 16 tiles in rank order, each tile
// composited front to back with early termination (one OpenMP task per tile, static schedule),
// the backward back to front per pixel (transmittance recovered by division, 2DGS/3DGS style)
// into per-thread gradient buffers summed in thread order (bit-reproducible for a thread count).
//
// Ops (namespace hlc_surfel):
//   forward(center, binv, plane, normals, opacities, features, background, width, height,
//           depth_offset, depth_scale) -> out, opacity, altitude, normal, distortion, pairs,
//           and the state of the backward
//   backward(<state>, grad_out, grad_opacity, grad_altitude, grad_normal, grad_distortion,
//            background, depth_offset, depth_scale, N) -> grads of center, binv, plane, normals,
//           opacities, features
// Inputs float32, contiguous, CPU; methods/surfels/rasterizer.py checks shapes and values.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <omp.h>
#include <torch/library.h>

#include <algorithm>
#include <cstdint>
#include <numeric>
#include <vector>

#include "surfel_math.h"

namespace {

using gm::TILE;
constexpr int TP = TILE * TILE;
constexpr int REC = sf::REC;

int threads() { return std::max(1, at::get_num_threads()); }

void check(const at::Tensor& t, const char* name) {
  TORCH_CHECK(t.device().is_cpu() && t.scalar_type() == at::kFloat,
              "rasterize_surfels: ", name, " must be a float32 CPU tensor");
}

std::vector<at::Tensor> forward(const at::Tensor& center_, const at::Tensor& binv_,
                                const at::Tensor& plane_, const at::Tensor& normals_,
                                const at::Tensor& opac_, const at::Tensor& feats_,
                                const at::Tensor& bg_, int64_t W64, int64_t H64,
                                double depth_offset, double depth_scale) {
  for (auto* p : {&center_, &binv_, &plane_, &normals_, &opac_, &feats_, &bg_})
    check(*p, "every input");
  const at::Tensor center = center_.contiguous(), binv = binv_.contiguous(),
                   plane = plane_.contiguous(), normals = normals_.contiguous(),
                   opac = opac_.contiguous(), feats = feats_.contiguous(), bg = bg_.contiguous();
  const int W = static_cast<int>(W64), H = static_cast<int>(H64);
  const int64_t N = center.size(0);
  const int C = static_cast<int>(feats.size(1));
  const int nth = threads();
  const float off_d = static_cast<float>(depth_offset), sc_d = static_cast<float>(depth_scale);
  const float *c = center.data_ptr<float>(), *bi = binv.data_ptr<float>(),
              *pl = plane.data_ptr<float>(), *nr = normals.data_ptr<float>(),
              *op = opac.data_ptr<float>(), *f = feats.data_ptr<float>(),
              *bgp = bg.data_ptr<float>();

  // 1. records and boxes in id order; 2. the surfels that touch a pixel, front to back
  std::vector<float> rec_id(static_cast<size_t>(N) * REC);
  std::vector<int32_t> box_id(static_cast<size_t>(N) * 4);
  std::vector<uint8_t> valid(N);
#pragma omp parallel for num_threads(nth) schedule(static)
  for (int64_t g = 0; g < N; ++g) {
    float* r = rec_id.data() + g * REC;
    r[0] = c[2 * g], r[1] = c[2 * g + 1];
    for (int k = 0; k < 4; ++k) r[2 + k] = bi[4 * g + k];
    for (int k = 0; k < 3; ++k) r[6 + k] = pl[3 * g + k];
    r[9] = op[g];
    int32_t* bx = box_id.data() + g * 4;
    valid[g] = sf::box(r, W, H, &bx[0], &bx[1], &bx[2], &bx[3]);
  }
  std::vector<int32_t> ord;
  ord.reserve(N);
  for (int64_t g = 0; g < N; ++g)
    if (valid[g]) ord.push_back(static_cast<int32_t>(g));
  std::vector<uint32_t> key(N);
  for (int64_t g = 0; g < N; ++g) key[g] = gm::altitude_key(pl[3 * g]);
  std::stable_sort(ord.begin(), ord.end(), [&](int32_t a, int32_t b) { return key[a] < key[b]; });
  const int64_t M = static_cast<int64_t>(ord.size());

  // 3. rank-order records, normals, features; 4. tile lists of ranks, in rank order
  auto fo = at::TensorOptions().dtype(at::kFloat);
  auto io = at::TensorOptions().dtype(at::kInt);
  at::Tensor recs = at::empty({M, REC}, fo), order = at::empty({M}, io),
             nrm_s = at::empty({M, 3}, fo), feat_s = at::empty({M, C}, fo);
  float *R = recs.data_ptr<float>(), *NS = nrm_s.data_ptr<float>(), *FS = feat_s.data_ptr<float>();
  int32_t* O = order.data_ptr<int32_t>();
  const int tw = (W + TILE - 1) / TILE, th = (H + TILE - 1) / TILE, nt = tw * th;
  at::Tensor offs = at::zeros({nt + 1}, io);
  int32_t* toff = offs.data_ptr<int32_t>();
  for (int64_t k = 0; k < M; ++k) {
    const int64_t g = ord[k];
    O[k] = static_cast<int32_t>(g);
    std::copy_n(rec_id.data() + g * REC, REC, R + k * REC);
    std::copy_n(nr + 3 * g, 3, NS + 3 * k);
    std::copy_n(f + g * C, C, FS + k * C);
    const int32_t* bx = box_id.data() + g * 4;
    for (int ty = bx[2] / TILE; ty <= bx[3] / TILE; ++ty)
      for (int tx = bx[0] / TILE; tx <= bx[1] / TILE; ++tx) ++toff[ty * tw + tx + 1];
  }
  for (int t = 0; t < nt; ++t) toff[t + 1] += toff[t];
  at::Tensor ids = at::empty({toff[nt]}, io);
  int32_t* I = ids.data_ptr<int32_t>();
  {
    std::vector<int32_t> fill(toff, toff + nt);
    for (int64_t k = 0; k < M; ++k) {
      const int32_t* bx = box_id.data() + static_cast<int64_t>(ord[k]) * 4;
      for (int ty = bx[2] / TILE; ty <= bx[3] / TILE; ++ty)
        for (int tx = bx[0] / TILE; tx <= bx[1] / TILE; ++tx)
          I[fill[ty * tw + tx]++] = static_cast<int32_t>(k);
    }
  }

  // 5. forward per tile, per pixel front to back
  at::Tensor out = at::empty({H, W, C}, fo), opacity = at::empty({H, W}, fo),
             alt = at::empty({H, W}, fo), normal = at::empty({H, W, 3}, fo),
             dist = at::empty({H, W}, fo), T_final = at::empty({H, W}, fo),
             M1s = at::empty({H, W}, fo), M2s = at::empty({H, W}, fo),
             last = at::empty({H, W}, io);
  float *po = out.data_ptr<float>(), *pop = opacity.data_ptr<float>(),
        *pa = alt.data_ptr<float>(), *pn = normal.data_ptr<float>(),
        *pd = dist.data_ptr<float>(), *pT = T_final.data_ptr<float>(),
        *pM1 = M1s.data_ptr<float>(), *pM2 = M2s.data_ptr<float>();
  int32_t* pl_last = last.data_ptr<int32_t>();
  int64_t pairs = 0;
#pragma omp parallel for num_threads(nth) schedule(static) reduction(+ : pairs)
  for (int tile = 0; tile < nt; ++tile) {
    const int X0 = (tile % tw) * TILE, Y0 = (tile / tw) * TILE;
    const int32_t b = toff[tile], e = toff[tile + 1];
    std::vector<float> acc(C);
    for (int y = Y0; y < std::min(Y0 + TILE, H); ++y)
      for (int x = X0; x < std::min(X0 + TILE, W); ++x) {
        const float px = x + 0.5f, py = y + 0.5f;
        float T = 1.0f, A = 0.0f, M1 = 0.0f, M2 = 0.0f, D = 0.0f, Dist = 0.0f;
        float n3[3] = {0.0f, 0.0f, 0.0f};
        std::fill(acc.begin(), acc.end(), 0.0f);
        int32_t j = b;
        for (; j < e; ++j) {
          const int32_t k = I[j];
          sf::Pair q;
          if (!sf::eval(R + static_cast<int64_t>(k) * REC, px, py, q)) continue;
          const float test_T = T * (1.0f - q.alpha);
          if (test_T < gm::T_EPS) break;
          const float w = q.alpha * T;
          const float m = (q.alt - off_d) * sc_d;
          Dist += w * (m * m * A + M2 - 2.0f * m * M1);
          A += w;
          M1 += w * m;
          M2 += w * m * m;
          D += w * q.alt;
          for (int ch = 0; ch < 3; ++ch) n3[ch] += w * NS[3 * k + ch];
          for (int ch = 0; ch < C; ++ch) acc[ch] += w * FS[static_cast<int64_t>(k) * C + ch];
          T = test_T;
          ++pairs;
        }
        const int64_t p = static_cast<int64_t>(y) * W + x;
        for (int ch = 0; ch < C; ++ch) po[p * C + ch] = acc[ch] + T * bgp[ch];
        pop[p] = A;
        pa[p] = D;
        for (int ch = 0; ch < 3; ++ch) pn[3 * p + ch] = n3[ch];
        pd[p] = Dist;
        pT[p] = T;
        pM1[p] = M1;
        pM2[p] = M2;
        pl_last[p] = j - b;
      }
  }
  at::Tensor stats = at::full({1}, pairs, at::TensorOptions().dtype(at::kLong));
  return {out, opacity, alt, normal, dist, stats, recs, order, nrm_s, feat_s, offs, ids,
          T_final, last, M1s, M2s};
}

std::vector<at::Tensor> backward(const at::Tensor& recs, const at::Tensor& order,
                                 const at::Tensor& nrm_s, const at::Tensor& feat_s,
                                 const at::Tensor& offs, const at::Tensor& ids,
                                 const at::Tensor& T_final, const at::Tensor& last,
                                 const at::Tensor& M0s, const at::Tensor& M1s,
                                 const at::Tensor& M2s, const at::Tensor& g_out_, const at::Tensor& g_op_,
                                 const at::Tensor& g_alt_, const at::Tensor& g_nrm_,
                                 const at::Tensor& g_dist_, const at::Tensor& bg_,
                                 double depth_offset, double depth_scale, int64_t N) {
  const at::Tensor g_out = g_out_.contiguous(), g_op = g_op_.contiguous(),
                   g_alt = g_alt_.contiguous(), g_nrm = g_nrm_.contiguous(),
                   g_dist = g_dist_.contiguous(), bg = bg_.contiguous();
  const int H = static_cast<int>(T_final.size(0)), W = static_cast<int>(T_final.size(1));
  const int64_t M = recs.size(0);
  const int C = static_cast<int>(feat_s.size(1));
  const int nth = threads();
  const int NG = REC + 3 + C;  // per-rank gradient: record, normal, features
  const float off_d = static_cast<float>(depth_offset), sc_d = static_cast<float>(depth_scale);
  const float *R = recs.data_ptr<float>(), *NS = nrm_s.data_ptr<float>(),
              *FS = feat_s.data_ptr<float>(), *pT = T_final.data_ptr<float>(),
              *pM0 = M0s.data_ptr<float>(), *pM1 = M1s.data_ptr<float>(),
              *pM2 = M2s.data_ptr<float>(), *gO = g_out.data_ptr<float>(), *gA = g_op.data_ptr<float>(),
              *gD = g_alt.data_ptr<float>(), *gN = g_nrm.data_ptr<float>(),
              *gX = g_dist.data_ptr<float>(), *bgp = bg.data_ptr<float>();
  const int32_t *toff = offs.data_ptr<int32_t>(), *I = ids.data_ptr<int32_t>(),
                *pl_last = last.data_ptr<int32_t>(), *O = order.data_ptr<int32_t>();
  const int tw = (W + TILE - 1) / TILE, th = (H + TILE - 1) / TILE, nt = tw * th;
  std::vector<float> buf(static_cast<size_t>(nth) * M * NG, 0.0f);
#pragma omp parallel num_threads(nth)
  {
    float* G = buf.data() + static_cast<size_t>(omp_get_thread_num()) * M * NG;
    std::vector<float> gc(C);
#pragma omp for schedule(static)
    for (int tile = 0; tile < nt; ++tile) {
      const int X0 = (tile % tw) * TILE, Y0 = (tile / tw) * TILE;
      const int32_t b = toff[tile];
      for (int y = Y0; y < std::min(Y0 + TILE, H); ++y)
        for (int x = X0; x < std::min(X0 + TILE, W); ++x) {
          const int64_t p = static_cast<int64_t>(y) * W + x;
          const float px = x + 0.5f, py = y + 0.5f;
          const float TN = pT[p], Atot = pM0[p], M1 = pM1[p], M2 = pM2[p];
          const float ga = gA[p], gd = gD[p], gx = gX[p];
          const float gn[3] = {gN[3 * p], gN[3 * p + 1], gN[3 * p + 2]};
          float gbg = 0.0f;
          for (int ch = 0; ch < C; ++ch) {
            gc[ch] = gO[p * C + ch];
            gbg += gc[ch] * bgp[ch];
          }
          float Rsum = TN * gbg, T = TN;
          for (int32_t j = b + pl_last[p] - 1; j >= b; --j) {
            const int32_t k = I[j];
            const float* r = R + static_cast<int64_t>(k) * REC;
            sf::Pair q;
            if (!sf::eval(r, px, py, q)) continue;
            T = T / (1.0f - q.alpha);
            const float w = q.alpha * T;
            const float m = (q.alt - off_d) * sc_d;
            float* g = G + static_cast<int64_t>(k) * NG;
            float gw = ga + gd * q.alt + gx * (m * m * Atot - 2.0f * m * M1 + M2);
            for (int ch = 0; ch < 3; ++ch) {
              gw += gn[ch] * NS[3 * k + ch];
              g[REC + ch] += gn[ch] * w;
            }
            for (int ch = 0; ch < C; ++ch) {
              gw += gc[ch] * FS[static_cast<int64_t>(k) * C + ch];
              g[REC + 3 + ch] += gc[ch] * w;
            }
            const float g_alpha = T * gw - Rsum / (1.0f - q.alpha);
            const float g_altitude = gd * w + gx * 2.0f * w * (m * Atot - M1) * sc_d;
            Rsum += gw * w;
            sf::eval_vjp(r, q, g_alpha, g_altitude, g);
          }
        }
    }
  }
  // sum the thread buffers in thread order, scatter rank -> id
  auto fo = at::TensorOptions().dtype(at::kFloat);
  at::Tensor g_center = at::zeros({N, 2}, fo), g_binv = at::zeros({N, 4}, fo),
             g_plane = at::zeros({N, 3}, fo), g_normals = at::zeros({N, 3}, fo),
             g_opac = at::zeros({N}, fo), g_feats = at::zeros({N, C}, fo);
  float *pc = g_center.data_ptr<float>(), *pb = g_binv.data_ptr<float>(),
        *pp = g_plane.data_ptr<float>(), *pn = g_normals.data_ptr<float>(),
        *po = g_opac.data_ptr<float>(), *pf = g_feats.data_ptr<float>();
#pragma omp parallel for num_threads(nth) schedule(static)
  for (int64_t k = 0; k < M; ++k) {
    float s[64 + REC + 3];
    std::vector<float> big;
    float* acc = s;
    if (NG > 64 + REC + 3) {
      big.assign(NG, 0.0f);
      acc = big.data();
    }
    std::fill(acc, acc + NG, 0.0f);
    for (int t = 0; t < nth; ++t) {
      const float* G = buf.data() + (static_cast<size_t>(t) * M + k) * NG;
      for (int i = 0; i < NG; ++i) acc[i] += G[i];
    }
    const int64_t g = O[k];
    pc[2 * g] = acc[0], pc[2 * g + 1] = acc[1];
    for (int i = 0; i < 4; ++i) pb[4 * g + i] = acc[2 + i];
    for (int i = 0; i < 3; ++i) pp[3 * g + i] = acc[6 + i];
    po[g] = acc[9];
    for (int i = 0; i < 3; ++i) pn[3 * g + i] = acc[REC + i];
    for (int i = 0; i < C; ++i) pf[g * C + i] = acc[REC + 3 + i];
  }
  return {g_center, g_binv, g_plane, g_normals, g_opac, g_feats};
}

}  // namespace

TORCH_LIBRARY(hlc_surfel, m) {
  m.def(
      "forward(Tensor center, Tensor binv, Tensor plane, Tensor normals, Tensor opacities, "
      "Tensor features, Tensor background, int width, int height, float depth_offset, "
      "float depth_scale) -> Tensor[]",
      &forward);
  m.def(
      "backward(Tensor recs, Tensor order, Tensor normals_sorted, Tensor features_sorted, "
      "Tensor offsets, Tensor ids, Tensor T_final, Tensor last, Tensor M0, Tensor M1, Tensor M2, "
      "Tensor grad_out, Tensor grad_opacity, Tensor grad_altitude, Tensor grad_normal, "
      "Tensor grad_distortion, Tensor background, float depth_offset, float depth_scale, "
      "int N) -> Tensor[]",
      &backward);
}
