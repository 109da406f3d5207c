// Torch glue of the CUDA rasterizer: TORCH_LIBRARY ops (namespace hlc_raster_cuda) around the
// torch-free host API of raster_cuda.h. Device memory comes from torch's caching allocator; the
// buffers the backward pass needs go back to Python as tensors (saved by the autograd Function in
// methods/native/raster_ops.py).
#include <ATen/ATen.h>
#include <c10/cuda/CUDAGuard.h>
#include <c10/cuda/CUDAStream.h>
#include <torch/library.h>

#include <vector>

#include "raster_cuda.h"

namespace {

struct Buffers {
  at::Device device;
  std::vector<at::Tensor> kept[3];  // by BufferTag (records, ranges, pair ids)
  std::vector<at::Tensor> scratch;
};

void* alloc_buffer(void* ctx, size_t bytes, int tag) {
  auto* b = static_cast<Buffers*>(ctx);
  at::Tensor t = at::empty({static_cast<int64_t>(bytes)},
                           at::TensorOptions().dtype(at::kByte).device(b->device));
  (tag < hlc_cuda::kScratch ? b->kept[tag] : b->scratch).push_back(t);
  return t.data_ptr();
}

void check(const at::Tensor& x, const char* name, int64_t dim) {
  TORCH_CHECK(x.is_cuda(), "rasterize(cuda): ", name, " must be a CUDA tensor");
  TORCH_CHECK(x.scalar_type() == at::kFloat, "rasterize(cuda): ", name, " must be float32");
  TORCH_CHECK(x.is_contiguous(), "rasterize(cuda): ", name, " must be contiguous");
  TORCH_CHECK(x.dim() == dim, "rasterize(cuda): ", name, " must have ", dim, " dimensions");
}

void check_cuda(cudaError_t e, const char* what) {
  TORCH_CHECK(e == cudaSuccess, "rasterize(cuda): ", what, " failed: ", cudaGetErrorString(e));
}

const char* kInputNames[] = {"means2d", "conics", "opacities", "features", "altitude"};

std::vector<at::Tensor> project(const at::Tensor& means, const at::Tensor& log_scales,
                                const at::Tensor& quats, const at::Tensor& A, const at::Tensor& b,
                                int64_t width, int64_t height) {
  check(means, "means", 2);
  check(log_scales, "log_scales", 2);
  check(quats, "quats", 2);
  check(A, "A", 2);
  check(b, "b", 1);
  const c10::cuda::CUDAGuard guard(means.device());
  const int64_t n = means.size(0);
  auto opt = means.options();
  auto means2d = at::empty({n, 2}, opt), conics = at::empty({n, 3}, opt);
  auto altitude = at::empty({n}, opt), radii = at::empty({n}, opt.dtype(at::kInt));
  hlc_cuda::ProjectArgs a;
  a.n = static_cast<int>(n);
  a.width = static_cast<int>(width);
  a.height = static_cast<int>(height);
  a.means = means.data_ptr<float>();
  a.log_scales = log_scales.data_ptr<float>();
  a.quats = quats.data_ptr<float>();
  a.A = A.data_ptr<float>();
  a.b = b.data_ptr<float>();
  a.means2d = means2d.data_ptr<float>();
  a.conics = conics.data_ptr<float>();
  a.altitude = altitude.data_ptr<float>();
  a.radii = radii.data_ptr<int32_t>();
  check_cuda(hlc_cuda::project_forward(a, c10::cuda::getCurrentCUDAStream()), "projection");
  return {means2d, conics, altitude, radii};
}

std::vector<at::Tensor> project_backward(const at::Tensor& means, const at::Tensor& log_scales,
                                         const at::Tensor& quats, const at::Tensor& A,
                                         const at::Tensor& b, int64_t width, int64_t height,
                                         const at::Tensor& g_means2d, const at::Tensor& g_conics,
                                         const at::Tensor& g_altitude) {
  check(g_means2d, "grad_means2d", 2);
  check(g_conics, "grad_conics", 2);
  check(g_altitude, "grad_altitude", 1);
  const c10::cuda::CUDAGuard guard(means.device());
  const int64_t n = means.size(0);
  auto g_means = at::empty({n, 3}, means.options());
  auto g_log_scales = at::empty({n, 3}, means.options());
  auto g_quats = at::empty({n, 4}, means.options());
  hlc_cuda::ProjectGradArgs g;
  g.fwd.n = static_cast<int>(n);
  g.fwd.width = static_cast<int>(width);
  g.fwd.height = static_cast<int>(height);
  g.fwd.means = means.data_ptr<float>();
  g.fwd.log_scales = log_scales.data_ptr<float>();
  g.fwd.quats = quats.data_ptr<float>();
  g.fwd.A = A.data_ptr<float>();
  g.fwd.b = b.data_ptr<float>();
  g.g_means2d = g_means2d.data_ptr<float>();
  g.g_conics = g_conics.data_ptr<float>();
  g.g_altitude = g_altitude.data_ptr<float>();
  g.g_means = g_means.data_ptr<float>();
  g.g_log_scales = g_log_scales.data_ptr<float>();
  g.g_quats = g_quats.data_ptr<float>();
  check_cuda(hlc_cuda::project_backward(g, c10::cuda::getCurrentCUDAStream()),
             "projection backward");
  return {g_means, g_log_scales, g_quats};
}

// Returns [features, opacity, T_final, last, contributors, num_contributors, pairs (int64 [1]),
// records, ranges, pair_ids] (the last three for the backward).
std::vector<at::Tensor> forward(const at::Tensor& means2d, const at::Tensor& conics,
                                const at::Tensor& opac, const at::Tensor& feats,
                                const at::Tensor& alt, const at::Tensor& bg, int64_t width,
                                int64_t height, int64_t num_contrib) {
  check(means2d, "means2d", 2);
  check(conics, "conics", 2);
  check(opac, "opacities", 1);
  check(feats, "features", 2);
  check(alt, "altitude", 1);
  check(bg, "background", 1);
  const int64_t C = feats.size(1), H = height, W = width, K = num_contrib;
  TORCH_CHECK(C >= 1 && C <= hlc_cuda::kMaxChannels, "rasterize(cuda): at most ",
              hlc_cuda::kMaxChannels, " feature channels, got ", C);
  const c10::cuda::CUDAGuard guard(means2d.device());
  auto opt = means2d.options();
  auto out = at::empty({H, W, C}, opt), opacity = at::empty({H, W}, opt);
  auto T_final = at::empty({H, W}, opt), last = at::empty({H, W}, opt.dtype(at::kInt));
  auto contrib = at::empty({K > 0 ? H : 0, W, K}, opt.dtype(at::kLong));
  auto ncontrib = at::empty({K > 0 ? H : 0, W}, opt.dtype(at::kInt));
  auto taken = at::empty({1}, opt.dtype(at::kLong));
  hlc_cuda::ForwardArgs a;
  a.n = static_cast<int>(means2d.size(0));
  a.channels = static_cast<int>(C);
  a.width = static_cast<int>(W);
  a.height = static_cast<int>(H);
  a.num_contributors = static_cast<int>(K);
  a.means2d = means2d.data_ptr<float>();
  a.conics = conics.data_ptr<float>();
  a.opacities = opac.data_ptr<float>();
  a.features = feats.data_ptr<float>();
  a.altitude = alt.data_ptr<float>();
  a.background = bg.data_ptr<float>();
  a.out = out.data_ptr<float>();
  a.opacity = opacity.data_ptr<float>();
  a.T_final = T_final.data_ptr<float>();
  a.last = last.data_ptr<int32_t>();
  a.contributors = K > 0 ? contrib.data_ptr<int64_t>() : nullptr;
  a.num_contrib = K > 0 ? ncontrib.data_ptr<int32_t>() : nullptr;
  a.taken = taken.data_ptr<int64_t>();
  Buffers buffers{means2d.device(), {}, {}};
  const hlc_cuda::ForwardState st = hlc_cuda::rasterize_forward(
      a, &alloc_buffer, &buffers, c10::cuda::getCurrentCUDAStream());
  check_cuda(st.error, "forward");
  for (int i = 0; i < 5; ++i)
    TORCH_CHECK(!(st.bad_inputs & (1 << i)), "rasterize: ", kInputNames[i],
                " has non-finite values");
  auto kept = [&](int tag) {
    return buffers.kept[tag].empty() ? at::empty({0}, opt.dtype(at::kByte)) : buffers.kept[tag][0];
  };
  return {out, opacity, T_final, last, contrib, ncontrib, taken,
          kept(hlc_cuda::kRecords), kept(hlc_cuda::kRanges), kept(hlc_cuda::kPairIds)};
}

// Returns [grad_means2d, grad_conics, grad_opacities, grad_features].
std::vector<at::Tensor> backward(const at::Tensor& records, const at::Tensor& ranges,
                                 const at::Tensor& pair_ids, const at::Tensor& feats,
                                 const at::Tensor& bg, const at::Tensor& T_final,
                                 const at::Tensor& last, const at::Tensor& g_out,
                                 const at::Tensor& g_opacity, int64_t n) {
  check(g_out, "grad_features", 3);
  check(g_opacity, "grad_opacity", 2);
  const c10::cuda::CUDAGuard guard(feats.device());
  const int64_t C = feats.size(1);
  auto opt = feats.options();
  auto g_m = at::zeros({n, 2}, opt), g_c = at::zeros({n, 3}, opt);
  auto g_o = at::zeros({n}, opt), g_f = at::zeros({n, C}, opt);
  hlc_cuda::ForwardState st;
  st.records = records.numel() ? static_cast<const int32_t*>(records.data_ptr()) : nullptr;
  st.ranges = ranges.numel() ? static_cast<const int32_t*>(ranges.data_ptr()) : nullptr;
  st.pair_ids = pair_ids.numel() ? static_cast<const int32_t*>(pair_ids.data_ptr()) : nullptr;
  st.num_pairs = pair_ids.numel() / static_cast<int64_t>(sizeof(int32_t));
  hlc_cuda::BackwardArgs a;
  a.n = static_cast<int>(n);
  a.channels = static_cast<int>(C);
  a.width = static_cast<int>(T_final.size(1));
  a.height = static_cast<int>(T_final.size(0));
  a.features = feats.data_ptr<float>();
  a.background = bg.data_ptr<float>();
  a.T_final = T_final.data_ptr<float>();
  a.last = last.data_ptr<int32_t>();
  a.g_out = g_out.data_ptr<float>();
  a.g_opacity = g_opacity.data_ptr<float>();
  a.g_means2d = g_m.data_ptr<float>();
  a.g_conics = g_c.data_ptr<float>();
  a.g_opacities = g_o.data_ptr<float>();
  a.g_features = g_f.data_ptr<float>();
  check_cuda(hlc_cuda::rasterize_backward(a, st, c10::cuda::getCurrentCUDAStream()), "backward");
  return {g_m, g_c, g_o, g_f};
}

}  // namespace

TORCH_LIBRARY(hlc_raster_cuda, m) {
  m.def("project(Tensor means, Tensor log_scales, Tensor quats, Tensor A, Tensor b, int width, "
        "int height) -> Tensor[]",
        &project);
  m.def("project_backward(Tensor means, Tensor log_scales, Tensor quats, Tensor A, Tensor b, "
        "int width, int height, Tensor g_means2d, Tensor g_conics, Tensor g_altitude) -> Tensor[]",
        &project_backward);
  m.def("forward(Tensor means2d, Tensor conics, Tensor opacities, Tensor features, "
        "Tensor altitude, Tensor background, int width, int height, int num_contributors) "
        "-> Tensor[]",
        &forward);
  m.def("backward(Tensor records, Tensor ranges, Tensor pair_ids, Tensor features, "
        "Tensor background, Tensor T_final, Tensor last, Tensor grad_features, "
        "Tensor grad_opacity, int n) -> Tensor[]",
        &backward);
}
