// The frustum candidates of a view, the C++ twin of model.frustum_candidates (its test oracle):
// a superset of the Gaussians the rasterizer draws, so rendering only these gives the same image.
//
//   p = R_cw m + t_cw,  z_s = z if z > near else 1,
//   t_x = min(|p_x / z_s|, lim_x),  lim_x = clamp max(cx + 0.5, W - 0.5 - cx) / fx  (t_y likewise),
//   r = 3 sqrt(((fx / z_s)^2 (1 + t_x^2) + (fy / z_s)^2 (1 + t_y^2)) max(s)^2 + eps2d) + 2,
//   keep = z > near and (the square of half-edge r around (u, v) meets the image, or u / v is not finite).
//
// One pass over the Gaussians (at::parallel_for) instead of some twenty tensor operations.
// The sums may round differently from torch's matrix product; the 2 px of slack in r are far
// larger than that, so the set stays a superset of what is drawn.
#include "kernels.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>

namespace {

template <typename T>
void candidates(const T* m, const T* s, const T* cam, const T* K, int64_t n, T width, T height, T near, T clamp,
                T eps2d, bool* keep) {
  const T fx = K[0], cx = K[2], fy = K[4], cy = K[5];
  const T lim_x = clamp * std::max(cx + T(0.5), width - T(0.5) - cx) / fx;
  const T lim_y = clamp * std::max(cy + T(0.5), height - T(0.5) - cy) / fy;
  at::parallel_for(0, n, 2048, [&](int64_t lo, int64_t hi) {
    for (int64_t i = lo; i < hi; ++i) {
      const T x = m[3 * i], y = m[3 * i + 1], zw = m[3 * i + 2];
      const T px = cam[0] * x + cam[1] * y + cam[2] * zw + cam[3];
      const T py = cam[4] * x + cam[5] * y + cam[6] * zw + cam[7];
      const T pz = cam[8] * x + cam[9] * y + cam[10] * zw + cam[11];
      const bool in_front = pz > near;
      const T zs = in_front ? pz : T(1);  // branch-free, so the loop vectorises
      const T tx = std::min(std::abs(px / zs), lim_x), ty = std::min(std::abs(py / zs), lim_y);
      const T jx = fx / zs, jy = fy / zs;
      const T smax = std::max(std::max(s[3 * i], s[3 * i + 1]), s[3 * i + 2]);
      const T jac_f2 = jx * jx * (T(1) + tx * tx) + jy * jy * (T(1) + ty * ty);
      const T r = T(3) * std::sqrt(jac_f2 * smax * smax + eps2d) + T(2);
      const T u = fx * px / zs + cx, v = fy * py / zs + cy;
      const bool on_screen = (u + r > T(-0.5)) & (u - r < width - T(0.5)) & (v + r > T(-0.5)) &
                             (v - r < height - T(0.5));
      keep[i] = in_front & (on_screen | !std::isfinite(u) | !std::isfinite(v));
    }
  });
}

}  // namespace

at::Tensor frustum_candidates(at::Tensor means, at::Tensor scales, at::Tensor cam, at::Tensor K, int64_t width,
                              int64_t height, double near, double frustum_clamp, double eps2d) {
  for (const auto* t : {&means, &scales, &cam, &K}) {
    TORCH_CHECK(t->device().is_cpu() && t->is_contiguous(), "frustum_candidates: contiguous CPU tensors expected");
    TORCH_CHECK(t->scalar_type() == means.scalar_type(), "frustum_candidates: one dtype");
  }
  TORCH_CHECK(means.dim() == 2 && means.size(1) == 3 && scales.sizes() == means.sizes(), "means, scales: [N, 3]");
  TORCH_CHECK(cam.numel() == 16 && K.numel() == 9, "cam_from_world [4, 4], K [3, 3]");
  auto keep = at::empty({means.size(0)}, means.options().dtype(at::kBool));
  AT_DISPATCH_FLOATING_TYPES(means.scalar_type(), "frustum_candidates", [&] {
    candidates<scalar_t>(means.data_ptr<scalar_t>(), scales.data_ptr<scalar_t>(), cam.data_ptr<scalar_t>(),
                         K.data_ptr<scalar_t>(), means.size(0), scalar_t(width), scalar_t(height), scalar_t(near),
                         scalar_t(frustum_clamp), scalar_t(eps2d), keep.data_ptr<bool>());
  });
  return keep;
}
