// EWA projection of 3D Gaussians (forward and hand-written backward), the C++ twin of
// rasterize_ref.project_gaussians (same formulas, same operation order where it matters):
//
//   q_n   = q / max(|q|, 1e-12),  R_q = rotmat(q_n),  M = R_q diag(s),  Sigma = M M^T
//   p     = R_cw m + t_cw                        (camera frame; z = p_z is the depth)
//   z_s   = z if z > near else 1                 (culled rows stay finite)
//   t_x   = z_s clamp(p_x / z_s, -lim_xn, lim_xp), t_y likewise (the FRUSTUM_CLAMP limits)
//   J     = [[fx / z_s, 0, -fx t_x / z_s^2], [0, fy / z_s, -fy t_y / z_s^2]]   (d(u, v) / dp)
//   cov2d = (J R_cw) Sigma (J R_cw)^T,  a = cov00 + eps2d,  b = cov01,  c = cov11 + eps2d
//   det   = max(a c - b^2, 1e-12),  conic = (c, -b, a) / det
//   means2d = (fx p_x / z_s + cx, fy p_y / z_s + cy);  radii / visible as in the reference.
//
// One loop over Gaussians (at::parallel_for, torch's threads). The backward recomputes the
// forward intermediates per Gaussian and applies the chain rule by hand, as autograd would
// through the PyTorch ops: no gradient through a clamped coordinate of t_x / t_y, nor through
// a clamped det or a clamped |q|, nor to z through z_s on culled rows (exactly on a clamp
// limit autograd would pass half the gradient, the kernel none: a measure-zero difference).
// The gradient of cam_from_world (optional) is written per Gaussian and summed serially
// (reproducible for any thread count). K gets no gradient (the Python side falls back).
#include "kernels.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>

namespace {

constexpr int64_t kGrain = 1024;  // Gaussians per parallel chunk
constexpr int kCamCols = 12;      // d cam_from_world[:3, :4] per Gaussian, row-major

// Camera and image constants, in the working precision.
template <typename T>
struct Cam {
  T R[9], t[3];                         // cam_from_world rotation (row-major) and translation
  T fx, fy, cx, cy;                     // intrinsics
  T lim_xp, lim_xn, lim_yp, lim_yn;     // Jacobian clamp limits on x / z and y / z
  T width, height, near, eps2d;
};

// Per-Gaussian forward intermediates (all the backward needs).
template <typename T>
struct Fwd {
  T m[3], p[3];         // world mean, camera-frame mean
  bool in_front;        // z > near
  T zs;                 // z or 1
  bool free_x, free_y;  // x / z (y / z) strictly inside its clamp: gradient flows to it
  T clx, cly;           // clamp(x / z_s), clamp(y / z_s)
  T tx, ty;             // z_s clx, z_s cly: the Jacobian point
  T J[4];               // J00, J02, J11, J12 (J01 = J10 = 0)
  T JW[6];              // J R_cw [2, 3]
  T qn[4], qnorm;       // normalised quaternion (w, x, y, z) and max(|q|, 1e-12)
  bool norm_clamped;    // |q| < 1e-12
  T Rq[9], s[3], M[9];  // R_q, scales, M = R_q diag(s)
  T S[9];               // Sigma = M M^T
  T A[6];               // JW Sigma [2, 3]
  T a, b, c;            // dilated 2D covariance entries
  T det;                // max(a c - b^2, 1e-12)
  bool det_clamped;     // a c - b^2 < 1e-12 (no gradient through det)
};

template <typename T>
Cam<T> make_cam(const at::Tensor& cam, const at::Tensor& K, int64_t width, int64_t height, double near,
                double eps2d, double frustum_clamp) {
  Cam<T> c;
  const T* pc = cam.data_ptr<T>();
  const T* pk = K.data_ptr<T>();
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) c.R[3 * i + j] = pc[4 * i + j];
    c.t[i] = pc[4 * i + 3];
  }
  c.fx = pk[0], c.fy = pk[4], c.cx = pk[2], c.cy = pk[5];
  const T w = T(width), h = T(height), extra = T(frustum_clamp - 1.0);
  const T tan_x = T(0.5) * w / c.fx, tan_y = T(0.5) * h / c.fy;  // half-FoV tangents
  c.lim_xp = (T(width - 0.5) - c.cx) / c.fx + extra * tan_x;    // image border + 0.3 half-FoV
  c.lim_xn = (c.cx + T(0.5)) / c.fx + extra * tan_x;
  c.lim_yp = (T(height - 0.5) - c.cy) / c.fy + extra * tan_y;
  c.lim_yn = (c.cy + T(0.5)) / c.fy + extra * tan_y;
  c.width = w, c.height = h, c.near = T(near), c.eps2d = T(eps2d);
  return c;
}

// q_n = q / max(|q|, 1e-12) and R_q = rotmat(q_n) (model.quat_wxyz_to_rotmat).
template <typename T>
void quat_rotation(const T* q, Fwd<T>& f) {
  const T n = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
  f.norm_clamped = !(n >= T(1e-12));
  f.qnorm = f.norm_clamped ? T(1e-12) : n;
  for (int i = 0; i < 4; ++i) f.qn[i] = q[i] / f.qnorm;
  const T w = f.qn[0], x = f.qn[1], y = f.qn[2], z = f.qn[3];
  const T r[9] = {1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
                  2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
                  2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)};
  for (int i = 0; i < 9; ++i) f.Rq[i] = r[i];
}

// p = R_cw m + t_cw, z_s, the clamped point (t_x, t_y) and the EWA Jacobian J at it.
template <typename T>
void camera_jacobian(const Cam<T>& c, Fwd<T>& f) {
  for (int i = 0; i < 3; ++i) {
    f.p[i] = c.R[3 * i] * f.m[0] + c.R[3 * i + 1] * f.m[1] + c.R[3 * i + 2] * f.m[2] + c.t[i];
  }
  f.in_front = f.p[2] > c.near;
  f.zs = f.in_front ? f.p[2] : T(1);
  const T ux = f.p[0] / f.zs, uy = f.p[1] / f.zs;
  f.free_x = ux > -c.lim_xn && ux < c.lim_xp;
  f.free_y = uy > -c.lim_yn && uy < c.lim_yp;
  f.clx = std::min(std::max(ux, -c.lim_xn), c.lim_xp);
  f.cly = std::min(std::max(uy, -c.lim_yn), c.lim_yp);
  f.tx = f.zs * f.clx;
  f.ty = f.zs * f.cly;
  const T zs2 = f.zs * f.zs;
  f.J[0] = c.fx / f.zs, f.J[1] = -c.fx * f.tx / zs2;  // row u: d/dp_x, d/dp_z
  f.J[2] = c.fy / f.zs, f.J[3] = -c.fy * f.ty / zs2;  // row v: d/dp_y, d/dp_z
  for (int j = 0; j < 3; ++j) {
    f.JW[j] = f.J[0] * c.R[j] + f.J[1] * c.R[6 + j];
    f.JW[3 + j] = f.J[2] * c.R[3 + j] + f.J[3] * c.R[6 + j];
  }
}

// Sigma = M M^T with M = R_q diag(s); A = JW Sigma; the dilated cov2d = A JW^T and its det.
template <typename T>
void covariances(const Cam<T>& c, Fwd<T>& f) {
  for (int i = 0; i < 9; ++i) f.M[i] = f.Rq[i] * f.s[i % 3];
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      f.S[3 * i + j] = f.M[3 * i] * f.M[3 * j] + f.M[3 * i + 1] * f.M[3 * j + 1] + f.M[3 * i + 2] * f.M[3 * j + 2];
    }
  }
  for (int r = 0; r < 2; ++r) {
    for (int j = 0; j < 3; ++j) {
      f.A[3 * r + j] = f.JW[3 * r] * f.S[j] + f.JW[3 * r + 1] * f.S[3 + j] + f.JW[3 * r + 2] * f.S[6 + j];
    }
  }
  const T* A = f.A;
  const T* B = f.JW;
  f.a = A[0] * B[0] + A[1] * B[1] + A[2] * B[2] + c.eps2d;
  f.b = A[0] * B[3] + A[1] * B[4] + A[2] * B[5];
  f.c = A[3] * B[3] + A[4] * B[4] + A[5] * B[5] + c.eps2d;
  const T raw = f.a * f.c - f.b * f.b;
  f.det_clamped = !(raw >= T(1e-12));
  f.det = f.det_clamped ? T(1e-12) : raw;
}

template <typename T>
Fwd<T> forward_one(const Cam<T>& c, const T* means, const T* quats, const T* scales, int64_t g) {
  Fwd<T> f;
  for (int i = 0; i < 3; ++i) f.m[i] = means[3 * g + i], f.s[i] = scales[3 * g + i];
  quat_rotation(quats + 4 * g, f);
  camera_jacobian(c, f);
  covariances(c, f);
  return f;
}

// Outputs of one Gaussian: means2d, conic, depth, radius and visibility (reference formulas).
template <typename T>
void write_outputs(const Cam<T>& c, const Fwd<T>& f, int64_t g, T* m2d, T* con, T* depth, int64_t* radii,
                   bool* visible) {
  const T u = c.fx * f.p[0] / f.zs + c.cx, v = c.fy * f.p[1] / f.zs + c.cy;
  m2d[2 * g] = u, m2d[2 * g + 1] = v;
  con[3 * g] = f.c / f.det, con[3 * g + 1] = -f.b / f.det, con[3 * g + 2] = f.a / f.det;
  depth[g] = f.p[2];
  const T mid = T(0.5) * (f.a + f.c);
  const T lam = mid + std::sqrt(std::max(mid * mid - f.det, T(0.1)));
  const T r = std::ceil(T(3) * std::sqrt(lam));
  const bool on_screen = (u + r > T(-0.5)) && (u - r < c.width - T(0.5)) && (v + r > T(-0.5)) &&
                         (v - r < c.height - T(0.5));
  const bool vis = f.in_front && on_screen && f.det > T(1e-12) && std::isfinite(u) && std::isfinite(v);
  visible[g] = vis;
  radii[g] = vis ? static_cast<int64_t>(r) : 0;
}

template <typename T>
void forward_all(const Cam<T>& c, const at::Tensor& means, const at::Tensor& quats, const at::Tensor& scales,
                 std::vector<at::Tensor>& out) {
  const T *pm = means.data_ptr<T>(), *pq = quats.data_ptr<T>(), *ps = scales.data_ptr<T>();
  T *m2d = out[0].data_ptr<T>(), *con = out[1].data_ptr<T>(), *dep = out[2].data_ptr<T>();
  int64_t* rad = out[3].data_ptr<int64_t>();
  bool* vis = out[4].data_ptr<bool>();
  at::parallel_for(0, means.size(0), kGrain, [&](int64_t lo, int64_t hi) {
    for (int64_t g = lo; g < hi; ++g) write_outputs(c, forward_one(c, pm, pq, ps, g), g, m2d, con, dep, rad, vis);
  });
}

// Per-Gaussian gradients being accumulated by the backward.
template <typename T>
struct Grad {
  T a, b, c;     // d/d(a, b, c) of the dilated 2D covariance
  T JW[6];       // d/d(J R_cw)
  T J[4];        // d/d(J00, J02, J11, J12)
  T Rq[9];       // d/d R_q
  T p[3], zs;    // d/dp and d/dz_s
  T R[9], t[3];  // d/d R_cw, d/d t_cw (this Gaussian's share)
};

// conic = (c, -b, a) / det, det = a c - b^2 (unless clamped) -> d/d(a, b, c).
template <typename T>
void conic_grad(const Fwd<T>& f, const T* gcon, Grad<T>& g) {
  const T inv = T(1) / f.det;
  g.a = gcon[2] * inv, g.b = -gcon[1] * inv, g.c = gcon[0] * inv;
  if (f.det_clamped) return;
  const T gdet = -(gcon[0] * f.c - gcon[1] * f.b + gcon[2] * f.a) * inv * inv;
  g.a += gdet * f.c, g.c += gdet * f.a, g.b += T(-2) * f.b * gdet;
}

// cov2d = JW Sigma JW^T, Sigma = M M^T, M = R_q diag(s). With G = dL/dcov2d = [[ga, gb], [0, gc]]
// (b is read from cov01 only) and Gs = G + G^T: dJW = Gs JW Sigma = Gs A, dM = JW^T Gs JW M.
template <typename T>
void covariance_grad(const Fwd<T>& f, Grad<T>& g, T* gscale) {
  const T Gs[4] = {T(2) * g.a, g.b, g.b, T(2) * g.c};
  T B[6];  // Gs JW [2, 3]
  for (int r = 0; r < 2; ++r) {
    for (int j = 0; j < 3; ++j) {
      g.JW[3 * r + j] = Gs[2 * r] * f.A[j] + Gs[2 * r + 1] * f.A[3 + j];
      B[3 * r + j] = Gs[2 * r] * f.JW[j] + Gs[2 * r + 1] * f.JW[3 + j];
    }
  }
  T dS[9];  // JW^T Gs JW (symmetric part of dL/dSigma, doubled)
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) dS[3 * i + j] = f.JW[i] * B[j] + f.JW[3 + i] * B[3 + j];
  }
  for (int k = 0; k < 3; ++k) gscale[k] = T(0);
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      const T dM = dS[3 * i] * f.M[j] + dS[3 * i + 1] * f.M[3 + j] + dS[3 * i + 2] * f.M[6 + j];
      g.Rq[3 * i + j] = dM * f.s[j];   // M_ij = R_ij s_j
      gscale[j] += dM * f.Rq[3 * i + j];
    }
  }
}

// R_q(q_n) -> d/dq_n, then through q_n = q / max(|q|, 1e-12) -> d/dq.
template <typename T>
void quat_grad(const Fwd<T>& f, const Grad<T>& g, T* gq) {
  const T w = f.qn[0], x = f.qn[1], y = f.qn[2], z = f.qn[3];
  const T* G = g.Rq;
  const T gn[4] = {
      T(2) * (-z * G[1] + y * G[2] + z * G[3] - x * G[5] - y * G[6] + x * G[7]),
      T(2) * (y * G[1] + z * G[2] + y * G[3] - T(2) * x * G[4] - w * G[5] + z * G[6] + w * G[7] - T(2) * x * G[8]),
      T(2) * (-T(2) * y * G[0] + x * G[1] + w * G[2] + x * G[3] + z * G[5] - w * G[6] + z * G[7] - T(2) * y * G[8]),
      T(2) * (-T(2) * z * G[0] - w * G[1] + x * G[2] + w * G[3] - T(2) * z * G[4] + y * G[5] + x * G[6] + y * G[7])};
  // d(q / n)/dq = (I - q_n q_n^T) / n when |q| is not clamped, I / 1e-12 otherwise
  const T dot = f.norm_clamped ? T(0) : gn[0] * w + gn[1] * x + gn[2] * y + gn[3] * z;
  for (int i = 0; i < 4; ++i) gq[i] = (gn[i] - dot * f.qn[i]) / f.qnorm;
}

// JW = J R_cw -> d/dJ and d/dR_cw (share 1).
template <typename T>
void jw_grad(const Cam<T>& c, const Fwd<T>& f, Grad<T>& g) {
  const T* d = g.JW;
  g.J[0] = d[0] * c.R[0] + d[1] * c.R[1] + d[2] * c.R[2];  // J00: row u, R row x
  g.J[1] = d[0] * c.R[6] + d[1] * c.R[7] + d[2] * c.R[8];  // J02: row u, R row z
  g.J[2] = d[3] * c.R[3] + d[4] * c.R[4] + d[5] * c.R[5];  // J11: row v, R row y
  g.J[3] = d[3] * c.R[6] + d[4] * c.R[7] + d[5] * c.R[8];  // J12: row v, R row z
  for (int j = 0; j < 3; ++j) {  // dR = J^T dJW
    g.R[j] = f.J[0] * d[j];
    g.R[3 + j] = f.J[2] * d[3 + j];
    g.R[6 + j] = f.J[1] * d[j] + f.J[3] * d[3 + j];
  }
}

// J(t_x, t_y, z_s), t = z_s clamp(p / z_s), means2d = f p / z_s + c -> d/dp (x, y) and d/dz_s.
template <typename T>
void jacobian_grad(const Cam<T>& c, const Fwd<T>& f, const T* gm2d, Grad<T>& g) {
  const T zs = f.zs, zs2 = zs * zs, zs3 = zs2 * zs;
  g.zs = -g.J[0] * c.fx / zs2 - g.J[2] * c.fy / zs2 + g.J[1] * T(2) * c.fx * f.tx / zs3 +
         g.J[3] * T(2) * c.fy * f.ty / zs3;
  const T gtx = -g.J[1] * c.fx / zs2, gty = -g.J[3] * c.fy / zs2;
  g.zs += gtx * f.clx + gty * f.cly;  // t = z_s clamp(.)
  // the ratio p / z_s: through the clamp (when free) and through means2d
  const T gux = (f.free_x ? gtx * zs : T(0)) + gm2d[0] * c.fx;
  const T guy = (f.free_y ? gty * zs : T(0)) + gm2d[1] * c.fy;
  g.p[0] = gux / zs, g.p[1] = guy / zs;
  g.zs += -gux * f.p[0] / zs2 - guy * f.p[1] / zs2;
}

// One Gaussian's backward: gradients of its mean, quaternion and scales (and its cam share).
template <typename T>
void backward_one(const Cam<T>& c, const Fwd<T>& f, const T* gm2d, const T* gcon, T gdepth, T* gm, T* gq,
                  T* gs, T* gcam) {
  Grad<T> g;
  conic_grad(f, gcon, g);
  covariance_grad(f, g, gs);
  quat_grad(f, g, gq);
  jw_grad(c, f, g);
  jacobian_grad(c, f, gm2d, g);
  g.p[2] = gdepth + (f.in_front ? g.zs : T(0));  // depth = z; z_s = z only in front
  for (int j = 0; j < 3; ++j) gm[j] = c.R[j] * g.p[0] + c.R[3 + j] * g.p[1] + c.R[6 + j] * g.p[2];  // R^T dp
  if (gcam == nullptr) return;
  for (int i = 0; i < 3; ++i) {  // dR += dp m^T, dt = dp
    for (int j = 0; j < 3; ++j) gcam[4 * i + j] = g.R[3 * i + j] + g.p[i] * f.m[j];
    gcam[4 * i + 3] = g.p[i];
  }
}

template <typename T>
void backward_all(const Cam<T>& c, const std::vector<at::Tensor>& in, const std::vector<at::Tensor>& grads_out,
                  std::vector<at::Tensor>& g, at::Tensor* cam_rows) {
  const T *pm = in[0].data_ptr<T>(), *pq = in[1].data_ptr<T>(), *ps = in[2].data_ptr<T>();
  const T *gm2d = grads_out[0].data_ptr<T>(), *gcon = grads_out[1].data_ptr<T>();
  const T* gdep = grads_out[2].data_ptr<T>();
  T *gm = g[0].data_ptr<T>(), *gq = g[1].data_ptr<T>(), *gs = g[2].data_ptr<T>();
  T* gc = cam_rows == nullptr ? nullptr : cam_rows->data_ptr<T>();
  at::parallel_for(0, in[0].size(0), kGrain, [&](int64_t lo, int64_t hi) {
    for (int64_t k = lo; k < hi; ++k) {
      const Fwd<T> f = forward_one(c, pm, pq, ps, k);
      backward_one(c, f, gm2d + 2 * k, gcon + 3 * k, gdep[k], gm + 3 * k, gq + 4 * k, gs + 3 * k,
                   gc == nullptr ? nullptr : gc + kCamCols * k);
    }
  });
}

// Serial sum of the per-Gaussian cam rows [N, 12] into d cam_from_world [4, 4] (bottom row 0).
template <typename T>
at::Tensor sum_cam_rows(const at::Tensor& rows) {
  auto out = at::zeros({4, 4}, rows.options());
  T* po = out.data_ptr<T>();
  const T* pr = rows.data_ptr<T>();
  for (int64_t k = 0; k < rows.size(0); ++k) {
    for (int i = 0; i < kCamCols; ++i) po[i] += pr[kCamCols * k + i];
  }
  return out;
}

void check_inputs(const std::vector<at::Tensor>& ts) {
  for (const auto& t : ts) {
    TORCH_CHECK(t.device().is_cpu() && t.is_contiguous(), "projection: contiguous CPU tensors expected");
    TORCH_CHECK(t.scalar_type() == ts[0].scalar_type(), "projection: one floating dtype expected");
  }
  const int64_t n = ts[0].size(0);
  TORCH_CHECK(ts[0].dim() == 2 && ts[0].size(1) == 3, "means: [N, 3]");
  TORCH_CHECK(ts[1].dim() == 2 && ts[1].size(0) == n && ts[1].size(1) == 4, "quats_wxyz: [N, 4]");
  TORCH_CHECK(ts[2].dim() == 2 && ts[2].size(0) == n && ts[2].size(1) == 3, "scales: [N, 3]");
  TORCH_CHECK(ts[3].numel() == 16 && ts[4].numel() == 9, "cam_from_world [4, 4], K [3, 3]");
}

}  // namespace

std::vector<at::Tensor> project_forward(at::Tensor means, at::Tensor quats, at::Tensor scales, at::Tensor cam,
                                        at::Tensor K, int64_t width, int64_t height, double near, double eps2d,
                                        double frustum_clamp) {
  check_inputs({means, quats, scales, cam, K});
  const int64_t n = means.size(0);
  std::vector<at::Tensor> out = {at::empty({n, 2}, means.options()), at::empty({n, 3}, means.options()),
                                 at::empty({n}, means.options()), at::empty({n}, means.options().dtype(at::kLong)),
                                 at::empty({n}, means.options().dtype(at::kBool))};
  AT_DISPATCH_FLOATING_TYPES(means.scalar_type(), "project_forward", [&] {
    const Cam<scalar_t> c = make_cam<scalar_t>(cam, K, width, height, near, eps2d, frustum_clamp);
    forward_all<scalar_t>(c, means, quats, scales, out);
  });
  return out;
}

std::vector<at::Tensor> project_backward(at::Tensor means, at::Tensor quats, at::Tensor scales, at::Tensor cam,
                                         at::Tensor K, at::Tensor g_m2d, at::Tensor g_con, at::Tensor g_depth,
                                         int64_t width, int64_t height, double near, double eps2d,
                                         double frustum_clamp, bool cam_grad) {
  check_inputs({means, quats, scales, cam, K, g_m2d, g_con, g_depth});
  const int64_t n = means.size(0);
  TORCH_CHECK(g_m2d.numel() == 2 * n && g_con.numel() == 3 * n && g_depth.numel() == n, "output grads: [N, .]");
  std::vector<at::Tensor> g = {at::empty_like(means), at::empty_like(quats), at::empty_like(scales)};
  at::Tensor rows = cam_grad ? at::empty({n, kCamCols}, means.options()) : at::Tensor();
  at::Tensor g_cam;
  AT_DISPATCH_FLOATING_TYPES(means.scalar_type(), "project_backward", [&] {
    const Cam<scalar_t> c = make_cam<scalar_t>(cam, K, width, height, near, eps2d, frustum_clamp);
    backward_all<scalar_t>(c, {means, quats, scales}, {g_m2d, g_con, g_depth}, g, cam_grad ? &rows : nullptr);
    if (cam_grad) g_cam = sum_cam_rows<scalar_t>(rows);
  });
  g.push_back(cam_grad ? g_cam : at::zeros({4, 4}, means.options()));
  return g;
}
