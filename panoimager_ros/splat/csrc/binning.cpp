// Binning of screen-space Gaussians into block x block pixel blocks, the C++ twin of
// rasterize_ref.bin_tiles (same formulas, same operation order, so the same pairs):
// a Gaussian goes to every tile x tile tile met by its 3-sigma square (the 3DGS rule),
// then to each block of those tiles where its alpha can reach alpha_min at some pixel
// centre (the exact minimum of the quadratic form over the block rectangle, with the
// reference's 1e-3 margin). Output is CSR over blocks, each list front to back.
// depth_order gives the front-to-back order of the visible Gaussians: the same permutation as the
// reference's stable torch.argsort of their depths (a stable radix sort on float32).
#include "kernels.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

namespace {

template <typename T>
struct Conic {
  T a, b, c;
  T form(T dx, T dy) const { return a * dx * dx + T(2) * b * dx * dy + c * dy * dy; }
  T on_x_edge(T dx, T ya, T yb) const { return form(dx, std::min(std::max(-b * dx / c, ya), yb)); }
  T on_y_edge(T dy, T xa, T xb) const { return form(std::min(std::max(-b * dy / a, xa), xb), dy); }
};

// Can the Gaussian reach alpha >= alpha_min at a pixel of the block with first pixel (x0, y0)?
// The minimum of the form over the block rectangle is 0 when the mean is inside; else, for a positive
// definite form (pd), it lies on an edge that faces the mean: the left edge only when the mean is left of
// the block (xa > 0), and so on. The other edges cannot hold it: at the edge's own minimum the form
// decreases into the rectangle (its slope across the edge there is dx det / c, or dy det / a), and a
// corner is shared with a facing edge unless it is the mean itself. A form that is not positive definite
// takes all four edges; the reference (rasterize_ref._block_form_minimum) does the same.
template <typename T>
bool block_hit(const Conic<T>& q, bool pd, T mx, T my, T x0, T y0, T edge, T log_thresh) {
  const T xa = x0 - mx, ya = y0 - my, xb = xa + (edge - T(1)), yb = ya + (edge - T(1));
  if (xa <= T(0) && xb >= T(0) && ya <= T(0) && yb >= T(0)) return T(-0.5) * T(0) >= log_thresh;
  T m = std::numeric_limits<T>::infinity();
  if (!pd || xa > T(0)) m = std::min(m, q.on_x_edge(xa, ya, yb));
  if (!pd || xb < T(0)) m = std::min(m, q.on_x_edge(xb, ya, yb));
  if (!pd || ya > T(0)) m = std::min(m, q.on_y_edge(ya, xa, xb));
  if (!pd || yb < T(0)) m = std::min(m, q.on_y_edge(yb, xa, xb));
  return T(-0.5) * m >= log_thresh;
}

struct Rect {
  int64_t x0, x1, y0, y1;  // block range [x0, x1) x [y0, y1)
};

template <typename T>
Rect block_rect(T u, T v, T r, int64_t tiles_x, int64_t tiles_y, int64_t tile, int64_t rep) {
  const T t = T(tile);
  auto clampi = [](T x, int64_t hi) { return std::min<int64_t>(std::max<int64_t>(static_cast<int64_t>(x), 0), hi); };
  return {clampi(std::floor((u - r + T(0.5)) / t), tiles_x) * rep,
          clampi(std::floor((u + r + T(0.5)) / t) + T(1), tiles_x) * rep,
          clampi(std::floor((v - r + T(0.5)) / t), tiles_y) * rep,
          clampi(std::floor((v + r + T(0.5)) / t) + T(1), tiles_y) * rep};
}

template <typename T>
std::vector<at::Tensor> bin_impl(const at::Tensor& m2d, const at::Tensor& con, const at::Tensor& opa,
                                    const at::Tensor& radii, const at::Tensor& order, int64_t width,
                                    int64_t height, int64_t tile, int64_t block, double alpha_min) {
  const int64_t rep = tile / block, tiles_x = (width + tile - 1) / tile, tiles_y = (height + tile - 1) / tile;
  const int64_t blocks_x = tiles_x * rep, n_blocks = blocks_x * tiles_y * rep, n = order.size(0);
  const T *pm = m2d.data_ptr<T>(), *pc = con.data_ptr<T>(), *po = opa.data_ptr<T>();
  const int64_t *pr = radii.data_ptr<int64_t>(), *pord = order.data_ptr<int64_t>();
  const T edge = T(block);
  // pass 1: each Gaussian's candidate block rectangle, and its slice of a scratch array that
  // can hold all of them (no allocation per Gaussian)
  std::vector<Rect> rects(n);
  std::vector<int64_t> slot(n + 1, 0);
  for (int64_t i = 0; i < n; ++i) {
    const int64_t g = pord[i];
    rects[i] = block_rect<T>(pm[2 * g], pm[2 * g + 1], T(pr[g]), tiles_x, tiles_y, tile, rep);
    const Rect& r = rects[i];
    slot[i + 1] = slot[i] + std::max<int64_t>(r.x1 - r.x0, 0) * std::max<int64_t>(r.y1 - r.y0, 0);
  }
  // pass 2 (parallel over Gaussians): the hit blocks of each, row-major, into its slice
  std::vector<int32_t> scratch(slot[n]);
  std::vector<int32_t> n_hits(n, 0);
  at::parallel_for(0, n, 64, [&](int64_t lo, int64_t hi) {
    for (int64_t i = lo; i < hi; ++i) {
      const int64_t g = pord[i];
      const T mx = pm[2 * g], my = pm[2 * g + 1];
      const Conic<T> q{pc[3 * g], pc[3 * g + 1], pc[3 * g + 2]};
      const bool pd = q.a > T(0) && q.c > T(0) && q.a * q.c - q.b * q.b > T(0);
      const T log_thresh = std::log(T(alpha_min) / std::max(po[g], T(1e-12))) - T(1e-3);
      const Rect& r = rects[i];
      int32_t* out = scratch.data() + slot[i];
      int32_t count = 0;
      for (int64_t by = r.y0; by < r.y1; ++by) {
        for (int64_t bx = r.x0; bx < r.x1; ++bx) {
          if (block_hit(q, pd, mx, my, T(bx * block), T(by * block), edge, log_thresh)) {
            out[count++] = static_cast<int32_t>(by * blocks_x + bx);
          }
        }
      }
      n_hits[i] = count;
    }
  });
  // pass 3 (serial counting sort by block, stable: depth order kept inside a block)
  auto offsets = at::zeros({n_blocks + 1}, at::kLong);
  int64_t* off = offsets.data_ptr<int64_t>();
  for (int64_t i = 0; i < n; ++i) {
    for (int32_t j = 0; j < n_hits[i]; ++j) ++off[scratch[slot[i] + j] + 1];
  }
  for (int64_t b = 0; b < n_blocks; ++b) off[b + 1] += off[b];
  auto ids = at::empty({off[n_blocks]}, at::kLong);
  int64_t* pid = ids.data_ptr<int64_t>();
  std::vector<int64_t> fill(off, off + n_blocks);
  for (int64_t i = 0; i < n; ++i) {
    for (int32_t j = 0; j < n_hits[i]; ++j) pid[fill[scratch[slot[i] + j]]++] = pord[i];
  }
  return {offsets, ids};
}

// Sort key of a float whose unsigned order is the float order (-0 taken as +0, so they tie as in torch;
// NaN last, as torch sorts it).
inline uint32_t float_key(float f) {
  if (std::isnan(f)) return 0xFFFFFFFFu;
  uint32_t u;
  std::memcpy(&u, &f, sizeof u);
  if (u == 0x80000000u) u = 0;
  return (u & 0x80000000u) ? ~u : (u | 0x80000000u);
}

// Stable LSD radix sort of ids by the float keys of their depths (3 passes of 11 bits).
std::vector<int64_t> radix_order(const std::vector<int64_t>& ids, const float* depth) {
  const int64_t n = static_cast<int64_t>(ids.size());
  std::vector<uint32_t> key(n), key2(n);
  std::vector<int64_t> cur(ids), nxt(n);
  for (int64_t i = 0; i < n; ++i) key[i] = float_key(depth[ids[i]]);
  for (int shift = 0; shift < 32; shift += 11) {
    std::vector<int64_t> count(2049, 0);
    for (int64_t i = 0; i < n; ++i) ++count[((key[i] >> shift) & 2047u) + 1];
    for (int d = 0; d < 2048; ++d) count[d + 1] += count[d];
    for (int64_t i = 0; i < n; ++i) {
      const int64_t at = count[(key[i] >> shift) & 2047u]++;
      nxt[at] = cur[i];
      key2[at] = key[i];
    }
    cur.swap(nxt);
    key.swap(key2);
  }
  return cur;
}

}  // namespace

at::Tensor depth_order(at::Tensor visible, at::Tensor depths) {
  TORCH_CHECK(visible.device().is_cpu() && depths.device().is_cpu() && visible.is_contiguous() &&
                  depths.is_contiguous() && visible.scalar_type() == at::kBool && visible.sizes() == depths.sizes() &&
                  visible.dim() == 1,
              "depth_order: contiguous CPU [N] bool visible and [N] depths expected");
  const bool* vis = visible.data_ptr<bool>();
  std::vector<int64_t> ids;
  for (int64_t i = 0; i < visible.size(0); ++i) {
    if (vis[i]) ids.push_back(i);
  }
  std::vector<int64_t> order;
  if (depths.scalar_type() == at::kFloat) {
    order = radix_order(ids, depths.data_ptr<float>());
  } else {  // other dtypes (the float64 tests): a stable comparison sort
    const auto d = depths.to(at::kDouble);
    const double* pd = d.data_ptr<double>();
    order = ids;
    std::stable_sort(order.begin(), order.end(), [&](int64_t i, int64_t j) {  // NaN last
      return !std::isnan(pd[i]) && (std::isnan(pd[j]) || pd[i] < pd[j]);
    });
  }
  auto out = at::empty({static_cast<int64_t>(order.size())}, at::kLong);
  std::copy(order.begin(), order.end(), out.data_ptr<int64_t>());
  return out;
}

std::vector<at::Tensor> bin_blocks(at::Tensor m2d, at::Tensor con, at::Tensor opa, at::Tensor radii,
                                      at::Tensor order, int64_t width, int64_t height, int64_t tile,
                                      int64_t block, double alpha_min) {
  TORCH_CHECK(block > 0 && tile % block == 0, "block edge must divide the tile edge");
  for (const auto* t : {&m2d, &con, &opa, &radii, &order}) {
    TORCH_CHECK(t->device().is_cpu() && t->is_contiguous(), "bin_blocks: contiguous CPU tensors expected");
  }
  TORCH_CHECK(radii.scalar_type() == at::kLong && order.scalar_type() == at::kLong, "radii/order: int64");
  std::vector<at::Tensor> out;
  AT_DISPATCH_FLOATING_TYPES(m2d.scalar_type(), "bin_blocks", [&] {
    out = bin_impl<scalar_t>(m2d, con, opa, radii, order, width, height, tile, block, alpha_min);
  });
  return out;
}
