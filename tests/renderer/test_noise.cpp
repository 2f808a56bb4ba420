// The detector's counter-based noise (noise.h): the inverse normal against Boost's, the normals'
// moments, tails and distribution, Poisson deviates against the exact law at low and high means,
// every deviate a function of (key, pixel) alone, and refusals.
#include <gtest/gtest.h>

#include <Random123/philox.h>
#include <algorithm>

#include <boost/math/special_functions/erf.hpp>
#include <cmath>
#include <cstdio>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

#include "fluoro/renderer/detector.h"
#include "fluoro/renderer/noise.h"

namespace fluoro {
namespace {

double phi(double z) { return 0.5 * std::erfc(-z / std::sqrt(2.0)); }

TEST(Noise, TheInverseNormalOfAWordMatchesBoost) {
  // Every 40009th word, and the 65536 words at each end (the tails, where u or 1 - u is tiny).
  double worst = 0, worst_tail = 0;
  auto check = [&](std::uint32_t w) {
    const double u = (double(w) + 0.5) * 0x1p-32;
    const double want = std::sqrt(2.0) * boost::math::erf_inv(2.0 * u - 1.0);
    const double err = std::abs(noise::normal_from_word(w) - want) / std::max(1.0, std::abs(want));
    double& slot = std::abs(want) < 5.5 ? worst : worst_tail;
    slot = std::max(slot, err);
  };
  for (std::uint64_t i = 0; i < (1ull << 32); i += 40009) check(std::uint32_t(i));
  for (std::uint32_t i = 0; i < 65536; ++i) check(i), check(~i);
  std::printf("inverse normal: worst relative error %.2e (|z| < 5.5), %.2e beyond\n", worst,
              worst_tail);
  EXPECT_LT(worst, 1e-6);
  // Beyond 5.5 (the last 2e-8 of each tail) Giles' float fit leaves its range: at most 4e-4.
  EXPECT_LT(worst_tail, 5e-4);
  // The extreme words reach the 2^-33 tails: |z| = 6.34, not a clipped value.
  EXPECT_NEAR(noise::normal_from_word(0), -6.338, 3e-3);
  EXPECT_NEAR(noise::normal_from_word(0xffffffffu), 6.338, 3e-3);
}

// z[k] is the inverse normal of word k % 4 of Random123's Philox4x32-10 at counter
// (k / 4, 0, 0, 0) under the key: the vectorised generator draws the library's numbers.
TEST(Noise, NormalsAreRandom123sPhiloxWords) {
  for (std::uint64_t key : {0ull, 1ull, 0x0123456789abcdefull}) {
    std::vector<float> z(1003);
    noise::standard_normals(key, z.data(), z.size());
    const r123::Philox4x32 philox;
    const r123::Philox4x32::key_type k = {{std::uint32_t(key), std::uint32_t(key >> 32)}};
    for (std::size_t i = 0; i < z.size(); ++i) {
      const auto words = philox({{std::uint32_t(i / 4), 0, 0, 0}}, k);
      ASSERT_EQ(z[i], noise::normal_from_word(words.v[i % 4])) << key << " " << i;
    }
  }
}

TEST(Noise, NormalsHaveTheMomentsTailsAndLawOfTheStandardNormal) {
  const std::size_t n = std::size_t(1) << 22;
  std::vector<float> z(n);
  noise::standard_normals(0x5eed, z.data(), n);
  double m1 = 0, m2 = 0, m3 = 0, m4 = 0, lag = 0;
  std::size_t beyond3 = 0, beyond4 = 0;
  for (std::size_t k = 0; k < n; ++k) {
    const double x = z[k];
    m1 += x, m2 += x * x, m3 += x * x * x, m4 += x * x * x * x;
    if (k + 1 < n) lag += x * z[k + 1];
    beyond3 += std::abs(x) > 3.0, beyond4 += std::abs(x) > 4.0;
  }
  const double N = double(n), se = 1.0 / std::sqrt(N);
  std::printf("mean %.2e, variance %.5f, skew %.2e, kurtosis %.4f, lag-1 correlation %.2e\n",
              m1 / N, m2 / N, m3 / N, m4 / N, lag / N);
  EXPECT_NEAR(m1 / N, 0.0, 5 * se);
  EXPECT_NEAR(m2 / N, 1.0, 5 * std::sqrt(2.0) * se);
  EXPECT_NEAR(m3 / N, 0.0, 5 * std::sqrt(15.0) * se);
  EXPECT_NEAR(m4 / N, 3.0, 5 * std::sqrt(96.0) * se);
  EXPECT_NEAR(lag / N, 0.0, 5 * se);  // neighbouring pixels independent
  const double p3 = 2 * phi(-3.0), p4 = 2 * phi(-4.0);
  EXPECT_NEAR(double(beyond3), N * p3, 5 * std::sqrt(N * p3));
  EXPECT_NEAR(double(beyond4), N * p4, 5 * std::sqrt(N * p4));
  // Kolmogorov-Smirnov distance against the normal CDF (1.95 / sqrt(N) is its 0.1 % level).
  std::sort(z.begin(), z.end());
  double ks = 0;
  for (std::size_t k = 0; k < n; k += 7) {
    const double f = phi(z[k]);
    ks = std::max({ks, std::abs(f - double(k) / N), std::abs(f - double(k + 1) / N)});
  }
  std::printf("KS distance %.2e (0.1 %% level %.2e)\n", ks, 1.95 * se);
  EXPECT_LT(ks, 1.95 * se);
}

TEST(Noise, EachDeviateDependsOnItsKeyAndPixelAlone) {
  std::vector<float> a(1000), b(4099), c(1000);
  noise::standard_normals(42, a.data(), a.size());
  noise::standard_normals(42, b.data(), b.size());
  noise::standard_normals(43, c.data(), c.size());
  double corr = 0;
  for (std::size_t k = 0; k < a.size(); ++k) {
    EXPECT_EQ(a[k], b[k]) << k;  // a prefix of a longer draw
    corr += double(a[k]) * c[k];
  }
  EXPECT_LT(std::abs(corr / 1000.0), 5.0 / std::sqrt(1000.0));  // another key: independent
  // Poisson deviates: the same (key, pixel, mean), the same count, in any order.
  std::vector<std::int64_t> fwd, back;
  for (std::uint64_t k = 0; k < 200; ++k) fwd.push_back(noise::poisson(42, k, 37.5));
  for (std::uint64_t k = 200; k-- > 0;) back.push_back(noise::poisson(42, k, 37.5));
  std::reverse(back.begin(), back.end());
  EXPECT_EQ(fwd, back);
  // Through the detector: pixel k's noise does not change when other pixels do.
  Image t1(64, 64, 0.5), t2(64, 64, 0.5);
  for (std::size_t k = 0; k < t2.px.size(); k += 2) t2.px[k] = 0.01;  // below 100 photons
  DetectorModel d;
  d.electronic_sigma = 3.0;
  const Image n1 = detect(t1, 4000.0, d, 9), n2 = detect(t2, 4000.0, d, 9);
  for (std::size_t k = 1; k < t1.px.size(); k += 2) ASSERT_EQ(n1.px[k], n2.px[k]) << k;
}

// Chi-square of N deviates against the exact Poisson law (bins with under 5 expected pooled
// into their neighbours), and their mean and variance.
TEST(Noise, PoissonDeviatesFollowTheExactLaw) {
  const std::size_t n = 200000;
  for (double lambda : {0.05, 0.7, 3.2, 9.99, 10.0, 23.7, 57.0, 99.9, 1000.0}) {
    std::map<std::int64_t, double> seen;
    double sum = 0, sum2 = 0;
    for (std::size_t k = 0; k < n; ++k) {
      const std::int64_t x = noise::poisson(0xfeed + std::uint64_t(lambda * 1000), k, lambda);
      ASSERT_GE(x, 0);
      seen[x] += 1;
      sum += double(x), sum2 += double(x) * double(x);
    }
    // Bins from the mode outwards while each expects at least 5; the two tails pooled.
    const auto expect = [&](std::int64_t x) {
      return double(n) *
             std::exp(double(x) * std::log(lambda) - lambda - std::lgamma(double(x) + 1.0));
    };
    std::int64_t lo = std::int64_t(lambda), hi = lo;
    while (lo > 0 && expect(lo - 1) >= 5) --lo;
    while (expect(hi + 1) >= 5) ++hi;
    double chi2 = 0, in_bins = 0, e_in = 0, e_below = 0;
    for (std::int64_t x = lo; x <= hi; ++x) {
      const double e = expect(x), o = seen.count(x) ? seen[x] : 0.0;
      chi2 += (o - e) * (o - e) / e;
      in_bins += o, e_in += e;
    }
    for (std::int64_t x = 0; x < lo; ++x) e_below += expect(x);
    double below = 0;
    for (const auto& [x, count] : seen)
      if (x < lo) below += count;
    const double above = double(n) - in_bins - below, e_above = double(n) - e_in - e_below;
    int dof = int(hi - lo);
    for (auto [o, e] : {std::pair{below, e_below}, std::pair{above, e_above}})
      if (e >= 1.0) {
        chi2 += (o - e) * (o - e) / e;
        ++dof;
      }
    const double mean = sum / double(n), var = sum2 / double(n) - mean * mean;
    const double limit = dof + 5.0 * std::sqrt(2.0 * dof);
    std::printf("lambda %7.2f: mean %.4f, variance %.4f, chi2 %.1f on %d dof (limit %.1f)\n",
                lambda, mean, var, chi2, dof, limit);
    EXPECT_NEAR(mean, lambda, 5 * std::sqrt(lambda / double(n)));
    EXPECT_NEAR(var / lambda, 1.0, 5 * std::sqrt((1.0 / lambda + 2.0) / double(n)));
    if (dof > 0) {
      EXPECT_LT(chi2, limit) << lambda;
    }
  }
}

TEST(Noise, AbsurdMeansAreRefusedByName) {
  for (double bad : {-1.0, std::nan(""), 1e7, double(INFINITY)}) {
    try {
      (void)noise::poisson(1, 0, bad);
      ADD_FAILURE() << bad;
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("lambda"), std::string::npos) << e.what();
    }
  }
  EXPECT_EQ(noise::poisson(1, 0, 0.0), 0);
}

}  // namespace
}  // namespace fluoro
