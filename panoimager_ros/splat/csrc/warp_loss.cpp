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
//
// forward_warp is losses.forward_splat's z-buffered warp (its test oracle) in one pass: source pixels in
// row-major order, lifted, moved into the destination, splatted to the nearest pixel; the nearest z wins,
// the first such point on ties.
#include "kernels.h"

#include <cmath>
#include <limits>
#include <vector>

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

// a 3x4 transform's row r applied to (x, y, z): ((m[r,0] x + m[r,1] y) + m[r,2] z) + m[r,3]
inline double apply_row(const double* m, int r, double x, double y, double z) {
  return m[4 * r] * x + m[4 * r + 1] * y + m[4 * r + 2] * z + m[4 * r + 3];
}

}  // namespace

std::vector<at::Tensor> forward_warp(at::Tensor src_depth, at::Tensor ks, at::Tensor world_from_src, at::Tensor kd,
                                     at::Tensor dst_from_world, int64_t h, int64_t w, double near) {
  for (const auto* t : {&src_depth, &ks, &world_from_src, &kd, &dst_from_world}) {
    TORCH_CHECK(t->device().is_cpu() && t->is_contiguous() && t->scalar_type() == at::kDouble,
                "forward_warp: contiguous CPU float64 tensors expected");
  }
  TORCH_CHECK(src_depth.dim() == 2 && ks.numel() == 9 && kd.numel() == 9 && world_from_src.numel() == 16 &&
                  dst_from_world.numel() == 16 && h > 0 && w > 0,
              "forward_warp: src_depth [H, W], K [3, 3], poses [4, 4], h, w > 0");
  const int64_t H = src_depth.size(0), W = src_depth.size(1);
  const double *d = src_depth.data_ptr<double>(), *k1 = ks.data_ptr<double>(), *k2 = kd.data_ptr<double>();
  const double *a = world_from_src.data_ptr<double>(), *b = dst_from_world.data_ptr<double>();
  std::vector<double> zbuf(h * w, std::numeric_limits<double>::infinity()), qx(h * w), qy(h * w);
  std::vector<int64_t> src_pix(h * w, -1);
  for (int64_t v = 0; v < H; ++v) {
    for (int64_t u = 0; u < W; ++u) {
      const double z0 = d[v * W + u];
      if (!(std::isfinite(z0) && z0 > 0)) continue;
      const double x0 = (double(u) - k1[2]) / k1[0] * z0, y0 = (double(v) - k1[5]) / k1[4] * z0;
      const double X = apply_row(a, 0, x0, y0, z0), Y = apply_row(a, 1, x0, y0, z0), Z = apply_row(a, 2, x0, y0, z0);
      const double cx = apply_row(b, 0, X, Y, Z), cy = apply_row(b, 1, X, Y, Z), cz = apply_row(b, 2, X, Y, Z);
      const double safe = cz > 1e-9 ? cz : 1.0;
      const double qu = k2[0] * cx / safe + k2[2], qv = k2[4] * cy / safe + k2[5];
      const double ru = std::nearbyint(qu), rv = std::nearbyint(qv);  // half to even, as torch.round
      if (!(cz > near && ru >= 0 && ru < double(w) && rv >= 0 && rv < double(h))) continue;
      const int64_t lin = static_cast<int64_t>(rv) * w + static_cast<int64_t>(ru);
      if (cz < zbuf[lin]) {  // strict: the first of equal depths wins
        zbuf[lin] = cz;
        qx[lin] = qu;
        qy[lin] = qv;
        src_pix[lin] = v * W + u;
      }
    }
  }
  int64_t p = 0;
  for (int64_t i = 0; i < h * w; ++i) p += src_pix[i] >= 0 ? 1 : 0;
  auto pix = at::empty({p}, at::kLong);
  auto d_at = at::empty({p}, at::kDouble);
  auto q = at::empty({p, 2}, at::kDouble);
  auto uv = at::empty({p, 2}, at::kFloat);
  int64_t *pp = pix.data_ptr<int64_t>(), n = 0;
  double *pd = d_at.data_ptr<double>(), *pq = q.data_ptr<double>();
  float* pu = uv.data_ptr<float>();
  for (int64_t i = 0; i < h * w; ++i) {
    if (src_pix[i] < 0) continue;
    pp[n] = i;
    pd[n] = zbuf[i];
    pq[2 * n] = qx[i];
    pq[2 * n + 1] = qy[i];
    pu[2 * n] = float(src_pix[i] % W);
    pu[2 * n + 1] = float(src_pix[i] / W);
    ++n;
  }
  return {pix, d_at, q, uv};
}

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
