// The slice-stack integral of the `slices` GPU method, computed natively on the CPU: each ray
// visits the planes of the stack in order, weighting mu at its crossing by the length of the
// ray inside that plane's slab and inside the box. A ray's planes lie in a thin sheet of the
// volume that stays in cache (the shear-warp idea without the warp), and along a plane's axis
// the position is affine in the plane index, so 8 planes vectorise as one step.
// Rays are spread over all cores by detector row.
#include "cpu_slices.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <optional>

#include <immintrin.h>

#include "fluoro/renderer/reference.h"
#include "parallel.h"

namespace fluoro::detail {
namespace {

struct Strides {
  std::ptrdiff_t a, b, c;  // element strides of the stack axis and the two in-plane axes
};

// mu of an interpolated HU value: the water law in arithmetic, other models through the
// per-HU table with linear interpolation (piecewise linear between integer HU, like the LUT).
struct Mu {
  bool linear;
  float w0, w1;  // mu = max(0, w0 + w1 * HU)
  const MuTable* table;
  float operator()(float hu) const {
    if (linear) return std::max(0.0f, w0 + w1 * hu);
    const float f = std::floor(hu);
    const auto h0 = std::int16_t(std::clamp(f, -32768.0f, 32766.0f));
    const float m0 = float((*table)(h0)), m1 = float((*table)(std::int16_t(h0 + 1)));
    return m0 + (hu - f) * (m1 - m0);
  }
};

// The hot loop: `count` whole slabs, planes at xa0 + k h, the water law, trilinear (two
// bilinear slices). Portable version; `first` is the first k.
float interior_water_scalar(const std::int16_t* hu, Strides sd, int first, int count, float xa0,
                            float h, float xb, float xc, float dxb, float dxc, int na, int nb,
                            int nc, float w0, float w1) {
  const float ha = float(na - 1), hb = float(nb - 1), hc = float(nc - 1);
  float acc = 0.0f;
  for (int k = first; k < first + count; ++k) {
    // Plain ternaries on values (not std::min/max on references): branch-free min/max.
    float ca = xa0 + float(k) * h, cb = xb + float(k) * dxb, cc = xc + float(k) * dxc;
    ca = ca < 0.0f ? 0.0f : (ca > ha ? ha : ca);
    cb = cb < 0.0f ? 0.0f : (cb > hb ? hb : cb);
    cc = cc < 0.0f ? 0.0f : (cc > hc ? hc : cc);
    int ia = int(ca), ib = int(cb), ic = int(cc);
    ia = ia > na - 2 ? na - 2 : ia;
    ib = ib > nb - 2 ? nb - 2 : ib;
    ic = ic > nc - 2 ? nc - 2 : ic;
    const float fa = ca - float(ia), fb = cb - float(ib), fc = cc - float(ic);
    auto air = [](float v) { return v < -1024.0f ? -1024.0f : v; };
    auto bilinear = [&](const std::int16_t* q) {
      const float v00 = air(q[0]), v10 = air(q[sd.b]), v01 = air(q[sd.c]),
                  v11 = air(q[sd.b + sd.c]);
      const float c0 = v00 + fb * (v10 - v00), c1 = v01 + fb * (v11 - v01);
      return c0 + fc * (c1 - c0);
    };
    const std::int16_t* q = hu + ia * sd.a + ib * sd.b + ic * sd.c;
    const float s0 = bilinear(q), s1 = bilinear(q + sd.a);
    const float m = w0 + w1 * (s0 + fa * (s1 - s0));
    acc += m > 0.0f ? m : 0.0f;
  }
  return acc;
}

__attribute__((target("avx2,fma"))) inline __m256 lo16(__m256i g) {
  return _mm256_cvtepi32_ps(_mm256_srai_epi32(_mm256_slli_epi32(g, 16), 16));
}
__attribute__((target("avx2,fma"))) inline __m256 hi16(__m256i g) {
  return _mm256_cvtepi32_ps(_mm256_srai_epi32(g, 16));
}

// The same, 8 planes per step with AVX2 gathers (GCC 12 does not vectorise the loop above:
// x86 has no 16-bit gather). A 32-bit gather at an int16 address loads the voxel and the next
// one along x; when an in-plane axis is x (stride 1) that is the bilinear neighbour, so two
// gathers per slice fetch its four corners. The upper half may read one voxel past the last:
// blocks that could reach the volume's end fall back to the scalar loop.
__attribute__((target("avx2,fma"))) float interior_water_avx2(
    const std::int16_t* hu, const std::int16_t* last, Strides sd, int count, float xa0, float h,
    float xb, float xc, float dxb, float dxc, int na, int nb, int nc, float w0, float w1) {
  const __m256 ha = _mm256_set1_ps(float(na - 1)), hb = _mm256_set1_ps(float(nb - 1)),
               hc = _mm256_set1_ps(float(nc - 1));
  const __m256i ma = _mm256_set1_epi32(na - 2), mb = _mm256_set1_epi32(nb - 2),
                mc = _mm256_set1_epi32(nc - 2);
  const __m256i sa = _mm256_set1_epi32(int(sd.a)), sb = _mm256_set1_epi32(int(sd.b)),
                sc = _mm256_set1_epi32(int(sd.c));
  const __m256 air = _mm256_set1_ps(-1024.0f), zero = _mm256_setzero_ps();
  const __m256 vw0 = _mm256_set1_ps(w0), vw1 = _mm256_set1_ps(w1);
  const int* b32 = reinterpret_cast<const int*>(hu);
  const bool b_is_x = sd.b == 1, c_is_x = sd.c == 1;
  // The far corner of the volume, less one voxel of headroom for a gather's upper half.
  const std::ptrdiff_t safe = (last - hu) - 1;
  auto slice = [&](__m256i off, __m256 fb, __m256 fc) __attribute__((target("avx2,fma"))) {
    __m256 v00, v10, v01, v11;
    if (b_is_x || c_is_x) {
      const __m256i g0 = _mm256_i32gather_epi32(b32, off, 2);
      const __m256i g1 = _mm256_i32gather_epi32(b32, _mm256_add_epi32(off, b_is_x ? sc : sb), 2);
      if (b_is_x)
        v00 = lo16(g0), v10 = hi16(g0), v01 = lo16(g1), v11 = hi16(g1);
      else
        v00 = lo16(g0), v01 = hi16(g0), v10 = lo16(g1), v11 = hi16(g1);
    } else {
      v00 = lo16(_mm256_i32gather_epi32(b32, off, 2));
      v10 = lo16(_mm256_i32gather_epi32(b32, _mm256_add_epi32(off, sb), 2));
      v01 = lo16(_mm256_i32gather_epi32(b32, _mm256_add_epi32(off, sc), 2));
      v11 = lo16(_mm256_i32gather_epi32(b32, _mm256_add_epi32(off, _mm256_add_epi32(sb, sc)), 2));
    }
    v00 = _mm256_max_ps(v00, air), v10 = _mm256_max_ps(v10, air);
    v01 = _mm256_max_ps(v01, air), v11 = _mm256_max_ps(v11, air);
    const __m256 c0 = _mm256_fmadd_ps(fb, _mm256_sub_ps(v10, v00), v00);
    const __m256 c1 = _mm256_fmadd_ps(fb, _mm256_sub_ps(v11, v01), v01);
    return _mm256_fmadd_ps(fc, _mm256_sub_ps(c1, c0), c0);
  };
  __m256 acc = zero;
  int k = 0;
  const __m256i ilane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  for (; k < count; k += 8) {
    // A last block shorter than 8 repeats its last plane in the spare lanes and masks them
    // out of the sum, so every plane goes through the vector path.
    const __m256i kk = _mm256_min_epi32(_mm256_add_epi32(_mm256_set1_epi32(k), ilane),
                                        _mm256_set1_epi32(count - 1));
    const __m256 live =
        _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(count - k), ilane));
    const __m256 kf = _mm256_cvtepi32_ps(kk);
    __m256 ca = _mm256_fmadd_ps(kf, _mm256_set1_ps(h), _mm256_set1_ps(xa0));
    __m256 cb = _mm256_fmadd_ps(kf, _mm256_set1_ps(dxb), _mm256_set1_ps(xb));
    __m256 cc = _mm256_fmadd_ps(kf, _mm256_set1_ps(dxc), _mm256_set1_ps(xc));
    ca = _mm256_min_ps(_mm256_max_ps(ca, zero), ha);
    cb = _mm256_min_ps(_mm256_max_ps(cb, zero), hb);
    cc = _mm256_min_ps(_mm256_max_ps(cc, zero), hc);
    const __m256i ia = _mm256_min_epi32(_mm256_cvttps_epi32(ca), ma);
    const __m256i ib = _mm256_min_epi32(_mm256_cvttps_epi32(cb), mb);
    const __m256i ic = _mm256_min_epi32(_mm256_cvttps_epi32(cc), mc);
    const __m256 fa = _mm256_sub_ps(ca, _mm256_cvtepi32_ps(ia));
    const __m256 fb = _mm256_sub_ps(cb, _mm256_cvtepi32_ps(ib));
    const __m256 fc = _mm256_sub_ps(cc, _mm256_cvtepi32_ps(ic));
    const __m256i off =
        _mm256_add_epi32(_mm256_mullo_epi32(ia, sa),
                         _mm256_add_epi32(_mm256_mullo_epi32(ib, sb), _mm256_mullo_epi32(ic, sc)));
    // Reach of this block: its largest base offset plus one slice, one row and one column.
    alignas(32) int o[8];
    _mm256_store_si256(reinterpret_cast<__m256i*>(o), off);
    int top = o[0];
    for (int l = 1; l < 8; ++l) top = o[l] > top ? o[l] : top;
    if (std::ptrdiff_t(top) + sd.a + sd.b + sd.c > safe) break;
    const __m256 s0 = slice(off, fb, fc), s1 = slice(_mm256_add_epi32(off, sa), fb, fc);
    const __m256 m = _mm256_fmadd_ps(vw1, _mm256_fmadd_ps(fa, _mm256_sub_ps(s1, s0), s0), vw0);
    acc = _mm256_add_ps(acc, _mm256_and_ps(live, _mm256_max_ps(m, zero)));
  }
  float tail = 0.0f;
  if (k < count)
    tail =
        interior_water_scalar(hu, sd, k, count - k, xa0, h, xb, xc, dxb, dxc, na, nb, nc, w0, w1);
  alignas(32) float v[8];
  _mm256_store_ps(v, acc);
  return ((v[0] + v[1]) + (v[2] + v[3])) + ((v[4] + v[5]) + (v[6] + v[7])) + tail;
}

// Eight rays of one detector row at a time, plane by plane (the hot path on AVX-512 machines).
// Every ray crosses plane k at the same index coordinate along the stack axis, and where one
// in-plane axis is x (stride 1), the eight rays of a row usually share their voxel row along
// the other axis and lie within a few voxels along x. Two 32-byte loads of that row and one
// two-source word permute (vpermt2w) then give each lane its two neighbours along x, so a plane
// costs eight loads and four permutes for eight rays where the per-ray loop spends four gathers on
// eight planes of one ray. Rays that straddle two rows load a third and blend; planes where
// they spread over more than two rows or 30 voxels, or whose loads would pass the volume's
// end, take masked gathers.

// Where plane k reads the stack axis: the offset of its lower voxel slice, and the weight of
// the upper one (the same for every ray).
struct PlaneAt {
  std::ptrdiff_t offset;
  float fa;
};

struct Tile {
  int first = 0, last = -1;        // the planes any lane needs
  alignas(32) int a[8], b[8];      // each lane's interior planes (a > b: none)
  alignas(32) float pb[8], pc[8];  // in-plane position (B, C) at plane `first`
  alignas(32) float db[8], dc[8];  // ... and its change per plane
};

#define FLUORO_AVX512 __attribute__((target("avx2,fma,avx512f,avx512bw,avx512vl")))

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

}  // namespace

bool cpu_slices_tiles_available() {
  static const bool yes = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") &&
                          __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
                          __builtin_cpu_supports("avx512vl");
  return yes;
}

SliceStack slice_stack(const VolumeGrid& g, const Projection& p, double step) {
  SliceStack s;
  for (int a = 1; a < 3; ++a)
    if (std::abs(glm::dot(g.direction[a], p.d)) > std::abs(glm::dot(g.direction[s.axis], p.d)))
      s.axis = a;
  const int gaps = std::max(1, int(std::ceil(g.dims[s.axis] / step - 1e-9)));
  s.spacing = double(g.dims[s.axis]) / gaps;
  s.planes = gaps + 1;
  return s;
}

namespace {

// render_cpu_slices into `img` (the detector's size): only the pixels `cast` marks (all
// without), the others left as they are.
void cpu_slices_into(const Volume& v, const Projection& p, const Attenuation& att,
                     const SliceStack& st, const Motion* motion,
                     const std::vector<std::uint8_t>* cast, CpuSlicesKernel kernel, Image& img) {
  if (motion && !motion->active()) motion = nullptr;
  const VolumeGrid& g = v.grid;
  const int A = st.axis, B = (A + 1) % 3, C = (A + 2) % 3;
  const glm::ivec3 n = g.dims;
  const std::ptrdiff_t stride[3] = {1, n.x, std::ptrdiff_t(n.x) * n.y};
  const Strides sd{stride[A], stride[B], stride[C]};
  // The per-HU table (512 KB) only for models the shader-style arithmetic cannot express:
  // the water law, the common case, allocates nothing per frame.
  const bool linear = att.model() == Attenuation::Model::water_linear;
  std::optional<MuTable> table;
  if (!linear) table.emplace(att);
  const Mu mu{linear, float(att.mu_water()), float(att.mu_water() / 1000.0),
              table ? &*table : nullptr};
  const glm::dmat3 inv = glm::inverse(g.index_to_lps_linear());
  const glm::dvec3 s = g.lps_to_index(p.source);
  const double h = st.spacing;
  const std::int16_t* hu = v.hu.data();
  const int nb = n[B], nc = n[C], na = n[A];
  const std::int16_t* last = hu + v.hu.size() - 1;
  // 32-bit gather offsets: volumes under 2^31 voxels (2048 x 1024 x 1024) on AVX2 machines.
  static const bool cpu_has_avx2 = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  const bool use_avx2 = cpu_has_avx2 && v.hu.size() < (std::size_t(1) << 31);

  // HU of the volume at plane position xa (index coordinate along A) and in-plane (xb, xc),
  // clamped to the voxel-centre range like GL_CLAMP_TO_EDGE; padding reads as -1024.
  auto static_sample = [&](double xa, double xb, double xc) -> float {
    auto split = [](double x, int len, int& i0, float& f) {
      const double c = std::clamp(x, 0.0, double(len - 1));
      i0 = std::min(int(c), std::max(len - 2, 0));
      f = float(c - i0);
    };
    int ib, ic;
    float fb, fc;
    split(xb, nb, ib, fb);
    split(xc, nc, ic, fc);
    const std::ptrdiff_t db = nb > 1 ? sd.b : 0, dc = nc > 1 ? sd.c : 0;
    auto plane = [&](int ia) {
      const std::int16_t* q = hu + ia * sd.a + ib * sd.b + ic * sd.c;
      auto at = [&](std::ptrdiff_t o) { return float(std::max(q[o], kHuAirClamp)); };
      const float c0 = at(0) + fb * (at(db) - at(0));
      const float c1 = at(dc) + fb * (at(dc + db) - at(dc));
      return c0 + fc * (c1 - c0);
    };
    int ia;
    float fa;
    split(xa, na, ia, fa);
    const float h0 = plane(ia);
    return na > 1 ? h0 + fa * (plane(ia + 1) - h0) : h0;
  };
  // With motion, the index point (in A, B, C order) moved through the field first.
  const glm::dmat3 i2mm = g.index_to_lps_linear();
  auto sample = [&](double xa, double xb, double xc) -> float {
    if (!motion) return static_sample(xa, xb, xc);
    glm::dvec3 x;
    x[A] = xa, x[B] = xb, x[C] = xc;
    const glm::dvec3 w = x + inv * motion->backward_mm(g.origin + i2mm * x);
    return static_sample(w[A], w[B], w[C]);
  };

  const bool fast = mu.linear && na > 1 && nb > 1 && nc > 1 && !motion;
  // A ray's set-up: where it enters and leaves the box, its partial end slabs (summed here),
  // and its interior planes, whose in-plane positions are affine in the plane index.
  struct Ray {
    double sum = 0.0;     // the end slabs
    double weight = 0.0;  // the interior sum of mu times this: its slabs' length in t
    double length = 0.0;  // source to pixel, mm
    int a = 1, b = 0;     // the interior planes (a > b: none)
    double pb = 0.0, pc = 0.0, db = 0.0, dc = 0.0;  // (B, C) at plane 0, and per plane
  };
  auto set_up = [&](int i, int j, Ray& r) {
    r = Ray{};
    const glm::dvec3 pix_mm = p.pixel_centre(i, j);
    const glm::dvec3 dl = inv * (pix_mm - g.origin) - s;  // source -> pixel, index space
    if (std::abs(dl[A]) < 1e-12) return;
    r.length = glm::length(pix_mm - p.source);
    // The line first, for rays that miss too: a tile's lanes stay in order along x.
    // (Reciprocals, not divisions: a dozen divisions per ray cost a tenth of the frame.)
    const double rA = 1.0 / dl[A];
    const double dtc = h * rA;  // t from one plane to the next
    const double t_0 = (-0.5 - s[A]) * rA;
    r.pb = s[B] + t_0 * dl[B], r.pc = s[C] + t_0 * dl[C];
    r.db = dtc * dl[B], r.dc = dtc * dl[C];
    double t0 = 0.0, t1 = 1.0;
    for (int a = 0; a < 3; ++a) {
      const double lo = -0.5, hi = n[a] - 0.5;
      if (dl[a] == 0.0) {
        if (s[a] < lo || s[a] > hi) return;
      } else {
        const double ra = 1.0 / dl[a];
        double ta = (lo - s[a]) * ra, tb = (hi - s[a]) * ra;
        if (ta > tb) std::swap(ta, tb);
        t0 = std::max(t0, ta);
        t1 = std::min(t1, tb);
      }
    }
    if (t1 <= t0) return;
    // Plane k sits at xa = -0.5 + k h; its slab spans h along A, i.e. dt = h/|dl_A|.
    const double xa0 = s[A] + t0 * dl[A], xa1 = s[A] + t1 * dl[A];
    const int k_lo = std::max(0, int(std::floor((std::min(xa0, xa1) + 0.5) / h)) - 1);
    const int k_hi = std::min(st.planes - 1, int(std::ceil((std::max(xa0, xa1) + 0.5) / h)) + 1);
    const double half_dt = 0.5 * std::abs(dtc);
    auto plane_t = [&](int k) { return t_0 + k * dtc; };
    auto full = [&](int k) {  // the plane's whole slab lies inside [t0, t1]
      const double tc = plane_t(k);
      return tc - half_dt >= t0 && tc + half_dt <= t1;
    };
    // Partial slabs at the ends (entry and exit faces, a source inside the box): exact
    // overlap weights, general sampling.
    auto edge = [&](int k) {
      const double tc = plane_t(k);
      const double w = std::min(t1, tc + half_dt) - std::max(t0, tc - half_dt);
      if (w <= 0.0) return;
      const double t = std::clamp(tc, t0, t1);
      r.sum += w * mu(sample(s[A] + t * dl[A], s[B] + t * dl[B], s[C] + t * dl[C]));
    };
    int a = k_lo, b = k_hi;
    while (a <= b && !full(a)) edge(a++);
    while (b >= a && !full(b)) edge(b--);
    r.a = a, r.b = b;
    r.weight = 2.0 * half_dt;
  };
  // The interior of one ray: whole slabs, positions linear in k. Single precision from here:
  // the in-plane coordinates stay below 2^13 voxels, far inside float's exact range.
  auto interior = [&](const Ray& r) -> double {
    if (r.a > r.b) return 0.0;
    const float xb = float(r.pb + r.a * r.db), xc = float(r.pc + r.a * r.dc);
    const float dxb = float(r.db), dxc = float(r.dc);
    const float xa = float(-0.5 + r.a * h), fh = float(h);
    float acc = 0.0f;
    if (fast) {
      const int count = r.b - r.a + 1;
      acc = use_avx2 ? interior_water_avx2(hu, last, sd, count, xa, fh, xb, xc, dxb, dxc, na, nb,
                                           nc, mu.w0, mu.w1)
                     : interior_water_scalar(hu, sd, 0, count, xa, fh, xb, xc, dxb, dxc, na, nb, nc,
                                             mu.w0, mu.w1);
    } else {
      // Positions from k, not summed up plane by plane (float steps drift by 1e-3 voxel
      // over a few hundred planes, visible at a bone's edge).
      for (int k = r.a; k <= r.b; ++k)
        acc += mu(sample(-0.5 + k * h, r.pb + k * r.db, r.pc + k * r.dc));
    }
    return double(acc);
  };
  // Eight rays at a time where the machine has AVX-512 (BW, VL).
  const bool tiles =
      fast && use_avx2 && cpu_slices_tiles_available() && kernel != CpuSlicesKernel::per_ray;
  std::vector<PlaneAt> planes;
  if (tiles) {
    planes.resize(std::size_t(st.planes));
    for (int k = 0; k < st.planes; ++k) {
      // As the per-ray loop: the position in float, clamped to the voxel centres.
      float ca = float(-0.5 + k * h);
      ca = std::clamp(ca, 0.0f, float(na - 1));
      const int ia = std::min(int(ca), na - 2);
      planes[std::size_t(k)] = {std::ptrdiff_t(ia) * sd.a, ca - float(ia)};
    }
  }

  parallel_for(img.rows, [&](int j) {
    const std::uint8_t* wanted = cast ? cast->data() + std::size_t(j) * img.cols : nullptr;
    // This row's rays, in detector order.
    std::vector<int> columns;
    columns.reserve(std::size_t(img.cols));
    for (int i = 0; i < img.cols; ++i)
      if (!wanted || wanted[i]) columns.push_back(i);
    Ray ray[8];
    for (std::size_t first = 0; first < columns.size(); first += 8) {
      const int lanes = int(std::min<std::size_t>(8, columns.size() - first));
      for (int l = 0; l < lanes; ++l) set_up(columns[first + std::size_t(l)], j, ray[l]);
      float acc[8] = {};
      if (tiles) {
        Tile t;
        t.first = std::numeric_limits<int>::max();
        for (int l = 0; l < 8; ++l) {
          // Spare lanes repeat the last ray's line with no planes: x stays monotonic.
          const Ray& r = ray[std::min(l, lanes - 1)];
          t.a[l] = l < lanes ? r.a : 1, t.b[l] = l < lanes ? r.b : 0;
          if (t.a[l] <= t.b[l])
            t.first = std::min(t.first, t.a[l]), t.last = std::max(t.last, t.b[l]);
        }
        if (t.first <= t.last) {
          for (int l = 0; l < 8; ++l) {
            const Ray& r = ray[std::min(l, lanes - 1)];
            t.pb[l] = float(r.pb + t.first * r.db), t.pc[l] = float(r.pc + t.first * r.dc);
            t.db[l] = float(r.db), t.dc[l] = float(r.dc);
          }
          if (sd.a == 1)
            interior_water_tile_across_x(hu, sd, nb, nc, planes.data(), mu.w0, mu.w1, t, acc);
          else
            interior_water_tile(hu, v.hu.size(), sd, sd.c == 1, nb, nc, planes.data(), mu.w0, mu.w1,
                                t, acc);
        }
      }
      for (int l = 0; l < lanes; ++l) {
        const Ray& r = ray[l];
        const double in = tiles ? double(acc[l]) : interior(r);
        img.at(columns[first + std::size_t(l)], j) = (r.sum + in * r.weight) * r.length;
      }
    }
  });
}

}  // namespace

Image render_cpu_slices(const Volume& v, const Projection& p, const Attenuation& att,
                        const SliceStack& st, const Motion* motion,
                        const std::vector<std::uint8_t>* cast, CpuSlicesKernel kernel) {
  Image img(p.detector.cols, p.detector.rows);
  cpu_slices_into(v, p, att, st, motion, cast, kernel, img);
  return img;
}

namespace {

// The first rays' positions along one axis: every other pixel, and the last one, so that every
// pixel lies on or between two of them.
std::vector<int> first_rays(int n) {
  std::vector<int> at;
  for (int i = 0; i < n; i += 2) at.push_back(i);
  if (at.back() != n - 1) at.push_back(n - 1);
  return at;
}

}  // namespace

// Two passes. The first casts the rays at (xs[a], ys[b]). A cell between four of them is
// smooth when its corners' second differences along x and along y (over the first rays'
// grid, so about 4 px^2 times the image's curvature) add to at most 8 * tolerance * max(p,
// 0.05): bilinear interpolation's error at the cell's centre is about h^2 |f''| / 8 along
// each axis. The second pass casts the rest of every cell that is not smooth.
Image render_cpu_slices_refined(const Volume& v, const Projection& p, const Attenuation& att,
                                const SliceStack& st, const Motion* motion, double tolerance,
                                double* cast_share) {
  const int cols = p.detector.cols, rows = p.detector.rows;
  // A second difference needs three first rays along each axis: smaller detectors cast all.
  if (cols < 5 || rows < 5) {
    if (cast_share) *cast_share = 1.0;
    return render_cpu_slices(v, p, att, st, motion);
  }
  const std::vector<int> xs = first_rays(cols), ys = first_rays(rows);
  const int nx = int(xs.size()), ny = int(ys.size());
  std::vector<std::uint8_t> cast(std::size_t(cols) * rows, 0);
  for (int y : ys)
    for (int x : xs) cast[std::size_t(y) * cols + x] = 1;
  Image img = render_cpu_slices(v, p, att, st, motion, &cast);
  auto first = [&](int a, int b) { return img.at(xs[std::size_t(a)], ys[std::size_t(b)]); };
  // |second difference| at each first ray, along x and y (0 at the grid's ends: the
  // neighbouring cell's inner corners cover it).
  std::vector<double> dxx(std::size_t(nx) * ny, 0.0), dyy(std::size_t(nx) * ny, 0.0);
  for (int b = 0; b < ny; ++b)
    for (int a = 0; a < nx; ++a) {
      const std::size_t k = std::size_t(b) * nx + a;
      if (a > 0 && a < nx - 1)
        dxx[k] = std::abs(first(a - 1, b) - 2 * first(a, b) + first(a + 1, b));
      if (b > 0 && b < ny - 1)
        dyy[k] = std::abs(first(a, b - 1) - 2 * first(a, b) + first(a, b + 1));
    }
  std::vector<std::uint8_t> smooth(std::size_t(nx - 1) * std::max(ny - 1, 0), 0);
  std::fill(cast.begin(), cast.end(), 0);
  std::size_t second = 0;
  for (int b = 0; b + 1 < ny; ++b)
    for (int a = 0; a + 1 < nx; ++a) {
      double cx = 0, cy = 0, top = 0.05;
      for (int db = 0; db < 2; ++db)
        for (int da = 0; da < 2; ++da) {
          const std::size_t k = std::size_t(b + db) * nx + a + da;
          cx = std::max(cx, dxx[k]);
          cy = std::max(cy, dyy[k]);
          top = std::max(top, first(a + da, b + db));
        }
      if (cx + cy <= 8 * tolerance * top) {
        smooth[std::size_t(b) * (nx - 1) + a] = 1;
        continue;
      }
      for (int y = ys[std::size_t(b)]; y <= ys[std::size_t(b) + 1]; ++y)
        for (int x = xs[std::size_t(a)]; x <= xs[std::size_t(a) + 1]; ++x) {
          const bool cast_first = (y == ys[std::size_t(b)] || y == ys[std::size_t(b) + 1]) &&
                                  (x == xs[std::size_t(a)] || x == xs[std::size_t(a) + 1]);
          if (!cast_first && !cast[std::size_t(y) * cols + x]) {
            cast[std::size_t(y) * cols + x] = 1;
            ++second;
          }
        }
    }
  cpu_slices_into(v, p, att, st, motion, &cast, CpuSlicesKernel::best, img);
  // The smooth cells' inner pixels, bilinear from their corners (a pixel on the edge of a
  // cell that was cast keeps its ray).
  for (int b = 0; b + 1 < ny; ++b)
    for (int a = 0; a + 1 < nx; ++a) {
      if (!smooth[std::size_t(b) * (nx - 1) + a]) continue;
      const int x0 = xs[std::size_t(a)], x1 = xs[std::size_t(a) + 1];
      const int y0 = ys[std::size_t(b)], y1 = ys[std::size_t(b) + 1];
      const double c00 = first(a, b), c10 = first(a + 1, b), c01 = first(a, b + 1),
                   c11 = first(a + 1, b + 1);
      for (int y = y0; y <= y1; ++y)
        for (int x = x0; x <= x1; ++x) {
          const std::size_t k = std::size_t(y) * cols + x;
          const bool is_first = (y == y0 || y == y1) && (x == x0 || x == x1);
          if (is_first || cast[k]) continue;
          const double fx = x1 > x0 ? double(x - x0) / (x1 - x0) : 0.0;
          const double fy = y1 > y0 ? double(y - y0) / (y1 - y0) : 0.0;
          const double top = c00 + fx * (c10 - c00), bottom = c01 + fx * (c11 - c01);
          img.px[k] = top + fy * (bottom - top);
        }
    }
  if (cast_share) *cast_share = double(std::size_t(nx) * ny + second) / (double(cols) * rows);
  return img;
}

}  // namespace fluoro::detail
