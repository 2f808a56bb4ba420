#include "fluoro/renderer/noise.h"

#include <Random123/philox.h>
#include <immintrin.h>

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <stdexcept>
#include <vector>

namespace fluoro::noise {
namespace {

using Philox = r123::Philox4x32;  // 10 rounds: Random123's default, the margin it recommends

// The two streams a pixel has: counter word 2 says which (0: the block of four normals that
// holds z[k]; 1 + j: the j-th draw of four uniforms for pixel k's Poisson deviate).
Philox::ctr_type counter(std::uint64_t index, std::uint32_t stream) {
  return {{std::uint32_t(index), std::uint32_t(index >> 32), stream, 0u}};
}
Philox::key_type key_of(std::uint64_t key) {
  return {{std::uint32_t(key), std::uint32_t(key >> 32)}};
}

// A uniform on (0, 1) from 32 bits, never 0 or 1.
double open01(std::uint32_t w) { return (double(w) + 0.5) * 0x1p-32; }

// ln x for a positive normal float, branch-free so loops over it vectorise: Cephes' logf
// (its polynomial on [sqrt(1/2), sqrt(2)), relative error below 2e-7).
inline float log_f(float x) {
  const std::uint32_t i = std::bit_cast<std::uint32_t>(x);
  float e = float(int((i >> 23) & 0xffu) - 126);
  float m = std::bit_cast<float>((i & 0x7fffffu) | 0x3f000000u);  // [0.5, 1)
  const bool low = m < 0.70710678f;
  e = low ? e - 1.0f : e;
  m = low ? m + m - 1.0f : m - 1.0f;
  const float z = m * m;
  float y = 7.0376836292e-2f;
  y = y * m - 1.1514610310e-1f;
  y = y * m + 1.1676998740e-1f;
  y = y * m - 1.2420140846e-1f;
  y = y * m + 1.4249322787e-1f;
  y = y * m - 1.6668057665e-1f;
  y = y * m + 2.0000714765e-1f;
  y = y * m - 2.4999993993e-1f;
  y = y * m + 3.3333331174e-1f;
  y = y * m * z;
  y += -2.12194440e-4f * e;
  y += -0.5f * z;
  return m + y + 0.693359375f * e;
}

// sqrt(2) erfinv(u - (1 - u)) for u = (w + 0.5) / 2^32: the inverse normal CDF at u. Giles'
// single-precision erfinv ("Approximating the erfinv function", GPU Computing Gems, 2011),
// with 1 - x^2 taken as 4 u (1 - u) from the word and its complement, so the tails keep their
// precision where 2u - 1 would round to 1.
inline float normal_of(std::uint32_t word) {
  // (w + 0.5) / 2^32 from its two halves: signed conversions, which vectorise (AVX2 has no
  // unsigned one), each exact; the sum rounds once.
  const auto unit = [](std::uint32_t x) {
    return (float(int(x >> 16)) * 65536.0f + (float(int(x & 0xffffu)) + 0.5f)) * 0x1p-32f;
  };
  const float u = unit(word), v = unit(~word);  // v = 1 - u, as precise as u
  const float x = u - v;
  const float w = -log_f(4.0f * u * v);
  const float a = w - 2.5f;
  float p = 2.81022636e-08f;
  p = 3.43273939e-07f + p * a;
  p = -3.5233877e-06f + p * a;
  p = -4.39150654e-06f + p * a;
  p = 0.00021858087f + p * a;
  p = -0.00125372503f + p * a;
  p = -0.00417768164f + p * a;
  p = 0.246640727f + p * a;
  p = 1.50140941f + p * a;
  const float b = std::sqrt(w) - 3.0f;
  float q = -0.000200214257f;
  q = 0.000100950558f + q * b;
  q = 0.00134934322f + q * b;
  q = -0.00367342844f + q * b;
  q = 0.00573950773f + q * b;
  q = -0.0076224613f + q * b;
  q = 0.00943887047f + q * b;
  q = 1.00167406f + q * b;
  q = 2.83297682f + q * b;
  return 1.41421356f * (w < 5.0f ? p : q) * x;
}

// ln k! for the rejection test, tabulated where PTRS needs it most often.
double log_factorial(std::int64_t k) {
  static const std::array<double, 512> table = [] {
    std::array<double, 512> t{};
    for (std::size_t i = 0; i < t.size(); ++i) t[i] = std::lgamma(double(i) + 1.0);
    return t;
  }();
  return k < std::int64_t(table.size()) ? table[std::size_t(k)] : std::lgamma(double(k) + 1.0);
}

// Philox4x32-10 on eight counters at once in AVX2 registers (the same rounds and constants as
// Random123's philox4x32; a test compares the two): 32x32 -> 64-bit products of the even and
// the odd lanes, their halves blended back into place.
#define FLUORO_AVX2 __attribute__((target("avx2")))
FLUORO_AVX2 inline void mulhilo8(__m256i a, __m256i m, __m256i& hi, __m256i& lo) {
  const __m256i even = _mm256_mul_epu32(a, m);
  const __m256i odd = _mm256_mul_epu32(_mm256_srli_epi64(a, 32), m);
  lo = _mm256_blend_epi32(even, _mm256_slli_epi64(odd, 32), 0xaa);
  hi = _mm256_blend_epi32(_mm256_srli_epi64(even, 32), odd, 0xaa);
}
// Counters (first + i, 0, 0) for i < 8: the index's low and high words, stream 0 (the normals).
FLUORO_AVX2 void philox8(std::uint64_t first, std::uint32_t key0, std::uint32_t key1,
                         std::uint32_t* out) {
  alignas(32) std::uint32_t lo_w[8], hi_w[8];
  for (std::uint64_t i = 0; i < 8; ++i)
    lo_w[i] = std::uint32_t(first + i), hi_w[i] = std::uint32_t((first + i) >> 32);
  __m256i c0 = _mm256_load_si256(reinterpret_cast<const __m256i*>(lo_w));
  __m256i c1 = _mm256_load_si256(reinterpret_cast<const __m256i*>(hi_w));
  __m256i c2 = _mm256_setzero_si256(), c3 = _mm256_setzero_si256();
  const __m256i m0 = _mm256_set1_epi32(int(PHILOX_M4x32_0)),
                m1 = _mm256_set1_epi32(int(PHILOX_M4x32_1));
  std::uint32_t k0 = key0, k1 = key1;
  for (int round = 0; round < 10; ++round) {
    __m256i hi0, lo0, hi1, lo1;
    mulhilo8(c0, m0, hi0, lo0);
    mulhilo8(c2, m1, hi1, lo1);
    c0 = _mm256_xor_si256(_mm256_xor_si256(hi1, c1), _mm256_set1_epi32(int(k0)));
    c2 = _mm256_xor_si256(_mm256_xor_si256(hi0, c3), _mm256_set1_epi32(int(k1)));
    c1 = lo1, c3 = lo0;
    k0 += PHILOX_W32_0, k1 += PHILOX_W32_1;
  }
  // Counter i's four words at out[4i .. 4i+3]: interleave the four registers.
  const __m256i a = _mm256_unpacklo_epi32(c0, c1), b = _mm256_unpackhi_epi32(c0, c1);
  const __m256i c = _mm256_unpacklo_epi32(c2, c3), d = _mm256_unpackhi_epi32(c2, c3);
  const __m256i r0 = _mm256_unpacklo_epi64(a, c), r1 = _mm256_unpackhi_epi64(a, c);
  const __m256i r2 = _mm256_unpacklo_epi64(b, d), r3 = _mm256_unpackhi_epi64(b, d);
  // rK holds counters K and K+4... in 128-bit halves: (0,4) r0, (1,5) r1, (2,6) r2, (3,7) r3.
  auto* o = reinterpret_cast<__m256i*>(out);
  _mm256_storeu_si256(o + 0, _mm256_permute2x128_si256(r0, r1, 0x20));
  _mm256_storeu_si256(o + 1, _mm256_permute2x128_si256(r2, r3, 0x20));
  _mm256_storeu_si256(o + 2, _mm256_permute2x128_si256(r0, r1, 0x31));
  _mm256_storeu_si256(o + 3, _mm256_permute2x128_si256(r2, r3, 0x31));
}

FLUORO_AVX2 void normals_avx2(const std::uint32_t* words, float* z, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i) z[i] = normal_of(words[i]);
}

// Pixels [first, first + n) of the key's normals, n <= kChunk: the words first (L1-resident),
// then the deviates (a loop the compiler vectorises).
constexpr std::size_t kChunk = 2048;
void normals_chunk(std::uint64_t key, std::size_t first, float* z, std::size_t n) {
  static const bool avx2 = __builtin_cpu_supports("avx2");
  alignas(32) std::uint32_t words[kChunk];
  const std::size_t b0 = first / 4, blocks = (n + 31) / 32 * 8;  // first is a multiple of 4
  if (avx2) {
    for (std::size_t b = 0; b < blocks; b += 8)
      philox8(b0 + b, std::uint32_t(key), std::uint32_t(key >> 32), &words[4 * b]);
    normals_avx2(words, z, n);
    return;
  }
  const Philox::key_type k = key_of(key);
  const Philox philox;
  for (std::size_t b = 0; b < blocks; ++b) {
    const Philox::ctr_type r = philox(counter(b0 + b, 0), k);
    for (int j = 0; j < 4; ++j) words[4 * b + std::size_t(j)] = r.v[j];
  }
  for (std::size_t i = 0; i < n; ++i) z[i] = normal_of(words[i]);
}

}  // namespace

void standard_normals(std::uint64_t key, float* z, std::size_t n) {
  for (std::size_t first = 0; first < n; first += kChunk)
    normals_chunk(key, first, z + first, std::min(kChunk, n - first));
}

float normal_from_word(std::uint32_t w) { return normal_of(w); }

namespace {

// poisson() without its checks, for detector_counts' pixels (0 < lambda < 100 there).
std::int64_t poisson_draw(const Philox::key_type& kk, std::uint64_t k, double lambda) {
  const Philox philox;
  if (lambda < 10.0) {
    // Inversion: the first x whose CDF reaches u. Below 10 the search takes lambda + 1 steps
    // on average; a uniform too close to 1 for the sum's rounding stops at the tail's end.
    static const std::array<double, 201> inverse = [] {
      std::array<double, 201> t{};
      for (std::size_t i = 1; i < t.size(); ++i) t[i] = 1.0 / double(i);
      return t;
    }();
    const double u = open01(philox(counter(k, 1), kk).v[0]);
    double p = std::exp(-lambda), cdf = p;
    std::int64_t x = 0;
    while (u > cdf && x < 200) {
      ++x;
      p *= lambda * inverse[std::size_t(x)];
      cdf += p;
    }
    return x;
  }
  // PTRS (W. Hormann, "The transformed rejection method for generating Poisson random
  // variables", Insurance: Mathematics and Economics 12, 1993), as numpy draws it: about 1.15
  // pairs of uniforms per deviate, exact. Most draws end at the first, cheap acceptance (59 %
  // at 40 photons, 67 % at 100); the logarithms are for the rest.
  const double b = 0.931 + 2.53 * std::sqrt(lambda), a = -0.059 + 0.02483 * b;
  const double vr = 0.9277 - 3.6224 / (b - 2.0);
  for (std::uint32_t draw = 1;; ++draw) {
    const Philox::ctr_type r = philox(counter(k, draw), kk);
    for (std::size_t pair = 0; pair < 2; ++pair) {
      const double U = open01(r.v[2 * pair]) - 0.5, V = open01(r.v[2 * pair + 1]);
      const double us = 0.5 - std::abs(U);
      const auto x = std::int64_t(std::floor((2.0 * a / us + b) * U + lambda + 0.43));
      if (us >= 0.07 && V <= vr) return x;
      if (x < 0 || (us < 0.013 && V > us)) continue;
      const double inv_alpha = 1.1239 + 1.1328 / (b - 3.4);
      if (std::log(V) + std::log(inv_alpha) - std::log(a / (us * us) + b) <=
          -lambda + double(x) * std::log(lambda) - log_factorial(x))
        return x;
    }
  }
}

}  // namespace

std::int64_t poisson(std::uint64_t key, std::uint64_t k, double lambda) {
  if (!(lambda >= 0.0 && lambda <= 1e6))
    throw std::invalid_argument("poisson: lambda must be within [0, 1e6]");
  return lambda == 0.0 ? 0 : poisson_draw(key_of(key), k, lambda);
}

void detector_counts(std::uint64_t key, const double* mean, std::size_t n, double sigma_e,
                     double* out) {
  const double var_e = sigma_e * sigma_e;
  const Philox::key_type kk = key_of(key);
  alignas(32) float z[kChunk];
  for (std::size_t first = 0; first < n; first += kChunk) {
    const std::size_t m = std::min(kChunk, n - first);
    normals_chunk(key, first, z, m);
    const double* mu = mean + first;
    double* o = out + first;
    // Every pixel's normal part (a loop that vectorises), then the Poisson pixels' counts.
    for (std::size_t i = 0; i < m; ++i)
      o[i] = mu[i] >= kNormalFrom ? mu[i] + std::sqrt(mu[i] + var_e) * double(z[i])
                                  : sigma_e * double(z[i]);
    for (std::size_t i = 0; i < m; ++i)
      if (mu[i] > 0.0 && mu[i] < kNormalFrom) o[i] += double(poisson_draw(kk, first + i, mu[i]));
  }
}

}  // namespace fluoro::noise
