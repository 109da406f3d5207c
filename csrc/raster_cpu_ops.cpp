// CPU (OpenMP) backend of the differentiable Gaussian rasterizer (docs/eogs.md section 3.2, the
// 3DGS tile rasterizer): parallel binning into 16 x 16 tiles (front to back by decreasing
// altitude), forward front to back with early termination, per-pixel contributor lists, and the
// 3DGS backward back to front. This file is the ATen glue: input checks, output tensors, phase
// timing and the op registration; the torch-free kernels are raster_cpu_*.cpp behind
// raster_cpu.h.
//
// Ops (namespace hlc_raster, loaded with torch.ops.load_library by methods/native/build.py):
//   project(means, log_scales, quats, A, b, width, height) / project_backward(<same>,
//           grad_means2d, grad_conics, grad_altitude): the affine projection and its VJP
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

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <vector>

#include "raster_cpu.h"

namespace {

using namespace hlc_raster_cpu;

int threads() { return std::max(1, at::get_num_threads()); }

// Wall-clock milliseconds of the last call's phases: binning, forward tiles, backward (for
// benchmarks; not synchronised across concurrent calls).
double g_phase_ms[3] = {0.0, 0.0, 0.0};
double now_ms() {
  return std::chrono::duration<double, std::milli>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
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
  const GaussianInputs in{means.data_ptr<float>(), conics.data_ptr<float>(),
                          opac.data_ptr<float>(),  feats.data_ptr<float>(),
                          alt.data_ptr<float>(),   means.size(0),
                          static_cast<int>(feats.size(1))};
  const int tw = (W + TILE - 1) / TILE, th = (H + TILE - 1) / TILE, nt = tw * th;
  Ranking rk;
  const int bad = gaussian_records(in, W, H, nth, rk);
  for (int i = 0; i < 5; ++i)
    TORCH_CHECK(!(bad & (1 << i)), "rasterize: ", kInputNames[i], " has non-finite values");
  const int64_t M = sort_front_to_back(rk);
  Binning out;
  out.recs = at::empty({M, 10}, at::kInt);
  out.order = at::empty({M}, at::kInt);
  out.feats = at::empty({M, in.C}, at::kFloat);
  out.offsets = at::empty({nt + 1}, at::kInt);
  Rec* recs = reinterpret_cast<Rec*>(out.recs.data_ptr<int32_t>());
  int32_t* off = out.offsets.data_ptr<int32_t>();
  const int64_t run = gather_ranked(in, W, H, nth, rk, recs, out.order.data_ptr<int32_t>(),
                                    out.feats.data_ptr<float>(), off);
  TORCH_CHECK(run < INT32_MAX, "rasterize: more than 2^31 (Gaussian, tile) pairs");
  off[nt] = static_cast<int32_t>(run);
  out.ids = at::empty({run}, at::kInt);
  scatter_tile_lists(rk, W, H, recs, out.ids.data_ptr<int32_t>());
  return out;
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
  ForwardArgs a;
  a.W = W, a.H = H, a.C = C, a.K = K, a.nth = nth;
  a.recs = reinterpret_cast<const Rec*>(bn.recs.data_ptr<int32_t>());
  a.feats = bn.feats.data_ptr<float>();
  a.order = bn.order.data_ptr<int32_t>();
  a.off = bn.offsets.data_ptr<int32_t>();
  a.ids = bn.ids.data_ptr<int32_t>();
  a.bg = bg.data_ptr<float>();
  a.altitude = alt.data_ptr<float>();
  a.out = out.data_ptr<float>();
  a.opacity = opacity.data_ptr<float>();
  a.T_final = Tf.data_ptr<float>();
  a.last = last.data_ptr<int32_t>();
  a.contrib = with_ids ? contrib.data_ptr<int64_t>() : nullptr;
  a.ncontrib = K > 0 ? ncontrib.data_ptr<int32_t>() : nullptr;
  a.ntaken = K > 0 ? ntaken.data_ptr<int32_t>() : nullptr;
  a.l_alpha = K > 0 ? calpha.data_ptr<float>() : nullptr;
  a.l_omega = K > 0 ? comega.data_ptr<float>() : nullptr;
  a.l_h = K > 0 ? ch.data_ptr<float>() : nullptr;
  a.l_count = K > 0 ? lcount.data_ptr<int64_t>() : nullptr;
  const int64_t taken = forward_tiles(a);
  g_phase_ms[1] = now_ms() - t0;
  auto stats = at::empty({2}, at::kLong);
  stats.data_ptr<int64_t>()[0] = taken;
  stats.data_ptr<int64_t>()[1] = static_cast<int64_t>(bn.ids.size(0));
  return {out, opacity, Tf, last, contrib, ncontrib, calpha, comega, ch, lcount, ntaken, stats,
          bn.recs, bn.order, bn.feats, bn.offsets, bn.ids};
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
  const int64_t M = recs_t.size(0);
  auto gm_ = at::zeros({n, 2}, at::kFloat);
  auto gc_ = at::zeros({n, 3}, at::kFloat);
  auto go_ = at::zeros({n}, at::kFloat);
  auto gf_ = at::zeros({n, C}, at::kFloat);
  auto ga_ = at::zeros({n}, at::kFloat);
  if (M == 0) return {gm_, gc_, go_, gf_, ga_};
  const double t0 = now_ms();
  BackwardArgs a;
  a.W = W, a.H = H, a.C = C, a.K = K, a.nth = threads(), a.M = M;
  a.recs = reinterpret_cast<const Rec*>(recs_t.data_ptr<int32_t>());
  a.order = order_t.data_ptr<int32_t>();
  a.off = offsets_t.data_ptr<int32_t>();
  a.ids = ids_t.data_ptr<int32_t>();
  a.feats = feats_t.data_ptr<float>();
  a.T_final = Tf_t.data_ptr<float>();
  a.last = last_t.data_ptr<int32_t>();
  a.g_out = gout_t.data_ptr<float>();
  a.g_opacity = gop_t.data_ptr<float>();
  a.bg = bg_t.data_ptr<float>();
  a.ntaken = listed ? ntaken_t.data_ptr<int32_t>() : &kNone;
  a.g_omega = listed ? gw_t.data_ptr<float>() : &kZero;
  a.g_h = listed ? gh_t.data_ptr<float>() : &kZero;
  a.g_means = gm_.data_ptr<float>();
  a.g_conics = gc_.data_ptr<float>();
  a.g_opacities = go_.data_ptr<float>();
  a.g_features = gf_.data_ptr<float>();
  a.g_altitude = ga_.data_ptr<float>();
  backward_tiles(a);
  g_phase_ms[2] = now_ms() - t0;
  return {gm_, gc_, go_, gf_, ga_};
}

void check_cw(const at::Tensor& x, const char* name, int64_t dim) {
  TORCH_CHECK(x.device().is_cpu() && x.scalar_type() == at::kFloat && x.is_contiguous() &&
                  x.dim() == dim,
              "contributor_weights(cpu): ", name, " must be a contiguous float32 CPU tensor with ",
              dim, " dimensions");
}

ContributorIds contributor_ids(const at::Tensor& ids_t) {
  const bool i64 = ids_t.scalar_type() == at::kLong;
  return {i64 ? ids_t.data_ptr<int64_t>() : nullptr, i64 ? nullptr : ids_t.data_ptr<int32_t>()};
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
  const int64_t N = means.size(0);
  auto A = at::empty({K, H, W}, at::kFloat), T = at::empty({K, H, W}, at::kFloat);
  auto Om = at::empty({K, H, W}, at::kFloat), Hh = at::empty({K, H, W}, at::kFloat);
  auto pk_t = at::empty({N, CW_REC}, at::kFloat);
  float* pk = pk_t.data_ptr<float>();
  pack_weight_records(N, means.data_ptr<float>(), conics.data_ptr<float>(),
                      opac.data_ptr<float>(), alt.data_ptr<float>(), pk, threads());
  const int bad = contrib_weights(contributor_ids(ids_t), H, W, K, N, pk, A.data_ptr<float>(),
                                  T.data_ptr<float>(), Om.data_ptr<float>(),
                                  Hh.data_ptr<float>(), threads());
  TORCH_CHECK(!bad, "contributor_weights: contributors holds ids >= N = ", N);
  return {A, T, Om, Hh, pk_t};
}

// Returns [grad_means2d [N,2], grad_conics [N,3], grad_opacities [N], grad_altitude [N]].
std::vector<at::Tensor> contrib_weights_backward(const at::Tensor& ids_t, const at::Tensor& pk_t,
                                                 const at::Tensor& A_t,
                                                 const at::Tensor& T_t, const at::Tensor& g_alpha,
                                                 const at::Tensor& g_T, const at::Tensor& g_omega,
                                                 const at::Tensor& g_h) {
  const int H = static_cast<int>(ids_t.size(0)), W = static_cast<int>(ids_t.size(1));
  const int K = static_cast<int>(ids_t.size(2));
  const int64_t N = pk_t.size(0);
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
  contrib_weights_grad(contributor_ids(ids_t), H, W, K, N, pk_t.data_ptr<float>(),
                       A_t.data_ptr<float>(), T_t.data_ptr<float>(), gv, gm_.data_ptr<float>(),
                       gc_.data_ptr<float>(), go_.data_ptr<float>(), gh_.data_ptr<float>(),
                       threads());
  return {gm_, gc_, go_, gh_};
}

ProjectInputs project_inputs(const at::Tensor& means, const at::Tensor& log_scales,
                             const at::Tensor& quats, const at::Tensor& A, const at::Tensor& b,
                             int64_t width, int64_t height) {
  const char* what[] = {"means", "log_scales", "quats", "A", "b"};
  const at::Tensor* ts[] = {&means, &log_scales, &quats, &A, &b};
  const int64_t cols[] = {3, 3, 4, 3, -1};
  const int64_t N = means.size(0);
  for (int i = 0; i < 5; ++i) {
    const at::Tensor& t = *ts[i];
    TORCH_CHECK(t.device().is_cpu() && t.scalar_type() == at::kFloat && t.is_contiguous(),
                "project_gaussians(cpu): ", what[i], " must be contiguous float32 on the CPU");
    if (cols[i] > 0)
      TORCH_CHECK(t.dim() == 2 && t.size(1) == cols[i] && t.size(0) == (i == 3 ? 3 : N),
                  "project_gaussians(cpu): ", what[i], " has the wrong shape");
  }
  TORCH_CHECK(b.dim() == 1 && b.size(0) == 3, "project_gaussians(cpu): b must have shape [3]");
  TORCH_CHECK(width > 0 && height > 0, "project_gaussians(cpu): bad width/height");
  return {means.data_ptr<float>(), log_scales.data_ptr<float>(), quats.data_ptr<float>(),
          A.data_ptr<float>(),     b.data_ptr<float>(),          N,
          static_cast<int>(width), static_cast<int>(height)};
}

// Returns [means2d [N,2], conics [N,3], altitude [N], radii [N] int32].
std::vector<at::Tensor> project(const at::Tensor& means, const at::Tensor& log_scales,
                                const at::Tensor& quats, const at::Tensor& A, const at::Tensor& b,
                                int64_t width, int64_t height) {
  const ProjectInputs in = project_inputs(means, log_scales, quats, A, b, width, height);
  auto means2d = at::empty({in.N, 2}, at::kFloat), conics = at::empty({in.N, 3}, at::kFloat);
  auto altitude = at::empty({in.N}, at::kFloat), radii = at::empty({in.N}, at::kInt);
  project_forward(in, means2d.data_ptr<float>(), conics.data_ptr<float>(),
                  altitude.data_ptr<float>(), radii.data_ptr<int32_t>(), threads());
  return {means2d, conics, altitude, radii};
}

// Returns [grad_means [N,3], grad_log_scales [N,3], grad_quats [N,4]].
std::vector<at::Tensor> project_backward_op(const at::Tensor& means, const at::Tensor& log_scales,
                                            const at::Tensor& quats, const at::Tensor& A,
                                            const at::Tensor& b, int64_t width, int64_t height,
                                            const at::Tensor& g_means2d,
                                            const at::Tensor& g_conics,
                                            const at::Tensor& g_altitude) {
  const ProjectInputs in = project_inputs(means, log_scales, quats, A, b, width, height);
  const at::Tensor* gs[] = {&g_means2d, &g_conics, &g_altitude};
  const int64_t cols[] = {2, 3, 0};
  for (int i = 0; i < 3; ++i) {
    const at::Tensor& g = *gs[i];
    TORCH_CHECK(g.device().is_cpu() && g.scalar_type() == at::kFloat && g.is_contiguous() &&
                    g.size(0) == in.N && (cols[i] ? g.dim() == 2 && g.size(1) == cols[i]
                                                  : g.dim() == 1),
                "project_gaussians(cpu): gradient ", i, " must be contiguous float32 of the "
                "output's shape");
  }
  auto g_means = at::empty({in.N, 3}, at::kFloat), g_ls = at::empty({in.N, 3}, at::kFloat);
  auto g_quats = at::empty({in.N, 4}, at::kFloat);
  project_backward(in, g_means2d.data_ptr<float>(), g_conics.data_ptr<float>(),
                   g_altitude.data_ptr<float>(), g_means.data_ptr<float>(),
                   g_ls.data_ptr<float>(), g_quats.data_ptr<float>(), threads());
  return {g_means, g_ls, g_quats};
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
      "project(Tensor means, Tensor log_scales, Tensor quats, Tensor A, Tensor b, int width, "
      "int height) -> Tensor[]",
      &project);
  m.def(
      "project_backward(Tensor means, Tensor log_scales, Tensor quats, Tensor A, Tensor b, "
      "int width, int height, Tensor grad_means2d, Tensor grad_conics, Tensor grad_altitude) "
      "-> Tensor[]",
      &project_backward_op);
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
