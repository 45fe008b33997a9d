// Shared by the compositing kernels (composite.cpp: the scalar walk, any float type and block edge;
// composite_simd.cpp: its AVX2 twin for float32 8 x 8 blocks): the parameters, the per-Gaussian
// pixel windows and the block geometry. See composite.cpp for the model.
#pragma once

#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

namespace pano_composite {

constexpr int kMaxBlock = 16;  // largest supported block edge
constexpr int kGradCols = 6;   // means2d (2) + conics (3) + opacity (1), features follow

struct Params {
  int64_t width, height, blocks_x, block, feat_dim;
  double alpha_max, alpha_min, t_min;
};

// Half extents (in pixels) of the ellipse where a Gaussian's power can reach its skip_below:
// {d : a dx^2 + 2 b dx dy + c dy^2 <= r2}, r2 = -2 skip_below, spans |dx| <= sqrt(r2 c / det),
// |dy| <= sqrt(r2 a / det) (det = ac - b^2). Pixels outside are skipped by the walk anyway
// (power < skip_below), so visiting only the window changes no result. A Gaussian that can
// never reach alpha_min (opacity below it) gets an empty window (hx < 0); a conic that is not
// positive definite gets an unbounded one.
struct Window {
  double hx, hy;
  double skip_below;  // power below this gives alpha < alpha_min for sure (1e-3 margin); once per Gaussian
};

template <typename T>
Window window_of(T a, T b, T c, T o, double alpha_min) {
  const double skip = o > T(0) ? std::log(alpha_min / double(o)) - 1e-3 : 0.0;
  if (!(double(o) >= alpha_min)) return {-1.0, -1.0, skip};  // alpha = min(alpha_max, o e^power) <= o < alpha_min
  const double det = double(a) * double(c) - double(b) * double(b);
  if (!(a > T(0)) || !(c > T(0)) || !(det > 0.0)) return {1e30, 1e30, skip};
  const double r2 = -2.0 * skip;
  constexpr double kMargin = 1e-3;  // pixels: far above the rounding of power, far below a pixel
  return {std::sqrt(r2 * double(c) / det) + kMargin, std::sqrt(r2 * double(a) / det) + kMargin, skip};
}

// Local pixel range [lo, hi] (inclusive, clamped to [0, block - 1]) of a window along one axis;
// lo > hi when it misses the block.
inline void local_range(double centre, double half, int64_t origin, int64_t block, int* lo, int* hi) {
  const double a = std::ceil(centre - half) - double(origin), b = std::floor(centre + half) - double(origin);
  if (!std::isfinite(a) || !std::isfinite(b)) {  // NaN or unbounded: the whole block, as without a window
    *lo = 0;
    *hi = static_cast<int>(block - 1);
    return;
  }
  *lo = static_cast<int>(std::clamp(a, 0.0, double(block)));
  *hi = static_cast<int>(std::clamp(b, -1.0, double(block - 1)));
}

// Windows of all N Gaussians (parallel over Gaussians).
template <typename T>
std::vector<Window> all_windows(const T* con, const T* opa, int64_t n, double alpha_min) {
  std::vector<Window> win(n);
  at::parallel_for(0, n, 1024, [&](int64_t lo, int64_t hi) {
    for (int64_t g = lo; g < hi; ++g) win[g] = window_of(con[3 * g], con[3 * g + 1], con[3 * g + 2], opa[g], alpha_min);
  });
  return win;
}

// The block's pixel rows [r0, r1] and columns [c0, c1] that Gaussian g can reach; false when none.
template <typename T>
inline bool block_window(const Window& w, const T* m2d, int64_t g, int64_t x0, int64_t y0, int64_t block,
                         int* r0, int* r1, int* c0, int* c1) {
  if (w.hx < 0.0) return false;
  local_range(double(m2d[2 * g]), w.hx, x0, block, c0, c1);
  local_range(double(m2d[2 * g + 1]), w.hy, y0, block, r0, r1);
  return *c0 <= *c1 && *r0 <= *r1;
}

// Pixel coordinates of local pixel p of block b; false when it lies outside the image.
inline bool pixel_of(const Params& P, int64_t b, int p, int64_t* px, int64_t* py) {
  *px = (b % P.blocks_x) * P.block + p % P.block;
  *py = (b / P.blocks_x) * P.block + p / P.block;
  return *px < P.width && *py < P.height;
}

// The AVX2 path (composite_simd.cpp). usable(): this CPU has AVX2 and FMA, the path is enabled
// (set_enabled) and the render fits it (8 x 8 blocks, 3 or 4 features); the block functions are
// float32 twins of the scalar forward_block / backward_block (same model; exp and sums rounded
// differently, so equal to about 1e-6, not bitwise).
namespace simd {
bool supported();
bool usable(const Params& P);
bool set_enabled(bool on);  // returns the previous setting
void forward_block(const Params& P, int64_t b, const int64_t* offs, const int64_t* ids, const float* m2d,
                   const float* con, const float* opa, const float* feats, const Window* win, float* out,
                   float* alpha, float* t_final, int32_t* last);
void backward_block(const Params& P, int64_t b, const int64_t* offs, const int64_t* ids, const float* m2d,
                    const float* con, const float* opa, const float* feats, const Window* win,
                    const float* t_final, const int32_t* last, const float* g_out, const float* g_alpha,
                    float* pair_grads);
}  // namespace simd

}  // namespace pano_composite
