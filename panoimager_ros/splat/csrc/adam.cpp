// One Adam step of all the fit's parameter tensors, applied only when every updated value is finite:
// the C++ twin of optim.Adam.step plus the fit's snapshot / check / restore (optim.Adam.step is its oracle).
//
// Per element, in the order of torch's per-tensor Adam (lerp_, mul_ + addcmul_, sqrt / c2 + eps, addcdiv_):
//   m <- m + (1 - b1) (g - m),  v <- b2 v + (1 - b2) g^2,  p <- p - lr / (1 - b1^t) m / (sqrt(v) / sqrt(1 - b2^t) + eps)
// Pass 1 computes the new p of every element and writes nothing; pass 2, only when all are finite, writes
// m, v and p. So a bad step leaves parameters and moments as they were, with no copy of them.
#include "kernels.h"

#include <ATen/Parallel.h>

#include <atomic>
#include <cmath>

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

inline void update(float p, float g, float& m, float& v, const Group& gr, float a1, float b2, float a2, float eps,
                   float& p_new) {
  m = m + a1 * (g - m);
  v = v * b2 + a2 * (g * g);
  p_new = p + (-gr.lr_c1) * (m / (std::sqrt(v) / gr.c2 + eps));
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
  const float a1 = float(1.0 - b1), fb2 = float(b2), a2 = float(1.0 - b2), feps = float(eps);
  std::atomic<bool> finite{true};
  for (const auto& gr : groups) {  // pass 1: would every new value be finite?
    at::parallel_for(0, gr.n, 16384, [&](int64_t lo, int64_t hi) {
      bool ok = true;
      for (int64_t j = lo; j < hi; ++j) {
        float m = gr.m[j], v = gr.v[j], p_new;
        update(gr.p[j], gr.g[j], m, v, gr, a1, fb2, a2, feps, p_new);
        ok &= std::isfinite(p_new);
      }
      if (!ok) finite = false;
    });
  }
  if (!finite) return false;
  for (const auto& gr : groups) {  // pass 2: apply
    at::parallel_for(0, gr.n, 16384, [&](int64_t lo, int64_t hi) {
      for (int64_t j = lo; j < hi; ++j) update(gr.p[j], gr.g[j], gr.m[j], gr.v[j], gr, a1, fb2, a2, feps, gr.p[j]);
    });
  }
  return true;
}
