// Binning of screen-space Gaussians into block x block pixel blocks, the C++ twin of
// rasterize_ref.bin_tiles (same formulas, same operation order, so the same pairs):
// a Gaussian goes to every tile x tile tile met by its 3-sigma square (the 3DGS rule),
// then to each block of those tiles where its alpha can reach alpha_min at some pixel
// centre (the exact minimum of the quadratic form over the block rectangle, with the
// reference's 1e-3 margin). Output is CSR over blocks, each list front to back.
#include "kernels.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>

namespace {

template <typename T>
struct Conic {
  T a, b, c;
  T form(T dx, T dy) const { return a * dx * dx + T(2) * b * dx * dy + c * dy * dy; }
  T on_x_edge(T dx, T ya, T yb) const { return form(dx, std::min(std::max(-b * dx / c, ya), yb)); }
  T on_y_edge(T dy, T xa, T xb) const { return form(std::min(std::max(-b * dy / a, xa), xb), dy); }
};

// Can the Gaussian reach alpha >= alpha_min at a pixel of the block with first pixel (x0, y0)?
template <typename T>
bool block_hit(const Conic<T>& q, T mx, T my, T x0, T y0, T edge, T log_thresh) {
  const T xa = x0 - mx, ya = y0 - my, xb = xa + (edge - T(1)), yb = ya + (edge - T(1));
  T m = std::min(std::min(q.on_x_edge(xa, ya, yb), q.on_x_edge(xb, ya, yb)),
                 std::min(q.on_y_edge(ya, xa, xb), q.on_y_edge(yb, xa, xb)));
  if (xa <= T(0) && xb >= T(0) && ya <= T(0) && yb >= T(0)) m = T(0);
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
      const T log_thresh = std::log(T(alpha_min) / std::max(po[g], T(1e-12))) - T(1e-3);
      const Rect& r = rects[i];
      int32_t* out = scratch.data() + slot[i];
      int32_t count = 0;
      for (int64_t by = r.y0; by < r.y1; ++by) {
        for (int64_t bx = r.x0; bx < r.x1; ++bx) {
          if (block_hit(q, mx, my, T(bx * block), T(by * block), edge, log_thresh)) {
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

}  // namespace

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
