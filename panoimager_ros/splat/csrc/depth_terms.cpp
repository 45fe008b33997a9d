// L_d's depth_l1 and L_a's anti-floater term with their gradients, one pass each over the pixels: the C++
// twins of losses.depth_l1 and losses.anti_floater_loss (their test oracles), for [H, W] maps on the CPU.
//
//   depth_l1:  valid = finite(D) and D > 0,  c = conf [valid],  L = sum c |D_hat - D| / max(sum c, 1e-8),
//              dL/dD_hat = c sign(D_hat - D) / max(sum c, 1e-8)
//   L_a:       m = [D > 0] [|D_hat - D| > tau_d] [alpha_hat > a0] [valid],
//              L = mean over all pixels of m (lambda_alpha alpha_hat + lambda_D |D_hat - D|),
//              dL/dalpha_hat = m lambda_alpha / (H W),  dL/dD_hat = m lambda_D sign(D_hat - D) / (H W)
// The sums run in double, in pixel order (the same result for any thread count: one thread).
#include "kernels.h"

#include <cmath>

namespace {

template <typename T>
inline T sign_of(T x) {
  return x > T(0) ? T(1) : (x < T(0) ? T(-1) : T(0));
}

template <typename T>
double depth_l1(const T* pred, const T* tgt, const T* conf, int64_t n, T* grad) {
  double num = 0.0, den = 0.0;
  for (int64_t i = 0; i < n; ++i) {
    const T d = tgt[i];
    const bool valid = std::isfinite(d) && d > T(0);
    const T c = valid ? (conf ? conf[i] : T(1)) : T(0);
    const T diff = valid ? pred[i] - d : T(0);
    num += double(c * std::abs(diff));
    den += double(c);
    if (grad) grad[i] = c * sign_of(diff);
  }
  const double scale = 1.0 / std::max(den, 1e-8);
  if (grad) {
    for (int64_t i = 0; i < n; ++i) grad[i] = T(double(grad[i]) * scale);
  }
  return num * scale;
}

template <typename T>
double anti_floater(const T* depth, const T* alpha, const T* prior, const bool* valid, int64_t n, double tau_d,
                    double a0, double lam_alpha, double lam_d, T* g_depth, T* g_alpha) {
  double sum = 0.0;
  const T inv_n = T(1.0 / double(n)), la = T(lam_alpha), ld = T(lam_d);
  for (int64_t i = 0; i < n; ++i) {
    const T d = prior[i], r = depth[i] - d;
    const bool m = d > T(0) && std::abs(r) > T(tau_d) && alpha[i] > T(a0) && (!valid || valid[i]);
    if (m) sum += double(la * alpha[i] + ld * std::abs(r));
    if (g_depth) {
      g_depth[i] = m ? ld * sign_of(r) * inv_n : T(0);
      g_alpha[i] = m ? la * inv_n : T(0);
    }
  }
  return sum / double(n);
}

void check_maps(std::initializer_list<const at::Tensor*> maps, const at::Tensor& like, const char* what) {
  for (const auto* t : maps) {
    TORCH_CHECK(t->device().is_cpu() && t->is_contiguous() && t->scalar_type() == like.scalar_type() &&
                    t->sizes() == like.sizes(),
                what, ": contiguous CPU maps of one shape and dtype expected");
  }
}

}  // namespace

std::vector<at::Tensor> depth_l1_forward(at::Tensor pred, at::Tensor target, at::Tensor conf, bool grad) {
  check_maps({&pred, &target}, pred, "depth_l1_forward");
  if (conf.numel() > 0) check_maps({&conf}, pred, "depth_l1_forward");
  auto g = grad ? at::empty_like(pred) : at::empty({0}, pred.options());
  double loss = 0.0;
  AT_DISPATCH_FLOATING_TYPES(pred.scalar_type(), "depth_l1_forward", [&] {
    loss = depth_l1<scalar_t>(pred.data_ptr<scalar_t>(), target.data_ptr<scalar_t>(),
                              conf.numel() > 0 ? conf.data_ptr<scalar_t>() : nullptr, pred.numel(),
                              grad ? g.data_ptr<scalar_t>() : nullptr);
  });
  return {at::scalar_tensor(loss, pred.options()), g};
}

std::vector<at::Tensor> anti_floater_forward(at::Tensor depth, at::Tensor alpha, at::Tensor prior, at::Tensor valid,
                                             double tau_d, double a0, double lambda_alpha, double lambda_d,
                                             bool grad) {
  check_maps({&depth, &alpha, &prior}, depth, "anti_floater_forward");
  if (valid.numel() > 0) {
    TORCH_CHECK(valid.is_contiguous() && valid.scalar_type() == at::kBool && valid.sizes() == depth.sizes(),
                "anti_floater_forward: valid is a contiguous bool map of depth's shape, or empty");
  }
  auto gd = grad ? at::empty_like(depth) : at::empty({0}, depth.options());
  auto ga = grad ? at::empty_like(depth) : at::empty({0}, depth.options());
  double loss = 0.0;
  AT_DISPATCH_FLOATING_TYPES(depth.scalar_type(), "anti_floater_forward", [&] {
    loss = anti_floater<scalar_t>(depth.data_ptr<scalar_t>(), alpha.data_ptr<scalar_t>(), prior.data_ptr<scalar_t>(),
                                  valid.numel() > 0 ? valid.data_ptr<bool>() : nullptr, depth.numel(), tau_d, a0,
                                  lambda_alpha, lambda_d, grad ? gd.data_ptr<scalar_t>() : nullptr,
                                  grad ? ga.data_ptr<scalar_t>() : nullptr);
  });
  return {at::scalar_tensor(loss, depth.options()), gd, ga};
}
