// The fit's photometric term l_pho = (1 - lam) L1 + lam (1 - SSIM) and its gradient, in one pass:
// the C++ twin of losses.photometric_loss (its test oracle), for [H, W, C] images on the CPU.
//
//   L1    = mean_{h,w,c} w |x - y|
//   DSSIM = mean_{h,w} w (1 - mean_c S_c),  S_c = (2 m1 mu_y + C1)(2 sxy + C2) / ((m1^2 + mu_y^2 + C1)(sxx + syy + C2))
//   m1 = B(x), m2 = B(x^2), m3 = B(x y), sxx = m2 - m1^2, sxy = m3 - m1 mu_y,
//
// B = the separable Gaussian window with zero padding (rows, then columns); mu_y and syy, the
// target's own statistics, come from the caller (losses.ssim_target). With g = -lam w / (H W C),
//   dx = (1 - lam) w sign(x - y) / (H W C) + B*(g dS/dm1) + 2 x B*(g dS/dm2) + y B*(g dS/dm3),
// B* = B with the taps reversed (its adjoint). The forward computes the gradient too (the fit
// always needs it), so the backward is one multiplication. Both passes of B are sums of shifted
// rows (contiguous, vectorisable); rows run on torch's threads, and the loss sums are taken per
// row in double and added in row order, so the result does not depend on the thread count.
#include "kernels.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <vector>

namespace {

// out[h, j] = sum_t taps[t] in[h, j + (t - p) q] over the row's W*Q values (a shift of whole pixels: the
// zero padding is exactly "j + (t - p) q outside [0, W q)"), then the same along the columns.
template <typename T>
void blur(const T* in, T* tmp, T* out, const T* taps, int64_t k, int64_t h, int64_t wq, int64_t q) {
  const int64_t p = k / 2;
  at::parallel_for(0, h, 8, [&](int64_t lo, int64_t hi) {
    for (int64_t r = lo; r < hi; ++r) {
      const T* src = in + r * wq;
      T* dst = tmp + r * wq;
      std::fill(dst, dst + wq, T(0));
      for (int64_t t = 0; t < k; ++t) {
        const int64_t s = (t - p) * q;  // dst[j] += taps[t] src[j + s]
        const int64_t j0 = std::max<int64_t>(0, -s), j1 = std::min<int64_t>(wq, wq - s);
        const T a = taps[t];
        for (int64_t j = j0; j < j1; ++j) dst[j] += a * src[j + s];
      }
    }
  });
  at::parallel_for(0, h, 8, [&](int64_t lo, int64_t hi) {
    for (int64_t r = lo; r < hi; ++r) {
      T* dst = out + r * wq;
      std::fill(dst, dst + wq, T(0));
      for (int64_t t = 0; t < k; ++t) {
        const int64_t rr = r + t - p;
        if (rr < 0 || rr >= h) continue;
        const T a = taps[t];
        const T* src = tmp + rr * wq;
        for (int64_t j = 0; j < wq; ++j) dst[j] += a * src[j];
      }
    }
  });
}

template <typename T>
struct Images {
  const T* x;     // [H, W, C] prediction
  const T* y;     // [H, W, C] target
  const T* mu_y;  // [H, W, C] B(y)
  const T* syy;   // [H, W, C] B(y^2) - mu_y^2
  const T* w;     // [H, W] pixel weight, or nullptr (= 1)
  int64_t h, wd, c;
};

// The moments' input: per pixel [x_0..x_C, x^2, x y] (Q = 3C values).
template <typename T>
void moment_inputs(const Images<T>& im, T* m) {
  const int64_t c = im.c, n = im.h * im.wd;
  at::parallel_for(0, n, 1024, [&](int64_t lo, int64_t hi) {
    for (int64_t i = lo; i < hi; ++i) {
      for (int64_t ch = 0; ch < c; ++ch) {
        const T xv = im.x[i * c + ch];
        m[i * 3 * c + ch] = xv;
        m[i * 3 * c + c + ch] = xv * xv;
        m[i * 3 * c + 2 * c + ch] = xv * im.y[i * c + ch];
      }
    }
  });
}

// Per row: the L1 and DSSIM sums (weighted) and, with grad, g dS/dm1..3 into d (same layout as the moments)
// and the L1 gradient into dx.
template <typename T>
void ssim_rows(const Images<T>& im, const T* mom, double lam, double norm, double c1, double c2, bool grad, T* d,
               T* dx, double* l1_rows, double* ssim_rows_sum) {
  const int64_t c = im.c, wd = im.wd;
  at::parallel_for(0, im.h, 8, [&](int64_t lo, int64_t hi) {
    for (int64_t r = lo; r < hi; ++r) {
      double l1 = 0.0, dssim = 0.0;
      for (int64_t col = 0; col < wd; ++col) {
        const int64_t i = r * wd + col;
        const T wt = im.w ? im.w[i] : T(1);
        const T g = T(-lam * norm) * wt;  // dDSSIM/dS_c (norm = 1 / (H W C))
        T s_sum = 0;
        for (int64_t ch = 0; ch < c; ++ch) {
          const int64_t e = i * c + ch, b = i * 3 * c;
          const T diff = im.x[e] - im.y[e];
          l1 += double(wt * std::abs(diff));
          const T m1 = mom[b + ch], m2 = mom[b + c + ch], m3 = mom[b + 2 * c + ch];
          const T my = im.mu_y[e];
          const T a1 = T(2) * m1 * my + T(c1), a2 = T(2) * (m3 - m1 * my) + T(c2);
          const T b1 = m1 * m1 + my * my + T(c1), b2 = (m2 - m1 * m1) + im.syy[e] + T(c2);
          const T den = b1 * b2, s = a1 * a2 / den;
          s_sum += s;
          if (grad) {
            const T ds_dm1 = (a2 - a1) * T(2) * my / den - s * T(2) * m1 / b1 + s * T(2) * m1 / b2;
            d[b + ch] = g * ds_dm1;
            d[b + c + ch] = -g * s / b2;
            d[b + 2 * c + ch] = g * T(2) * a1 / den;
            const T sg = diff > 0 ? T(1) : (diff < 0 ? T(-1) : T(0));
            dx[e] = T((1.0 - lam) * norm) * wt * sg;
          }
        }
        dssim += double(wt) * (1.0 - double(s_sum) / double(c));
      }
      l1_rows[r] = l1;
      ssim_rows_sum[r] = dssim;
    }
  });
}

template <typename T>
double photometric(const Images<T>& im, const T* taps, int64_t k, double lam, double c1, double c2, bool grad,
                   T* dx) {
  const int64_t c = im.c, q = 3 * c, n = im.h * im.wd, wq = im.wd * q;
  std::vector<T> mom_in(n * q), tmp(n * q), mom(n * q), d(grad ? n * q : 0);
  std::vector<double> l1_rows(im.h), ssim_rows_sum(im.h);
  const double norm = 1.0 / double(n * c);
  if (lam > 0) {
    moment_inputs(im, mom_in.data());
    blur(mom_in.data(), tmp.data(), mom.data(), taps, k, im.h, wq, q);
    ssim_rows(im, mom.data(), lam, norm, c1, c2, grad, d.data(), dx, l1_rows.data(), ssim_rows_sum.data());
  } else {  // L1 only
    at::parallel_for(0, im.h, 8, [&](int64_t lo, int64_t hi) {
      for (int64_t r = lo; r < hi; ++r) {
        double l1 = 0.0;
        for (int64_t e = r * im.wd * c; e < (r + 1) * im.wd * c; ++e) {
          const T wt = im.w ? im.w[e / c] : T(1);
          const T diff = im.x[e] - im.y[e];
          l1 += double(wt * std::abs(diff));
          if (grad) dx[e] = T(norm) * wt * (diff > 0 ? T(1) : (diff < 0 ? T(-1) : T(0)));
        }
        l1_rows[r] = l1;
        ssim_rows_sum[r] = 0.0;
      }
    });
  }
  double l1 = 0.0, dssim = 0.0;
  for (int64_t r = 0; r < im.h; ++r) {
    l1 += l1_rows[r];
    dssim += ssim_rows_sum[r];
  }
  const double loss = (1.0 - lam) * l1 * norm + (lam > 0 ? lam * dssim / double(n) : 0.0);
  if (grad && lam > 0) {  // back through the window: B* of the three coefficient maps, then the chain rule
    std::vector<T> rev(taps, taps + k);
    std::reverse(rev.begin(), rev.end());
    blur(d.data(), tmp.data(), mom.data(), rev.data(), k, im.h, wq, q);
    at::parallel_for(0, n, 1024, [&](int64_t lo, int64_t hi) {
      for (int64_t i = lo; i < hi; ++i) {
        for (int64_t ch = 0; ch < c; ++ch) {
          const int64_t e = i * c + ch, b = i * q;
          dx[e] += mom[b + ch] + T(2) * im.x[e] * mom[b + c + ch] + im.y[e] * mom[b + 2 * c + ch];
        }
      }
    });
  }
  return loss;
}

}  // namespace

std::vector<at::Tensor> photometric_forward(at::Tensor x, at::Tensor y, at::Tensor mu_y, at::Tensor syy,
                                            at::Tensor w, at::Tensor taps, double lam, double c1, double c2,
                                            bool grad) {
  for (const auto* t : {&x, &y, &mu_y, &syy, &taps}) {
    TORCH_CHECK(t->device().is_cpu() && t->is_contiguous(), "photometric_forward: contiguous CPU tensors expected");
    TORCH_CHECK(t->scalar_type() == x.scalar_type(), "photometric_forward: one dtype");
  }
  TORCH_CHECK(x.dim() == 3 && y.sizes() == x.sizes() && mu_y.sizes() == x.sizes() && syy.sizes() == x.sizes(),
              "x, y, mu_y, syy: one [H, W, C] shape");
  TORCH_CHECK(taps.dim() == 1 && taps.size(0) % 2 == 1, "taps: [k], k odd");
  const bool weighted = w.numel() > 0;
  if (weighted) {
    TORCH_CHECK(w.is_contiguous() && w.scalar_type() == x.scalar_type() && w.dim() == 2 && w.size(0) == x.size(0) &&
                    w.size(1) == x.size(1),
                "w: [H, W] contiguous, x's dtype, or empty");
  }
  auto dx = grad ? at::empty_like(x) : at::empty({0}, x.options());
  double loss = 0.0;
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "photometric_forward", [&] {
    Images<scalar_t> im{x.data_ptr<scalar_t>(), y.data_ptr<scalar_t>(), mu_y.data_ptr<scalar_t>(),
                        syy.data_ptr<scalar_t>(), weighted ? w.data_ptr<scalar_t>() : nullptr,
                        x.size(0), x.size(1), x.size(2)};
    loss = photometric<scalar_t>(im, taps.data_ptr<scalar_t>(), taps.size(0), lam, c1, c2, grad,
                                 grad ? dx.data_ptr<scalar_t>() : nullptr);
  });
  return {at::scalar_tensor(loss, x.options()), dx};
}
