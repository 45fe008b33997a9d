// One source's L_g from its kept forward warp, and its gradient in the rendered depth: the C++ twin of
// losses.warp_consistency_loss (its test oracle), one pass over the P landed pixels.
//
//   d = D_hat[pix] (the rendered depth at the landing pixels), lifted back along ray_src from origin_src,
//   projected into the source (K): phi = |p_back - uv_src| where d > 0 and the source z > near, else inf;
//   w = exp(-phi) where phi < tau, else 0, and 0 where D_proj = 0;
//   L_g = sum w rho(d - D_proj) / (sum w + eps),  rho = Huber(delta),  dL_g/dd = w rho'(d - D_proj) / (sum w + eps)
//
// w depends on d but is held constant (the oracle detaches it). The geometry runs in double, as the
// oracle's; phi, w and the residual in the depth's dtype T, as the oracle's; the sums in double, in pixel order.
#include "kernels.h"

#include <cmath>
#include <limits>

namespace {

template <typename T>
double warp_loss(const T* depth, const int64_t* pix, const double* d_at, const double* ray, const double* origin,
                 const float* uv, const double* k, int64_t p, double tau, double delta, double near, double eps,
                 T* grad) {
  const double fx = k[0], cx = k[2], fy = k[4], cy = k[5];
  const T tau_t = T(tau), delta_t = T(delta);
  double sw = 0.0, swr = 0.0;
  for (int64_t i = 0; i < p; ++i) {
    const T dh = depth[pix[i]];
    const double d = double(dh);
    const double x = origin[0] + d * ray[3 * i], y = origin[1] + d * ray[3 * i + 1], z = origin[2] + d * ray[3 * i + 2];
    const double safe = z > 1e-9 ? z : 1.0;
    const double du = x / safe * fx + cx - double(uv[2 * i]), dv = y / safe * fy + cy - double(uv[2 * i + 1]);
    const T phi = (d > 0 && z > near) ? T(std::sqrt(du * du + dv * dv)) : std::numeric_limits<T>::infinity();
    const T dp = T(d_at[i]);
    const T w = (phi < tau_t && dp > T(0)) ? std::exp(-std::max(phi, T(0))) : T(0);
    const T r = dh - dp, a = std::abs(r);
    const T rho = a <= delta_t ? T(0.5) * r * r : delta_t * (a - T(0.5) * delta_t);
    sw += double(w);
    swr += double(w * rho);
    if (grad) grad[i] = w * (a <= delta_t ? r : (r > 0 ? delta_t : -delta_t));  // / (sum w + eps) below
  }
  const double den = sw + eps;
  if (grad) {
    for (int64_t i = 0; i < p; ++i) grad[i] = T(double(grad[i]) / den);
  }
  return swr / den;
}

}  // namespace

std::vector<at::Tensor> warp_loss_forward(at::Tensor depth, at::Tensor pix, at::Tensor d_at, at::Tensor ray_src,
                                          at::Tensor origin_src, at::Tensor uv_src, at::Tensor K, double tau,
                                          double delta, double near, double eps, bool grad) {
  for (const auto* t : {&depth, &pix, &d_at, &ray_src, &origin_src, &uv_src, &K}) {
    TORCH_CHECK(t->device().is_cpu() && t->is_contiguous(), "warp_loss_forward: contiguous CPU tensors expected");
  }
  const int64_t p = pix.numel();
  TORCH_CHECK(pix.scalar_type() == at::kLong && d_at.scalar_type() == at::kDouble &&
                  ray_src.scalar_type() == at::kDouble && origin_src.scalar_type() == at::kDouble &&
                  K.scalar_type() == at::kDouble && uv_src.scalar_type() == at::kFloat,
              "warp_loss_forward: pix int64, uv_src float32, the geometry float64");
  TORCH_CHECK(d_at.numel() == p && ray_src.numel() == 3 * p && uv_src.numel() == 2 * p && origin_src.numel() == 3 &&
                  K.numel() == 9,
              "warp_loss_forward: pix [P], d_at [P], ray_src [P, 3], uv_src [P, 2], origin_src [3], K [3, 3]");
  if (p > 0) {
    const auto lim = pix.min().item<int64_t>(), top = pix.max().item<int64_t>();
    TORCH_CHECK(lim >= 0 && top < depth.numel(), "warp_loss_forward: pix outside the depth map");
  }
  auto g = grad ? at::empty({p}, depth.options()) : at::empty({0}, depth.options());
  double loss = 0.0;
  AT_DISPATCH_FLOATING_TYPES(depth.scalar_type(), "warp_loss_forward", [&] {
    loss = warp_loss<scalar_t>(depth.data_ptr<scalar_t>(), pix.data_ptr<int64_t>(), d_at.data_ptr<double>(),
                               ray_src.data_ptr<double>(), origin_src.data_ptr<double>(), uv_src.data_ptr<float>(),
                               K.data_ptr<double>(), p, tau, delta, near, eps, grad ? g.data_ptr<scalar_t>() : nullptr);
  });
  return {at::scalar_tensor(loss, depth.options()), g};
}
