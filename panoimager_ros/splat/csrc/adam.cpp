// One Adam step of all the fit's parameter tensors, applied only when every updated value is finite:
// the C++ twin of optim.Adam.step plus the fit's snapshot / check / restore (optim.Adam.step is its oracle).
//
// Per element, in the order of torch's per-tensor Adam (lerp_, mul_ + addcmul_, sqrt / c2 + eps, addcdiv_):
//   m <- m + (1 - b1) (g - m),  v <- b2 v + (1 - b2) g g,  p <- p - lr / (1 - b1^t) m / (sqrt(v) / sqrt(1 - b2^t) + eps)
// The moments are updated in place and the new parameters go to a scratch buffer, copied in only when all
// are finite. So a bad step leaves the parameters as they were (the fit then clears the moments).
#include "kernels.h"

#include <ATen/Parallel.h>

#include <atomic>
#include <algorithm>
#include <cmath>
#include <vector>

namespace {

struct Group {
  float* p;
  const float* g;
  float* m;
  float* v;
  int64_t n;
  float lr_c1;  // lr / (1 - b1^t)
  float c2;     // sqrt(1 - b2^t)
};

struct Consts {
  float a1, b2, a2, eps;  // 1 - b1, b2, 1 - b2, eps
};

// Moments in place and the new p into p_new over [lo, hi); true when some new p is not finite. Scalars
// in locals and restrict pointers, so the loop vectorises (with -fno-math-errno for the square root);
// x - x != 0 exactly when x is inf or nan.
bool update(const Group& gr, const Consts& k, float* __restrict p_new, int64_t lo, int64_t hi) {
  const float* __restrict p = gr.p;
  const float* __restrict g = gr.g;
  float* __restrict m = gr.m;
  float* __restrict v = gr.v;
  const float a1 = k.a1, b2 = k.b2, a2 = k.a2, eps = k.eps, step = -gr.lr_c1, c2 = gr.c2;
  int bad = 0;
  for (int64_t j = lo; j < hi; ++j) {
    const float mm = m[j] + a1 * (g[j] - m[j]), vv = v[j] * b2 + a2 * g[j] * g[j];
    m[j] = mm;
    v[j] = vv;
    const float pn = p[j] + step * (mm / (std::sqrt(vv) / c2 + eps));
    p_new[j] = pn;
    bad |= !(pn - pn == 0.0f);
  }
  return bad != 0;
}

}  // namespace

bool adam_step(std::vector<at::Tensor> params, std::vector<at::Tensor> grads, std::vector<at::Tensor> exp_avg,
               std::vector<at::Tensor> exp_avg_sq, std::vector<double> lr, std::vector<int64_t> step, double b1,
               double b2, double eps) {
  const size_t k = params.size();
  TORCH_CHECK(grads.size() == k && exp_avg.size() == k && exp_avg_sq.size() == k && lr.size() == k &&
                  step.size() == k,
              "adam_step: one grad, moment pair, lr and step per tensor");
  std::vector<Group> groups;
  for (size_t i = 0; i < k; ++i) {
    for (const auto* t : {&params[i], &grads[i], &exp_avg[i], &exp_avg_sq[i]}) {
      TORCH_CHECK(t->device().is_cpu() && t->is_contiguous() && t->scalar_type() == at::kFloat &&
                      t->numel() == params[i].numel(),
                  "adam_step: contiguous CPU float32 tensors of one size per group");
    }
    TORCH_CHECK(step[i] >= 1, "adam_step: steps count from 1");
    const double c1 = 1.0 - std::pow(b1, double(step[i]));
    groups.push_back({params[i].data_ptr<float>(), grads[i].data_ptr<float>(), exp_avg[i].data_ptr<float>(),
                      exp_avg_sq[i].data_ptr<float>(), params[i].numel(), float(lr[i] / c1),
                      float(std::sqrt(1.0 - std::pow(b2, double(step[i]))))});
  }
  const Consts kc{float(1.0 - b1), float(b2), float(1.0 - b2), float(eps)};
  static thread_local std::vector<float> scratch;  // the new parameters, kept between calls
  int64_t total = 0;
  for (const auto& gr : groups) total += gr.n;
  if (int64_t(scratch.size()) < total) scratch.resize(total);
  std::atomic<bool> finite{true};
  int64_t at = 0;
  for (const auto& gr : groups) {  // moments in place, new parameters aside
    float* p_new = scratch.data() + at;
    at::parallel_for(0, gr.n, 65536, [&](int64_t lo, int64_t hi) {
      if (update(gr, kc, p_new, lo, hi)) finite = false;
    });
    at += gr.n;
  }
  if (!finite) return false;
  at = 0;
  for (const auto& gr : groups) {
    std::copy(scratch.data() + at, scratch.data() + at + gr.n, gr.p);
    at += gr.n;
  }
  return true;
}
