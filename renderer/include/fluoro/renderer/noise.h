#pragma once
// Counter-based random numbers for the detector's noise. Every deviate is a function of a key
// and a pixel's index alone (Philox4x32-10, Random123), not of a generator's history: a frame
// is reproducible from (key, pixel), any subset of pixels can be drawn in any order or in
// parallel, and a shader can draw the same numbers. sim/ derives the key from the session's
// seed and the frame number.
#include <cstddef>
#include <cstdint>

namespace fluoro::noise {

// z[k] for k in [0, n): standard normal deviates, z[k] from (key, k) alone. Float precision:
// the inverse normal CDF of a 32-bit uniform, so |z| <= 6.34 (the tail beyond has a
// probability of 1e-10). Vectorised for AVX2.
void standard_normals(std::uint64_t key, float* z, std::size_t n);

// The standard normal deviate standard_normals makes of one 32-bit word w: the inverse normal
// CDF at (w + 0.5) / 2^32, in float: relative error below 1e-6 where |z| < 5.5, below 4e-4 in
// the last 2e-8 of each tail.
float normal_from_word(std::uint32_t w);

// An exact Poisson deviate of mean lambda, 0 <= lambda <= 1e6, from pixel k's own stream
// (independent of standard_normals' z[k]): inversion below 10, Hormann's transformed
// rejection (PTRS) above. Throws std::invalid_argument outside that range or for NaN.
std::int64_t poisson(std::uint64_t key, std::uint64_t k, double lambda);

// Below this mean a count is an exact Poisson deviate; from it on, its normal limit (mean and
// variance exact; skew below 0.1).
inline constexpr double kNormalFrom = 100.0;

// A detector's counts for the means mean[k] (photons, finite, >= 0): out[k] = Poisson(mean[k])
// + N(0, sigma_e^2), the Poisson law as its normal limit from kNormalFrom on (where the
// electronic noise joins the same draw: the variances add). Pixel k's count depends on (key, k,
// mean[k]) alone.
void detector_counts(std::uint64_t key, const double* mean, std::size_t n, double sigma_e,
                     double* out);

}  // namespace fluoro::noise
