// The per-ray kernels of the CPU slice-stack method (cpu_slices.cpp): the interior slabs of one
// ray, portable and with AVX2 gathers.
#include "cpu_slices_kernels.h"

#include <immintrin.h>

namespace fluoro::detail {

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

namespace {

__attribute__((target("avx2,fma"))) inline __m256 lo16(__m256i g) {
  return _mm256_cvtepi32_ps(_mm256_srai_epi32(_mm256_slli_epi32(g, 16), 16));
}
__attribute__((target("avx2,fma"))) inline __m256 hi16(__m256i g) {
  return _mm256_cvtepi32_ps(_mm256_srai_epi32(g, 16));
}

}  // namespace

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

}  // namespace fluoro::detail
