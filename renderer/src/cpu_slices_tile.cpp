// The eight-ray kernels of the CPU slice-stack method (cpu_slices.cpp), and whether this CPU
// runs them.
//
// Eight rays of one detector row at a time, plane by plane (the hot path on AVX-512 machines).
// Every ray crosses plane k at the same index coordinate along the stack axis, and where one
// in-plane axis is x (stride 1), the eight rays of a row usually share their voxel row along
// the other axis and lie within a few voxels along x. Two 32-byte loads of that row and one
// two-source word permute (vpermt2w) then give each lane its two neighbours along x, so a plane
// costs eight loads and four permutes for eight rays where the per-ray loop spends four gathers on
// eight planes of one ray. Rays that straddle two rows load a third and blend; planes where
// they spread over more than two rows or 30 voxels, or whose loads would pass the volume's
// end, take masked gathers.
#include <algorithm>
#include <cmath>

#include <immintrin.h>

#include "cpu_slices.h"
#include "cpu_slices_kernels.h"

namespace fluoro::detail {

#define FLUORO_AVX512 __attribute__((target("avx2,fma,avx512f,avx512bw,avx512vl")))

namespace {

// The lanes that need plane k: those whose interior planes [a, b] hold it.
FLUORO_AVX512 inline __mmask8 live_at(int k, __m256i a, __m256i b) {
  const __m256i kk = _mm256_set1_epi32(k);
  return _mm256_cmple_epi32_mask(a, kk) & _mm256_cmple_epi32_mask(kk, b);
}

// One in-plane axis of the eight lanes at plane `first + kf`: the voxel at or below each
// position (clamped to the voxel centres [0, top], at most `last`) and the weight of the next.
struct AxisAt {
  __m256i i;
  __m256 f;
};
FLUORO_AVX512 inline AxisAt axis_at(__m256 kf, __m256 d, __m256 p, __m256 top, __m256i last) {
  const __m256 c =
      _mm256_min_ps(_mm256_max_ps(_mm256_fmadd_ps(kf, d, p), _mm256_setzero_ps()), top);
  const __m256i i = _mm256_min_epi32(_mm256_cvttps_epi32(c), last);
  return {i, _mm256_sub_ps(c, _mm256_cvtepi32_ps(i))};
}

}  // namespace

// hu: the volume of `size` voxels. x_is_c: the stride-1 in-plane axis is C (else B).
// Writes each lane's sum of mu over its interior planes to `out`.
FLUORO_AVX512 void interior_water_tile(const std::int16_t* hu, std::size_t size, Strides sd,
                                       bool x_is_c, int nb, int nc, const PlaneAt* planes, float w0,
                                       float w1, const Tile& t, float* out) {
  const int nx = x_is_c ? nc : nb, ny = x_is_c ? nb : nc;
  const std::ptrdiff_t sy = x_is_c ? sd.b : sd.c;
  const __m256 hx = _mm256_set1_ps(float(nx - 1)), hy = _mm256_set1_ps(float(ny - 1));
  const __m256i mx = _mm256_set1_epi32(nx - 2), my = _mm256_set1_epi32(ny - 2);
  const __m256i air = _mm256_set1_epi16(kHuAirClamp), one = _mm256_set1_epi32(1);
  const __m256i ia_lo = _mm256_load_si256(reinterpret_cast<const __m256i*>(t.a));
  const __m256i ib_hi = _mm256_load_si256(reinterpret_cast<const __m256i*>(t.b));
  const __m256 px = _mm256_load_ps(x_is_c ? t.pc : t.pb), py = _mm256_load_ps(x_is_c ? t.pb : t.pc);
  const __m256 dx = _mm256_load_ps(x_is_c ? t.dc : t.db), dy = _mm256_load_ps(x_is_c ? t.db : t.dc);
  const __m256 zero = _mm256_setzero_ps(), vw0 = _mm256_set1_ps(w0);
  const __m256 vw1 = _mm256_set1_ps(w1 / 16384.0f);
  const __m256i sxy = _mm256_set1_epi32(int(sy));
  // A 32-bit gather reads the voxel after its offset, at most the last along x (clamped to
  // nx - 2): always inside the volume.
  const int* b32 = reinterpret_cast<const int*>(hu);
  __m256 acc = zero;
  for (int k = t.first; k <= t.last; ++k) {
    const __mmask8 live = live_at(k, ia_lo, ib_hi);
    if (!live) continue;
    // The plane's position along the stack axis: the same for every lane.
    const std::ptrdiff_t plane = planes[k].offset;
    const __m256 fa = _mm256_set1_ps(planes[k].fa);
    const __m256 kf = _mm256_set1_ps(float(k - t.first));
    const AxisAt ax = axis_at(kf, dx, px, hx, mx), ay = axis_at(kf, dy, py, hy, my);
    const __m256i ix = ax.i, iy = ay.i;
    const __m256 fx = ax.f, fy = ay.f;  // (named: lambdas below capture them)
    // Lanes are in detector order, so x is usually monotonic across them: the lowest is lane
    // 0's or lane 7's.
    const int y0 = _mm256_cvtsi256_si32(iy), y7 = _mm256_extract_epi32(iy, 7);
    const int x0 = _mm256_cvtsi256_si32(ix), x7 = _mm256_extract_epi32(ix, 7);
    const int xlo = std::min(x0, x7), ylo = std::min(y0, y7);
    const std::ptrdiff_t base = plane + std::ptrdiff_t(ylo) * sy + xlo;
    __m256i r00, r01, r10, r11;  // (slice, row): words (x, x + 1) in each 32-bit lane
    // Each live lane's x within the 32 words loaded (dead lanes read any of them), and its
    // row the lowest or the next (an oblique row of rays crosses voxel rows).
    const __m256i d = _mm256_sub_epi32(ix, _mm256_set1_epi32(xlo));
    const __m256i e = _mm256_sub_epi32(iy, _mm256_set1_epi32(ylo));
    const __mmask8 up = _mm256_mask_cmpeq_epi32_mask(live, e, one);
    if (_mm256_mask_cmpgt_epu32_mask(live, e, one) == 0 &&
        _mm256_mask_cmpgt_epu32_mask(live, d, _mm256_set1_epi32(30)) == 0 &&
        base + sd.a + (up ? 2 : 1) * sy + 32 <= std::ptrdiff_t(size)) {
      const __m256i idx = _mm256_or_si256(d, _mm256_slli_epi32(_mm256_add_epi32(d, one), 16));
      auto row = [&](std::ptrdiff_t o) FLUORO_AVX512 {
        const auto* q = reinterpret_cast<const __m256i*>(hu + o);
        return _mm256_permutex2var_epi16(_mm256_loadu_si256(q), idx, _mm256_loadu_si256(q + 1));
      };
      r00 = row(base), r01 = row(base + sy), r10 = row(base + sd.a), r11 = row(base + sd.a + sy);
      if (up) {
        // Lanes on the next row: its row and the one after.
        const __m256i r02 = row(base + 2 * sy), r12 = row(base + sd.a + 2 * sy);
        r00 = _mm256_mask_blend_epi32(up, r00, r01), r01 = _mm256_mask_blend_epi32(up, r01, r02);
        r10 = _mm256_mask_blend_epi32(up, r10, r11), r11 = _mm256_mask_blend_epi32(up, r11, r12);
      }
    } else {
      const __m256i off = _mm256_add_epi32(_mm256_set1_epi32(int(plane)),
                                           _mm256_add_epi32(_mm256_mullo_epi32(iy, sxy), ix));
      const __m256i sa = _mm256_set1_epi32(int(sd.a));
      r00 = _mm256_mmask_i32gather_epi32(_mm256_setzero_si256(), live, off, b32, 2);
      r01 = _mm256_mmask_i32gather_epi32(_mm256_setzero_si256(), live, _mm256_add_epi32(off, sxy),
                                         b32, 2);
      r10 = _mm256_mmask_i32gather_epi32(_mm256_setzero_si256(), live, _mm256_add_epi32(off, sa),
                                         b32, 2);
      r11 = _mm256_mmask_i32gather_epi32(_mm256_setzero_si256(), live,
                                         _mm256_add_epi32(off, _mm256_add_epi32(sa, sxy)), b32, 2);
    }
    // Along x in fixed point: one multiply-add of the word pair by weights (1 - fx, fx) in
    // units of 2^-14 (a shift of the sample by at most 2^-15 voxel), the result 2^14 times
    // the HU, a scale folded into mu's slope.
    const __m256i wx1 = _mm256_cvtps_epi32(_mm256_mul_ps(fx, _mm256_set1_ps(16384.0f)));
    const __m256i wx = _mm256_or_si256(_mm256_sub_epi32(_mm256_set1_epi32(16384), wx1),
                                       _mm256_slli_epi32(wx1, 16));
    auto slice = [&](__m256i row0, __m256i row1) FLUORO_AVX512 {
      const __m256 c0 = _mm256_cvtepi32_ps(_mm256_madd_epi16(_mm256_max_epi16(row0, air), wx));
      const __m256 c1 = _mm256_cvtepi32_ps(_mm256_madd_epi16(_mm256_max_epi16(row1, air), wx));
      return _mm256_fmadd_ps(fy, _mm256_sub_ps(c1, c0), c0);
    };
    const __m256 s0 = slice(r00, r01), s1 = slice(r10, r11);
    const __m256 m = _mm256_fmadd_ps(vw1, _mm256_fmadd_ps(fa, _mm256_sub_ps(s1, s0), s0), vw0);
    acc = _mm256_mask_add_ps(acc, live, acc, _mm256_max_ps(m, zero));
  }
  _mm256_storeu_ps(out, acc);
}

// The same where the stack axis is x (lateral views): no in-plane axis is contiguous, but a
// plane's two voxel slices are, so one 32-bit gather per in-plane corner fetches both slices
// and one multiply-add weighs them (1 - fa, fa): four gathers for eight rays, where the
// per-ray loop needs eight for eight planes of one ray.
FLUORO_AVX512 void interior_water_tile_across_x(const std::int16_t* hu, Strides sd, int nb, int nc,
                                                const PlaneAt* planes, float w0, float w1,
                                                const Tile& t, float* out) {
  const __m256 hb = _mm256_set1_ps(float(nb - 1)), hc = _mm256_set1_ps(float(nc - 1));
  const __m256i mb = _mm256_set1_epi32(nb - 2), mc = _mm256_set1_epi32(nc - 2);
  const __m256i air = _mm256_set1_epi16(kHuAirClamp);
  const __m256i ia_lo = _mm256_load_si256(reinterpret_cast<const __m256i*>(t.a));
  const __m256i ib_hi = _mm256_load_si256(reinterpret_cast<const __m256i*>(t.b));
  const __m256 pb = _mm256_load_ps(t.pb), pc = _mm256_load_ps(t.pc);
  const __m256 db = _mm256_load_ps(t.db), dc = _mm256_load_ps(t.dc);
  const __m256 zero = _mm256_setzero_ps(), vw0 = _mm256_set1_ps(w0);
  const __m256 vw1 = _mm256_set1_ps(w1 / 16384.0f);
  const __m256i sb = _mm256_set1_epi32(int(sd.b)), sc = _mm256_set1_epi32(int(sd.c));
  // The gather's upper word is the next slice, at most the last (ia <= na - 2).
  const int* b32 = reinterpret_cast<const int*>(hu);
  __m256 acc = zero;
  for (int k = t.first; k <= t.last; ++k) {
    const __mmask8 live = live_at(k, ia_lo, ib_hi);
    if (!live) continue;
    const int wa1 = int(std::lround(planes[k].fa * 16384.0f));
    const __m256i wa = _mm256_set1_epi32((16384 - wa1) | (wa1 << 16));
    const __m256 kf = _mm256_set1_ps(float(k - t.first));
    const AxisAt ab = axis_at(kf, db, pb, hb, mb), ac = axis_at(kf, dc, pc, hc, mc);
    const __m256i ib = ab.i, ic = ac.i;
    const __m256 fb = ab.f, fc = ac.f;
    const __m256i off =
        _mm256_add_epi32(_mm256_set1_epi32(int(planes[k].offset)),
                         _mm256_add_epi32(_mm256_mullo_epi32(ib, sb), _mm256_mullo_epi32(ic, sc)));
    auto corner = [&](__m256i o) FLUORO_AVX512 {
      const __m256i g = _mm256_mmask_i32gather_epi32(_mm256_setzero_si256(), live, o, b32, 2);
      return _mm256_cvtepi32_ps(_mm256_madd_epi16(_mm256_max_epi16(g, air), wa));
    };
    const __m256 v00 = corner(off), v10 = corner(_mm256_add_epi32(off, sb));
    const __m256 v01 = corner(_mm256_add_epi32(off, sc));
    const __m256 v11 = corner(_mm256_add_epi32(off, _mm256_add_epi32(sb, sc)));
    const __m256 c0 = _mm256_fmadd_ps(fb, _mm256_sub_ps(v10, v00), v00);
    const __m256 c1 = _mm256_fmadd_ps(fb, _mm256_sub_ps(v11, v01), v01);
    const __m256 m = _mm256_fmadd_ps(vw1, _mm256_fmadd_ps(fc, _mm256_sub_ps(c1, c0), c0), vw0);
    acc = _mm256_mask_add_ps(acc, live, acc, _mm256_max_ps(m, zero));
  }
  _mm256_storeu_ps(out, acc);
}

#undef FLUORO_AVX512

bool cpu_slices_tiles_available() {
  static const bool yes = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") &&
                          __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
                          __builtin_cpu_supports("avx512vl");
  return yes;
}

}  // namespace fluoro::detail
