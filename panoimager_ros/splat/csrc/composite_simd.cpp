// The compositing walk of composite.cpp with one 8 x 8 block row per AVX2 vector (float32).
//
// Same model, same visiting order (each Gaussian's pixel window, front to back in the forward,
// back to front in the backward), same per-pixel stop rules; what differs from the scalar walk
// is rounding only: e^x is a degree-6 polynomial after range reduction (about 1 ulp against
// libm's expf), products may be fused (FMA), and a pair's gradient is summed over its 8 lanes
// in a tree rather than pixel by pixel. A pixel whose alpha lies within that rounding of
// alpha_min, or whose transmittance lies within it of t_min, can decide the other way; such a
// contribution is below alpha_min * T. The scalar walk is this path's oracle
// (test/splat/test_rasterize_cpp.py) and the only path for float64, other block edges or
// feature counts, CPUs without AVX2 and FMA, and builds for other architectures.
//
// Each function that uses AVX2 carries the target attribute, so the file builds with the
// project's baseline flags; supported() asks the CPU at run time before any of it runs.
#include "composite_common.h"

#include <atomic>

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#define PANO_HAVE_AVX2_PATH 1
#include <immintrin.h>
#else
#define PANO_HAVE_AVX2_PATH 0
#endif

namespace pano_composite {
namespace simd {
namespace {

std::atomic<bool> g_enabled{true};  // set_enabled(false) forces the scalar walk (tests, benchmarks)
constexpr int kEdge = 8;            // the block edge this path handles: a row is one vector of 8 floats
constexpr int kPix = kEdge * kEdge;

}  // namespace

bool supported() {
#if PANO_HAVE_AVX2_PATH
  static const bool ok = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  return ok;
#else
  return false;
#endif
}

bool set_enabled(bool on) { return g_enabled.exchange(on); }

bool usable(const Params& P) {
  return g_enabled.load() && supported() && P.block == kEdge && (P.feat_dim == 3 || P.feat_dim == 4);
}

#if PANO_HAVE_AVX2_PATH
namespace {

#define PANO_AVX2 __attribute__((target("avx2,fma")))

// e^x for x <= 0 (clamped at -87, where e^x is below float's normal range anyway):
// x = n ln2 + r with |r| <= ln2 / 2 (ln2 split in two parts, Cody-Waite), e^r by a degree-6
// polynomial (Cephes expf's minimax coefficients), 2^n put in the exponent bits.
PANO_AVX2 inline __m256 exp_nonpositive(__m256 x) {
  x = _mm256_max_ps(x, _mm256_set1_ps(-87.0f));
  const __m256 n = _mm256_round_ps(_mm256_mul_ps(x, _mm256_set1_ps(1.44269504088896341f)),
                                   _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m256 r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693359375f), x);
  r = _mm256_fnmadd_ps(n, _mm256_set1_ps(-2.12194440e-4f), r);
  __m256 y = _mm256_set1_ps(1.9875691500e-4f);
  y = _mm256_fmadd_ps(y, r, _mm256_set1_ps(1.3981999507e-3f));
  y = _mm256_fmadd_ps(y, r, _mm256_set1_ps(8.3334519073e-3f));
  y = _mm256_fmadd_ps(y, r, _mm256_set1_ps(4.1665795894e-2f));
  y = _mm256_fmadd_ps(y, r, _mm256_set1_ps(1.6666665459e-1f));
  y = _mm256_fmadd_ps(y, r, _mm256_set1_ps(5.0000001201e-1f));
  y = _mm256_fmadd_ps(y, _mm256_mul_ps(r, r), _mm256_add_ps(r, _mm256_set1_ps(1.0f)));
  const __m256i e = _mm256_slli_epi32(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)), 23);
  return _mm256_mul_ps(y, _mm256_castsi256_ps(e));
}

PANO_AVX2 inline float hsum(__m256 v) {
  __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
  s = _mm_add_ps(s, _mm_movehl_ps(s, s));
  s = _mm_add_ss(s, _mm_movehdup_ps(s));
  return _mm_cvtss_f32(s);
}

// Lanes c0..c1 of a row (all bits set), the others zero.
PANO_AVX2 inline __m256 column_mask(int c0, int c1) {
  const __m256i lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  const __m256i in = _mm256_and_si256(_mm256_cmpgt_epi32(lane, _mm256_set1_epi32(c0 - 1)),
                                      _mm256_cmpgt_epi32(_mm256_set1_epi32(c1 + 1), lane));
  return _mm256_castsi256_ps(in);
}

// One Gaussian's screen-space parameters, broadcast; dx over a row's 8 pixels.
struct GaussV {
  __m256 a, b, c, o, skip, dx;
  float my;
};

PANO_AVX2 inline GaussV load_gauss_v(int64_t g, const float* m2d, const float* con, const float* opa,
                                     const Window& w, float x0) {
  const __m256 xs = _mm256_add_ps(_mm256_set1_ps(x0), _mm256_setr_ps(0, 1, 2, 3, 4, 5, 6, 7));
  return {_mm256_set1_ps(con[3 * g]), _mm256_set1_ps(con[3 * g + 1]), _mm256_set1_ps(con[3 * g + 2]),
          _mm256_set1_ps(opa[g]), _mm256_set1_ps(float(w.skip_below)), _mm256_sub_ps(xs, _mm256_set1_ps(m2d[2 * g])),
          m2d[2 * g + 1]};
}

// power = min(0, -0.5 (a dx^2 + c dy^2) - b dx dy) over a row
PANO_AVX2 inline __m256 row_power(const GaussV& q, __m256 dy) {
  const __m256 quad = _mm256_fmadd_ps(_mm256_mul_ps(q.a, q.dx), q.dx, _mm256_mul_ps(_mm256_mul_ps(q.c, dy), dy));
  const __m256 p = _mm256_fnmadd_ps(_mm256_mul_ps(q.b, q.dx), dy, _mm256_mul_ps(_mm256_set1_ps(-0.5f), quad));
  return _mm256_min_ps(p, _mm256_setzero_ps());
}

template <int F>
PANO_AVX2 void forward_impl(const Params& P, int64_t b, const int64_t* offs, const int64_t* ids, const float* m2d,
                            const float* con, const float* opa, const float* feats, const Window* win, float* out,
                            float* alpha, float* t_final, int32_t* last) {
  alignas(32) float trans[kPix], wsum[kPix], acc[F][kPix];
  alignas(32) int32_t done[kPix];  // -1 (all bits) once the pixel is finished or outside the image
  int32_t stop[kPix];
  const int64_t start = offs[b], end = offs[b + 1];
  const int64_t x0 = (b % P.blocks_x) * kEdge, y0 = (b / P.blocks_x) * kEdge;
  int active = 0;
  for (int p = 0; p < kPix; ++p) {
    const bool inside = x0 + p % kEdge < P.width && y0 + p / kEdge < P.height;
    done[p] = inside ? 0 : -1;
    trans[p] = 1.0f;
    wsum[p] = 0.0f;
    for (int f = 0; f < F; ++f) acc[f][p] = 0.0f;
    stop[p] = static_cast<int32_t>(end - start);
    active += inside ? 1 : 0;
  }
  const __m256 one = _mm256_set1_ps(1.0f), amax = _mm256_set1_ps(float(P.alpha_max));
  const __m256 amin = _mm256_set1_ps(float(P.alpha_min)), tmin = _mm256_set1_ps(float(P.t_min));
  for (int64_t k = start; k < end && active > 0; ++k) {
    const int64_t g = ids[k];
    int r0, r1, c0, c1;
    if (!block_window(win[g], m2d, g, x0, y0, kEdge, &r0, &r1, &c0, &c1)) continue;
    const GaussV q = load_gauss_v(g, m2d, con, opa, win[g], float(x0));
    const __m256 cols = column_mask(c0, c1);
    const float* fg = feats + g * F;
    for (int r = r0; r <= r1; ++r) {
      __m256i* row_done = reinterpret_cast<__m256i*>(done + r * kEdge);
      const __m256 power = row_power(q, _mm256_set1_ps(float(y0 + r) - q.my));
      __m256 m = _mm256_and_ps(_mm256_andnot_ps(_mm256_castsi256_ps(_mm256_load_si256(row_done)), cols),
                               _mm256_cmp_ps(power, q.skip, _CMP_GE_OQ));
      if (_mm256_movemask_ps(m) == 0) continue;
      const __m256 a = _mm256_min_ps(_mm256_mul_ps(q.o, exp_nonpositive(power)), amax);
      m = _mm256_and_ps(m, _mm256_cmp_ps(a, amin, _CMP_GE_OQ));
      if (_mm256_movemask_ps(m) == 0) continue;
      const __m256 tr = _mm256_load_ps(trans + r * kEdge);
      const __m256 next = _mm256_mul_ps(tr, _mm256_sub_ps(one, a));
      const __m256 stopping = _mm256_and_ps(m, _mm256_cmp_ps(next, tmin, _CMP_LT_OQ));
      if (int bits = _mm256_movemask_ps(stopping); bits != 0) {
        _mm256_store_si256(row_done, _mm256_or_si256(_mm256_load_si256(row_done), _mm256_castps_si256(stopping)));
        active -= __builtin_popcount(static_cast<unsigned>(bits));
        for (; bits != 0; bits &= bits - 1) stop[r * kEdge + __builtin_ctz(static_cast<unsigned>(bits))] =
            static_cast<int32_t>(k - start);
      }
      const __m256 upd = _mm256_andnot_ps(stopping, m);
      const __m256 w = _mm256_and_ps(upd, _mm256_mul_ps(a, tr));
      for (int f = 0; f < F; ++f) {
        float* af = acc[f] + r * kEdge;
        _mm256_store_ps(af, _mm256_fmadd_ps(w, _mm256_set1_ps(fg[f]), _mm256_load_ps(af)));
      }
      _mm256_store_ps(wsum + r * kEdge, _mm256_add_ps(_mm256_load_ps(wsum + r * kEdge), w));
      _mm256_store_ps(trans + r * kEdge, _mm256_blendv_ps(tr, next, upd));
    }
  }
  for (int p = 0; p < kPix; ++p) {
    const int64_t x = x0 + p % kEdge, y = y0 + p / kEdge;
    if (x >= P.width || y >= P.height) continue;
    const int64_t pix = y * P.width + x;
    for (int f = 0; f < F; ++f) out[pix * F + f] = acc[f][p];
    alpha[pix] = wsum[p];
    t_final[pix] = trans[p];
    last[pix] = stop[p];
  }
}

// Per-block state of the backward walk, one row of 8 pixels per vector.
template <int F>
struct BackState {
  alignas(32) float trans[kPix];   // T before the Gaussian under consideration
  alignas(32) float suffix[kPix];  // sum over later contributors of w_k dL/dw_k
  alignas(32) float g_acc[kPix];   // dL/d acc
  alignas(32) float g_out[F][kPix];
  alignas(32) int32_t last[kPix];  // contributors lie at list positions < last (0 outside the image)
};

// One row's share of a (block, Gaussian) pair's gradient, accumulated into G (6 + F lanes vectors);
// false when no pixel of the row takes part.
template <int F>
PANO_AVX2 inline bool backward_row(const Params& P, BackState<F>& s, const GaussV& q, const float* fg, __m256 cols,
                                   int64_t k, int r, float y, __m256* G) {
  const int o = r * kEdge;
  const __m256 live = _mm256_castsi256_ps(
      _mm256_cmpgt_epi32(_mm256_load_si256(reinterpret_cast<const __m256i*>(s.last + o)),
                         _mm256_set1_epi32(static_cast<int32_t>(k))));
  const __m256 dy = _mm256_set1_ps(y - q.my);
  const __m256 power = row_power(q, dy);
  __m256 m = _mm256_and_ps(_mm256_and_ps(cols, live), _mm256_cmp_ps(power, q.skip, _CMP_GE_OQ));
  if (_mm256_movemask_ps(m) == 0) return false;
  const __m256 gexp = exp_nonpositive(power), raw = _mm256_mul_ps(q.o, gexp);
  const __m256 a = _mm256_min_ps(raw, _mm256_set1_ps(float(P.alpha_max)));
  m = _mm256_and_ps(m, _mm256_cmp_ps(a, _mm256_set1_ps(float(P.alpha_min)), _CMP_GE_OQ));
  if (_mm256_movemask_ps(m) == 0) return false;
  const __m256 one_m_a = _mm256_sub_ps(_mm256_set1_ps(1.0f), a);
  const __m256 tr = _mm256_div_ps(_mm256_load_ps(s.trans + o), one_m_a);
  _mm256_store_ps(s.trans + o, _mm256_blendv_ps(_mm256_load_ps(s.trans + o), tr, m));
  const __m256 w = _mm256_mul_ps(a, tr), wm = _mm256_and_ps(m, w);
  __m256 gw = _mm256_load_ps(s.g_acc + o);
  for (int f = 0; f < F; ++f) {
    const __m256 go = _mm256_load_ps(s.g_out[f] + o);
    gw = _mm256_fmadd_ps(go, _mm256_set1_ps(fg[f]), gw);
    G[kGradCols + f] = _mm256_fmadd_ps(wm, go, G[kGradCols + f]);
  }
  const __m256 sfx = _mm256_load_ps(s.suffix + o);
  const __m256 g_a = _mm256_sub_ps(_mm256_mul_ps(tr, gw), _mm256_div_ps(sfx, one_m_a));
  _mm256_store_ps(s.suffix + o, _mm256_blendv_ps(sfx, _mm256_fmadd_ps(w, gw, sfx), m));
  const __m256 mu = _mm256_and_ps(m, _mm256_cmp_ps(raw, _mm256_set1_ps(float(P.alpha_max)), _CMP_LT_OQ));
  const __m256 g_pow = _mm256_and_ps(mu, _mm256_mul_ps(g_a, a)), half = _mm256_set1_ps(-0.5f);
  const __m256 dx = q.dx, gdx = _mm256_mul_ps(g_pow, dx), gdy = _mm256_mul_ps(g_pow, dy);
  G[0] = _mm256_fmadd_ps(g_pow, _mm256_fmadd_ps(q.a, dx, _mm256_mul_ps(q.b, dy)), G[0]);
  G[1] = _mm256_fmadd_ps(g_pow, _mm256_fmadd_ps(q.c, dy, _mm256_mul_ps(q.b, dx)), G[1]);
  G[2] = _mm256_fmadd_ps(_mm256_mul_ps(half, gdx), dx, G[2]);
  G[3] = _mm256_fnmadd_ps(gdx, dy, G[3]);
  G[4] = _mm256_fmadd_ps(_mm256_mul_ps(half, gdy), dy, G[4]);
  G[5] = _mm256_add_ps(G[5], _mm256_and_ps(mu, _mm256_mul_ps(g_a, gexp)));
  return true;
}

template <int F>
PANO_AVX2 void backward_impl(const Params& P, int64_t b, const int64_t* offs, const int64_t* ids, const float* m2d,
                             const float* con, const float* opa, const float* feats, const Window* win,
                             const float* t_final, const int32_t* last, const float* g_out, const float* g_alpha,
                             float* pair_grads) {
  constexpr int cols_n = kGradCols + F;
  const int64_t start = offs[b], x0 = (b % P.blocks_x) * kEdge, y0 = (b / P.blocks_x) * kEdge;
  BackState<F> s;
  int kmax = 0;
  for (int p = 0; p < kPix; ++p) {
    const int64_t x = x0 + p % kEdge, y = y0 + p / kEdge;
    const bool inside = x < P.width && y < P.height;
    const int64_t pix = y * P.width + x;
    s.trans[p] = inside ? t_final[pix] : 1.0f;
    s.suffix[p] = 0.0f;
    s.g_acc[p] = inside ? g_alpha[pix] : 0.0f;
    for (int f = 0; f < F; ++f) s.g_out[f][p] = inside ? g_out[pix * F + f] : 0.0f;
    s.last[p] = inside ? last[pix] : 0;
    kmax = std::max(kmax, static_cast<int>(s.last[p]));
  }
  for (int k = kmax - 1; k >= 0; --k) {
    const int64_t g = ids[start + k];
    int r0, r1, c0, c1;
    if (!block_window(win[g], m2d, g, x0, y0, kEdge, &r0, &r1, &c0, &c1)) continue;
    const GaussV q = load_gauss_v(g, m2d, con, opa, win[g], float(x0));
    const __m256 cols = column_mask(c0, c1);
    __m256 G[cols_n];
    for (int c = 0; c < cols_n; ++c) G[c] = _mm256_setzero_ps();
    bool touched = false;
    for (int r = r0; r <= r1; ++r) {
      touched |= backward_row<F>(P, s, q, feats + g * F, cols, k, r, float(y0 + r), G);
    }
    if (!touched) continue;
    float* slot = pair_grads + (start + k) * cols_n;  // one slot per (block, Gaussian) pair
    for (int c = 0; c < cols_n; ++c) slot[c] = hsum(G[c]);
  }
}

}  // namespace

void forward_block(const Params& P, int64_t b, const int64_t* offs, const int64_t* ids, const float* m2d,
                   const float* con, const float* opa, const float* feats, const Window* win, float* out,
                   float* alpha, float* t_final, int32_t* last) {
  if (P.feat_dim == 4) {
    forward_impl<4>(P, b, offs, ids, m2d, con, opa, feats, win, out, alpha, t_final, last);
  } else {
    forward_impl<3>(P, b, offs, ids, m2d, con, opa, feats, win, out, alpha, t_final, last);
  }
}

void backward_block(const Params& P, int64_t b, const int64_t* offs, const int64_t* ids, const float* m2d,
                    const float* con, const float* opa, const float* feats, const Window* win,
                    const float* t_final, const int32_t* last, const float* g_out, const float* g_alpha,
                    float* pair_grads) {
  if (P.feat_dim == 4) {
    backward_impl<4>(P, b, offs, ids, m2d, con, opa, feats, win, t_final, last, g_out, g_alpha, pair_grads);
  } else {
    backward_impl<3>(P, b, offs, ids, m2d, con, opa, feats, win, t_final, last, g_out, g_alpha, pair_grads);
  }
}

#else  // no AVX2 path in this build: usable() is false, so these are never called

void forward_block(const Params&, int64_t, const int64_t*, const int64_t*, const float*, const float*, const float*,
                   const float*, const Window*, float*, float*, float*, int32_t*) {}
void backward_block(const Params&, int64_t, const int64_t*, const int64_t*, const float*, const float*,
                    const float*, const float*, const Window*, const float*, const int32_t*, const float*,
                    const float*, float*) {}

#endif

}  // namespace simd
}  // namespace pano_composite
