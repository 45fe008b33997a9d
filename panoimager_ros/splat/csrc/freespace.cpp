// The votes of the prior's free-space check (prior/consistency.py, whose _votes is the test oracle), for
// one panorama's charts at once: world points X [M, 3] against charts j = 0..J-1 of one size (h, w).
// Chart j projects X (cam = R_j X + t_j, u = fx x / z + cx, v likewise, rounded half to even); where it
// lands inside, with z > 1e-6, the 3x3 nearest / farthest confident depth there (near_j, far_j; 0: none)
//   supports X  when far > 0 and near (1 - tol) <= z <= far (1 + tol),
//   contradicts X when far > 0, near > 0 and z < near (1 - tol).
// A point's votes are OR-ed over the charts. It lives with the other CPU kernels; core/pipeline hands it to
// the prior's check (the prior layer does not import the fit's).
#include "kernels.h"

#include <ATen/Parallel.h>

#include <cmath>

std::vector<at::Tensor> free_space_votes(at::Tensor pts, at::Tensor poses, at::Tensor ks, at::Tensor near,
                                         at::Tensor far, double tol) {
  for (const auto* t : {&pts, &poses, &ks, &near, &far}) {
    TORCH_CHECK(t->device().is_cpu() && t->is_contiguous() && t->scalar_type() == at::kDouble,
                "free_space_votes: contiguous CPU float64 tensors expected");
  }
  const int64_t m = pts.size(0), nj = poses.size(0);
  TORCH_CHECK(pts.dim() == 2 && pts.size(1) == 3 && poses.dim() == 3 && poses.size(1) == 4 && poses.size(2) == 4 &&
                  ks.dim() == 3 && ks.size(0) == nj && near.dim() == 3 && near.size(0) == nj &&
                  far.sizes() == near.sizes(),
              "free_space_votes: pts [M, 3], poses [J, 4, 4], K [J, 3, 3], near / far [J, h, w]");
  const int64_t h = near.size(1), w = near.size(2);
  auto sup = at::zeros({m}, at::kBool), con = at::zeros({m}, at::kBool);
  const double *p = pts.data_ptr<double>(), *ps = poses.data_ptr<double>(), *k = ks.data_ptr<double>();
  const double *lo_map = near.data_ptr<double>(), *hi_map = far.data_ptr<double>();
  bool *s_out = sup.data_ptr<bool>(), *c_out = con.data_ptr<bool>();
  at::parallel_for(0, m, 1024, [&](int64_t a, int64_t b) {
    for (int64_t i = a; i < b; ++i) {
      const double x = p[3 * i], y = p[3 * i + 1], z0 = p[3 * i + 2];
      bool s = false, c = false;
      for (int64_t j = 0; j < nj; ++j) {
        const double* r = ps + 16 * j;
        const double* kj = k + 9 * j;
        const double cz = r[8] * x + r[9] * y + r[10] * z0 + r[11];
        if (!(cz > 1e-6)) continue;
        const double cx = r[0] * x + r[1] * y + r[2] * z0 + r[3], cy = r[4] * x + r[5] * y + r[6] * z0 + r[7];
        const double u = std::nearbyint(kj[0] * cx / cz + kj[2]), v = std::nearbyint(kj[4] * cy / cz + kj[5]);
        if (!(u >= 0 && u < double(w) && v >= 0 && v < double(h))) continue;
        const int64_t at = j * h * w + static_cast<int64_t>(v) * w + static_cast<int64_t>(u);
        const double lo = lo_map[at], hi = hi_map[at];
        if (!(hi > 0)) continue;
        s = s || (cz >= lo * (1 - tol) && cz <= hi * (1 + tol));
        c = c || (lo > 0 && cz < lo * (1 - tol));
      }
      s_out[i] = s;
      c_out[i] = c;
    }
  });
  return {sup, con};
}
