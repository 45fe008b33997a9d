// Front-to-back Gaussian compositing on the CPU (forward and hand-written backward).
//
// The screen-space Gaussians (means2d, conics, opacities, features) come from the projection
// (projection.cpp, the twin of rasterize_ref.project_gaussians) and the binning (binning.cpp):
// square blocks of `block` x `block` pixels, each with a CSR list (offsets [B + 1],
// gauss_ids [M]) sorted front to back.
// Per pixel, as in rasterize_ref.py:
//   power = -0.5 (a dx^2 + c dy^2) - b dx dy   (clamped to <= 0),
//   alpha = min(alpha_max, o exp(power)), skipped when alpha < alpha_min,
//   the walk stops before the first Gaussian that would bring T under t_min,
//   w_i = alpha_i T_i, out = sum_i w_i f_i, acc = sum_i w_i.
// Each Gaussian visits only the block's pixels inside its window (the box around the ellipse
// where its power can reach skip_below, computed once per Gaussian): the pixels outside would
// be skipped anyway, so the result is bitwise that of the walk over all the block's pixels.
// Work is split over blocks with OpenMP; inside a block the loop runs over Gaussians with
// the 64 pixel states in arrays, so each Gaussian's gradient is summed over the block's pixels
// and written once into its (block, Gaussian) pair slot; the slots are then summed per Gaussian
// serially in pair order (no atomics, bitwise reproducible for any thread count).
#include "composite_common.h"
#include "kernels.h"

#include <ATen/Parallel.h>
#include <torch/csrc/utils/pybind.h>  // at::Tensor <-> torch.Tensor for the bindings

#include <algorithm>
#include <cmath>
#include <type_traits>
#include <vector>

namespace {

using namespace pano_composite;  // NOLINT: the shared definitions (composite_common.h)

// One Gaussian of the scalar walk, in the float type T.
template <typename T>
struct Gauss {
  T mx, my, a, b, c, o;
  T skip_below;  // power below this gives alpha < alpha_min for sure (1e-3 margin): skip without exp
  const T* f;
};

template <typename T>
inline Gauss<T> load_gauss(int64_t g, const T* m2d, const T* con, const T* opa, const T* feats, int64_t F,
                           double skip_below) {
  return {m2d[2 * g], m2d[2 * g + 1], con[3 * g], con[3 * g + 1], con[3 * g + 2], opa[g], T(skip_below), feats + g * F};
}

template <typename T>
inline T gauss_power(const Gauss<T>& q, T dx, T dy) {
  T p = T(-0.5) * (q.a * dx * dx + q.c * dy * dy) - q.b * dx * dy;
  return p > T(0) ? T(0) : p;
}

template <typename T, int FF>
void forward_block(const Params& P, int64_t b, const int64_t* offs, const int64_t* ids, const T* m2d,
                   const T* con, const T* opa, const T* feats, const Window* win, T* out, T* alpha, T* t_final,
                   int32_t* last) {
  const int np = static_cast<int>(P.block * P.block);
  const int64_t F = FF > 0 ? FF : P.feat_dim, start = offs[b], end = offs[b + 1];
  T trans[kMaxBlock * kMaxBlock], wsum[kMaxBlock * kMaxBlock];
  int32_t stop[kMaxBlock * kMaxBlock];
  bool done[kMaxBlock * kMaxBlock];
  std::vector<T> acc(np * F, T(0));
  int64_t px[kMaxBlock * kMaxBlock], py[kMaxBlock * kMaxBlock];
  int active = 0;
  for (int p = 0; p < np; ++p) {
    done[p] = !pixel_of(P, b, p, &px[p], &py[p]);
    trans[p] = T(1);
    wsum[p] = T(0);
    stop[p] = static_cast<int32_t>(end - start);
    active += done[p] ? 0 : 1;
  }
  const int64_t x0 = (b % P.blocks_x) * P.block, y0 = (b / P.blocks_x) * P.block;
  const int edge = static_cast<int>(P.block);
  for (int64_t k = start; k < end && active > 0; ++k) {
    int r0, r1, c0, c1;
    if (!block_window(win[ids[k]], m2d, ids[k], x0, y0, P.block, &r0, &r1, &c0, &c1)) continue;
    const Gauss<T> q = load_gauss(ids[k], m2d, con, opa, feats, F, win[ids[k]].skip_below);
    for (int r = r0; r <= r1; ++r) for (int p = r * edge + c0; p <= r * edge + c1; ++p) {
      if (done[p]) continue;
      const T power = gauss_power(q, T(px[p]) - q.mx, T(py[p]) - q.my);
      if (power < q.skip_below) continue;
      const T a = std::min(T(P.alpha_max), q.o * std::exp(power));
      if (a < T(P.alpha_min)) continue;
      const T next = trans[p] * (T(1) - a);
      if (next < T(P.t_min)) {
        done[p] = true;
        stop[p] = static_cast<int32_t>(k - start);
        --active;
        continue;
      }
      const T w = a * trans[p];
      for (int64_t f = 0; f < F; ++f) acc[p * F + f] += w * q.f[f];
      wsum[p] += w;
      trans[p] = next;
    }
  }
  for (int p = 0; p < np; ++p) {
    if (px[p] >= P.width || py[p] >= P.height) continue;
    const int64_t pix = py[p] * P.width + px[p];
    for (int64_t f = 0; f < F; ++f) out[pix * F + f] = acc[p * F + f];
    alpha[pix] = wsum[p];
    t_final[pix] = trans[p];
    last[pix] = stop[p];
  }
}

// Per-pixel state of the back-to-front backward walk.
template <typename T>
struct PixelGrad {
  T trans;         // T before the Gaussian under consideration (recovered by division)
  T suffix;        // sum over later contributors of w_k dL/dw_k
  T g_acc;         // dL/d acc
  const T* g_out;  // dL/d out, [F]
  int32_t last;    // contributors lie at list positions < last
  int64_t x, y;
};

template <typename T, int FF>
void backward_block(const Params& P, int64_t b, const int64_t* offs, const int64_t* ids, const T* m2d,
                    const T* con, const T* opa, const T* feats, const Window* win, const T* t_final,
                    const int32_t* last, const T* g_out, const T* g_alpha, T* pair_grads) {
  const int np = static_cast<int>(P.block * P.block), edge = static_cast<int>(P.block);
  const int64_t F = FF > 0 ? FF : P.feat_dim, start = offs[b], cols = kGradCols + F;
  const int64_t x0 = (b % P.blocks_x) * P.block, y0 = (b / P.blocks_x) * P.block;
  PixelGrad<T> st[kMaxBlock * kMaxBlock];  // by local pixel; pixels outside the image have last = 0
  int kmax = 0;
  for (int p = 0; p < np; ++p) {
    int64_t x, y;
    if (!pixel_of(P, b, p, &x, &y)) {
      st[p] = {T(1), T(0), T(0), g_out, 0, x, y};
      continue;
    }
    const int64_t pix = y * P.width + x;
    st[p] = {t_final[pix], T(0), g_alpha[pix], g_out + pix * F, last[pix], x, y};
    kmax = std::max(kmax, static_cast<int>(last[pix]));
  }
  // this pair's gradient: on the stack when F is known at compile time (kept in registers)
  T g_fixed[kGradCols + (FF > 0 ? FF : 1)];
  std::vector<T> g_dynamic(FF > 0 ? 0 : cols);
  T* g = FF > 0 ? g_fixed : g_dynamic.data();
  for (int k = kmax - 1; k >= 0; --k) {
    int r0, r1, c0, c1;
    if (!block_window(win[ids[start + k]], m2d, ids[start + k], x0, y0, P.block, &r0, &r1, &c0, &c1)) continue;
    const Gauss<T> q = load_gauss(ids[start + k], m2d, con, opa, feats, F, win[ids[start + k]].skip_below);
    std::fill(g, g + cols, T(0));
    bool touched = false;
    for (int r = r0; r <= r1; ++r) for (int p = r * edge + c0; p <= r * edge + c1; ++p) {
      PixelGrad<T>& s = st[p];
      if (k >= s.last) continue;
      const T dx = T(s.x) - q.mx, dy = T(s.y) - q.my;
      const T power = gauss_power(q, dx, dy);
      if (power < q.skip_below) continue;
      const T gexp = std::exp(power);
      const T raw = q.o * gexp;
      const T a = std::min(T(P.alpha_max), raw);
      if (a < T(P.alpha_min)) continue;
      touched = true;
      s.trans /= (T(1) - a);
      const T w = a * s.trans;
      T gw = s.g_acc;
      for (int64_t f = 0; f < F; ++f) {
        gw += s.g_out[f] * q.f[f];
        g[kGradCols + f] += w * s.g_out[f];
      }
      const T g_a = s.trans * gw - s.suffix / (T(1) - a);
      s.suffix += w * gw;
      if (raw >= T(P.alpha_max)) continue;  // clamped: no gradient to power or opacity
      const T g_pow = g_a * a;
      g[0] += g_pow * (q.a * dx + q.b * dy);
      g[1] += g_pow * (q.c * dy + q.b * dx);
      g[2] += g_pow * T(-0.5) * dx * dx;
      g[3] += -g_pow * dx * dy;
      g[4] += g_pow * T(-0.5) * dy * dy;
      g[5] += g_a * gexp;
    }
    if (!touched) continue;
    std::copy(g, g + cols, pair_grads + (start + k) * cols);  // one slot per (block, Gaussian) pair
  }
}

Params make_params(const at::Tensor& feats, int64_t width, int64_t height, int64_t blocks_x, int64_t block,
                   double alpha_max, double alpha_min, double t_min) {
  TORCH_CHECK(block > 0 && block <= kMaxBlock, "block edge must lie in [1, ", kMaxBlock, "], got ", block);
  TORCH_CHECK(feats.dim() == 2, "feats must be [N, F]");
  return {width, height, blocks_x, block, feats.size(1), alpha_max, alpha_min, t_min};
}

void check_common(const at::Tensor& m2d, const at::Tensor& con, const at::Tensor& opa,
                  const at::Tensor& feats, const at::Tensor& offs, const at::Tensor& ids) {
  for (const auto* t : {&m2d, &con, &opa, &feats, &offs, &ids}) {
    TORCH_CHECK(t->device().is_cpu() && t->is_contiguous(), "inputs must be contiguous CPU tensors");
  }
  TORCH_CHECK(offs.scalar_type() == at::kLong && ids.scalar_type() == at::kLong, "offsets/ids: int64");
  for (const auto* t : {&con, &opa, &feats}) TORCH_CHECK(t->scalar_type() == m2d.scalar_type(), "one dtype");
}

int num_threads() { return std::max(1, at::get_num_threads()); }

// fn(std::integral_constant<int, FF>) with FF = the feature count when it is 3 or 4 (colour, colour +
// depth: the fit's renders, compiled for that count), else FF = 0 (read at run time)
template <typename Fn>
void with_feat_dim(int64_t feat_dim, Fn&& fn) {
  if (feat_dim == 4) {
    fn(std::integral_constant<int, 4>{});
  } else if (feat_dim == 3) {
    fn(std::integral_constant<int, 3>{});
  } else {
    fn(std::integral_constant<int, 0>{});
  }
}

template <typename T>
void forward_all(const Params& P, const at::Tensor& m2d, const at::Tensor& con, const at::Tensor& opa,
                 const at::Tensor& feats, const at::Tensor& offs, const at::Tensor& ids, at::Tensor& out,
                 at::Tensor& alpha, at::Tensor& t_final, at::Tensor& last) {
  const T *pm = m2d.data_ptr<T>(), *pc = con.data_ptr<T>(), *po = opa.data_ptr<T>(), *pf = feats.data_ptr<T>();
  const int64_t *pof = offs.data_ptr<int64_t>(), *pid = ids.data_ptr<int64_t>();
  T *qo = out.data_ptr<T>(), *qa = alpha.data_ptr<T>(), *qt = t_final.data_ptr<T>();
  int32_t* ql = last.data_ptr<int32_t>();
  const int64_t n_blocks = offs.size(0) - 1;
  const std::vector<Window> win = all_windows(pc, po, m2d.size(0), P.alpha_min);
  auto run = [&](auto block_fn) {
#pragma omp parallel for schedule(dynamic, 1) num_threads(num_threads())
    for (int64_t b = 0; b < n_blocks; ++b) block_fn(P, b, pof, pid, pm, pc, po, pf, win.data(), qo, qa, qt, ql);
  };
  if constexpr (std::is_same_v<T, float>) {
    if (simd::usable(P)) return run(simd::forward_block);
  }
  with_feat_dim(P.feat_dim, [&](auto ff) { run(forward_block<T, decltype(ff)::value>); });
}

template <typename T>
void backward_all(const Params& P, const at::Tensor& m2d, const at::Tensor& con, const at::Tensor& opa,
                  const at::Tensor& feats, const at::Tensor& offs, const at::Tensor& ids,
                  const at::Tensor& t_final, const at::Tensor& last, const at::Tensor& g_out,
                  const at::Tensor& g_alpha, at::Tensor& buf, at::Tensor& grads) {
  const T *pm = m2d.data_ptr<T>(), *pc = con.data_ptr<T>(), *po = opa.data_ptr<T>(), *pf = feats.data_ptr<T>();
  const int64_t *pof = offs.data_ptr<int64_t>(), *pid = ids.data_ptr<int64_t>();
  const T *pt = t_final.data_ptr<T>(), *pgo = g_out.data_ptr<T>(), *pga = g_alpha.data_ptr<T>();
  const int32_t* pl = last.data_ptr<int32_t>();
  T* pb = buf.data_ptr<T>();
  const int64_t n_blocks = offs.size(0) - 1, cols = buf.size(1);
  const std::vector<Window> win = all_windows(pc, po, m2d.size(0), P.alpha_min);
  auto run = [&](auto block_fn) {
#pragma omp parallel for schedule(dynamic, 1) num_threads(num_threads())
    for (int64_t b = 0; b < n_blocks; ++b) block_fn(P, b, pof, pid, pm, pc, po, pf, win.data(), pt, pl, pgo, pga, pb);
  };
  auto blocks = [&] {  // the AVX2 walk where it applies, else the scalar one
    if constexpr (std::is_same_v<T, float>) {
      if (simd::usable(P)) return run(simd::backward_block);
    }
    with_feat_dim(P.feat_dim, [&](auto ff) { run(backward_block<T, decltype(ff)::value>); });
  };
  blocks();
  // serial reduction in pair order: bitwise reproducible whatever the thread count or schedule
  T* pg = grads.data_ptr<T>();
  const int64_t n_pairs = ids.size(0);
  for (int64_t k = 0; k < n_pairs; ++k) {
    T* row = pg + pid[k] * cols;
    const T* src = pb + k * cols;
    for (int64_t c = 0; c < cols; ++c) row[c] += src[c];
  }
}

}  // namespace

std::vector<at::Tensor> composite_forward(at::Tensor m2d, at::Tensor con, at::Tensor opa,
                                             at::Tensor feats, at::Tensor offs, at::Tensor ids,
                                             int64_t width, int64_t height, int64_t blocks_x, int64_t block,
                                             double alpha_max, double alpha_min, double t_min) {
  check_common(m2d, con, opa, feats, offs, ids);
  const Params P = make_params(feats, width, height, blocks_x, block, alpha_max, alpha_min, t_min);
  auto out = at::zeros({height, width, P.feat_dim}, feats.options());
  auto alpha = at::zeros({height, width}, feats.options());
  auto t_final = at::ones({height, width}, feats.options());
  auto last = at::zeros({height, width}, feats.options().dtype(at::kInt));
  AT_DISPATCH_FLOATING_TYPES(feats.scalar_type(), "composite_forward", [&] {
    forward_all<scalar_t>(P, m2d, con, opa, feats, offs, ids, out, alpha, t_final, last);
  });
  return {out, alpha, t_final, last};
}

std::vector<at::Tensor> composite_backward(at::Tensor m2d, at::Tensor con, at::Tensor opa,
                                              at::Tensor feats, at::Tensor offs, at::Tensor ids,
                                              at::Tensor t_final, at::Tensor last, at::Tensor g_out,
                                              at::Tensor g_alpha, int64_t width, int64_t height,
                                              int64_t blocks_x, int64_t block, double alpha_max,
                                              double alpha_min, double t_min) {
  check_common(m2d, con, opa, feats, offs, ids);
  const Params P = make_params(feats, width, height, blocks_x, block, alpha_max, alpha_min, t_min);
  TORCH_CHECK(g_out.is_contiguous() && g_alpha.is_contiguous() && t_final.is_contiguous() && last.is_contiguous(),
              "backward tensors must be contiguous");
  const int64_t N = m2d.size(0), cols = kGradCols + P.feat_dim;
  auto buf = at::zeros({ids.size(0), cols}, feats.options());  // per-pair gradients
  auto g = at::zeros({N, cols}, feats.options());
  AT_DISPATCH_FLOATING_TYPES(feats.scalar_type(), "composite_backward", [&] {
    backward_all<scalar_t>(P, m2d, con, opa, feats, offs, ids, t_final, last, g_out, g_alpha, buf, g);
  });
  return {g.slice(1, 0, 2).contiguous(), g.slice(1, 2, 5).contiguous(), g.select(1, 5).contiguous(),
          g.slice(1, kGradCols, cols).contiguous()};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("composite_forward", &composite_forward, "front-to-back compositing (CPU)");
  m.def("composite_backward", &composite_backward, "backward of composite_forward (CPU)");
  m.def("composite_simd", &pano_composite::simd::set_enabled, py::arg("enabled"),
        "use the AVX2 compositing path where it applies (float32, 8 x 8 blocks); returns the previous setting");
  m.def("composite_simd_supported", &pano_composite::simd::supported, "this CPU can run the AVX2 compositing path");
  m.def("depth_order", &depth_order, "visible Gaussians front to back (a stable sort by depth, CPU)");
  m.def("bin_blocks", &bin_blocks, "(block, Gaussian) binning, CSR front to back (CPU)");
  m.def("project_forward", &project_forward, "EWA projection of 3D Gaussians (CPU)");
  m.def("project_backward", &project_backward, "backward of project_forward (CPU)");
  m.def("frustum_candidates", &frustum_candidates, "a superset of the Gaussians drawn in a view (CPU)");
  m.def("photometric_forward", &photometric_forward, "the photometric loss term and its gradient (CPU)");
  m.def("adam_step", &adam_step, "one Adam step of all groups, applied only when finite (CPU, float32)");
  m.def("free_space_votes", &free_space_votes, "the prior's free-space check votes of one panorama (CPU)");
  m.def("depth_l1_forward", &depth_l1_forward, "L_d's depth_l1 and its gradient (CPU)");
  m.def("anti_floater_forward", &anti_floater_forward, "L_a and its gradients in depth and alpha (CPU)");
  m.def("forward_warp", &forward_warp, "the z-buffered forward warp of a source depth (CPU, float64)");
  m.def("warp_loss_forward", &warp_loss_forward, "one source's L_g from its forward warp, and its gradient (CPU)");
}
