// The CPU references against closed-form integrals through uniform boxes, brute-force sampling
// of random volumes, and the hard numerical cases (docs/PHYSICS.md, "Hard cases").
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "fluoro/renderer/image_io.h"
#include "fluoro/renderer/reference.h"
#include "support/renderer.h"

namespace fluoro {
namespace {

const Attenuation kAtt = Attenuation::water_linear(0.02);

// Chord length of a -> b through the LPS box of a volume with identity direction, origin 0.
double box_chord(const VolumeGrid& g, glm::dvec3 a, glm::dvec3 b) {
  double t0 = 0, t1 = 1;
  for (int k = 0; k < 3; ++k) {
    const double lo = -0.5 * g.spacing[k], hi = (g.dims[k] - 0.5) * g.spacing[k];
    const double d = b[k] - a[k];
    if (d == 0) {
      if (a[k] < lo || a[k] > hi) return 0;
      continue;
    }
    double ta = (lo - a[k]) / d, tb = (hi - a[k]) / d;
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
  }
  return t1 > t0 ? (t1 - t0) * glm::length(b - a) : 0;
}

struct Uniform : ::testing::Test {
  std::shared_ptr<Volume> v = test::uniform_volume({20, 13, 7}, {0.8, 1.1, 4.0}, 300);
  const double mu = kAtt.mu(300);  // 0.026 mm^-1
  const MuTable table{kAtt};
  void expect_exact(glm::dvec3 a, glm::dvec3 b, const char* what) {
    const double want = mu * box_chord(v->grid, a, b);
    EXPECT_NEAR(siddon_ray(*v, table, a, b), want, 1e-12 + 1e-10 * want) << what << " (siddon)";
    EXPECT_NEAR(trilinear_ray(*v, kAtt, a, b), want, 1e-12 + 1e-10 * want)
        << what << " (trilinear)";
  }
};

TEST_F(Uniform, RandomRaysMatchClosedForm) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-60, 80);
  for (int n = 0; n < 300; ++n)
    expect_exact({u(rng), u(rng), u(rng)}, {u(rng), u(rng), u(rng)}, "random");
}

TEST_F(Uniform, RaysParallelToVoxelPlanes) {
  // Along x, at y and z exactly on voxel boundaries (j - 1/2) and at voxel centres.
  expect_exact({-50, 0.55, 2.0}, {90, 0.55, 2.0}, "x at y boundary, z boundary");
  expect_exact({-50, 1.1, 4.0}, {90, 1.1, 4.0}, "x through voxel centres");
  expect_exact({3.2, -40, 6.0}, {3.2, 60, 6.0}, "y axis, x on a voxel boundary");
  expect_exact({3.0, 5.0, -30}, {3.0, 5.0, 60}, "z axis");
}

TEST_F(Uniform, RaysThroughCornersAndEdges) {
  // The box diagonal from corner to corner crosses planes of all three axes at the same t
  // whenever spacing ratios allow; scaled index-space diagonals hit voxel corners exactly.
  const glm::dvec3 lo = -0.5 * v->grid.spacing;
  const glm::dvec3 hi = (glm::dvec3(v->grid.dims) - 0.5) * v->grid.spacing;
  expect_exact(lo - (hi - lo), hi + (hi - lo), "main diagonal through corners");
  expect_exact({lo.x, lo.y, 10.0}, {hi.x, hi.y, 10.0}, "along a face diagonal at an edge");
  const glm::dvec3 s = v->grid.spacing;
  expect_exact({-0.5 * s.x, -0.5 * s.y, -0.5 * s.z}, {6.5 * s.x, 6.5 * s.y, 6.5 * s.z},
               "index diagonal");
}

TEST_F(Uniform, GrazingAndMissingRays) {
  const double y_face = -0.5 * v->grid.spacing.y;
  // In the face plane: the box is closed, so the face counts.
  expect_exact({-50, y_face, 10}, {90, y_face, 10}, "in the face plane");
  // Just outside the face, and far away: exactly zero, never NaN.
  EXPECT_EQ(siddon_ray(*v, table, {-50, y_face - 1e-9, 10}, {90, y_face - 1e-9, 10}), 0.0);
  EXPECT_EQ(trilinear_ray(*v, kAtt, {-50, y_face - 1e-9, 10}, {90, y_face - 1e-9, 10}), 0.0);
  EXPECT_EQ(siddon_ray(*v, table, {-500, 900, 10}, {500, 900, 12}), 0.0);
  // Segment ending before the box (detector in front of the volume).
  EXPECT_EQ(siddon_ray(*v, table, {-100, 5, 10}, {-60, 5, 10}), 0.0);
}

TEST_F(Uniform, SourceInsideTheVolume) {
  const glm::dvec3 c = v->grid.box_centre_lps();
  expect_exact(c, c + glm::dvec3(300, 40, 20), "from the centre outwards");
  expect_exact(c, c + glm::dvec3(1, 1, 1), "entirely inside");
}

TEST(Reference, TinyVolumes) {
  const MuTable table(kAtt);
  for (glm::ivec3 dims : {glm::ivec3(1, 1, 1), glm::ivec3(1, 9, 1)}) {
    auto v = test::uniform_volume(dims, {2, 3, 4}, 1000);
    const double mu = kAtt.mu(1000);
    for (auto [a, b] : {std::pair{glm::dvec3(-10, 0.3, 0.2), glm::dvec3(10, 0.3, 0.2)},
                        std::pair{glm::dvec3(0.1, -40, 0.1), glm::dvec3(0.1, 60, 0.1)},
                        std::pair{glm::dvec3(-5, -5, -5), glm::dvec3(7, 30, 9)}}) {
      const double want = mu * box_chord(v->grid, a, b);
      EXPECT_NEAR(siddon_ray(*v, table, a, b), want, 1e-12);
      EXPECT_NEAR(trilinear_ray(*v, kAtt, a, b), want, 1e-12);
    }
  }
}

// Brute force: the midpoint rule with a million steps.
template <class Field>
double brute(glm::dvec3 a, glm::dvec3 b, Field f) {
  const int n = 1'000'000;
  double sum = 0;
  for (int k = 0; k < n; ++k) sum += f(a + (k + 0.5) / n * (b - a));
  return sum * glm::length(b - a) / n;
}

TEST(Reference, RandomVolumeMatchesBruteForce) {
  auto v = test::random_volume({9, 7, 5}, {1.0, 1.5, 3.0}, -1024, 1500, 3);
  const MuTable table(kAtt);
  const VolumeGrid& g = v->grid;
  auto inside = [&](glm::dvec3 x) {
    const glm::dvec3 i = g.lps_to_index(x);
    for (int a = 0; a < 3; ++a)
      if (i[a] < -0.5 || i[a] > g.dims[a] - 0.5) return false;
    return true;
  };
  auto nearest = [&](glm::dvec3 x) {
    if (!inside(x)) return 0.0;
    const glm::dvec3 i = g.lps_to_index(x);
    return table(v->at(std::clamp(int(std::floor(i.x + 0.5)), 0, g.dims.x - 1),
                       std::clamp(int(std::floor(i.y + 0.5)), 0, g.dims.y - 1),
                       std::clamp(int(std::floor(i.z + 0.5)), 0, g.dims.z - 1)));
  };
  auto trilinear = [&](glm::dvec3 x) {
    if (!inside(x)) return 0.0;
    glm::dvec3 i = glm::clamp(g.lps_to_index(x), glm::dvec3(0), glm::dvec3(g.dims - 1));
    glm::ivec3 i0 = glm::min(glm::ivec3(glm::floor(i)), glm::max(g.dims - 2, 0));
    const glm::dvec3 f = i - glm::dvec3(i0);
    double h = 0;
    for (int c = 0; c < 8; ++c) {
      const glm::ivec3 o(c & 1, (c >> 1) & 1, (c >> 2) & 1);
      const glm::ivec3 p = glm::min(i0 + o, g.dims - 1);
      const double w = (o.x ? f.x : 1 - f.x) * (o.y ? f.y : 1 - f.y) * (o.z ? f.z : 1 - f.z);
      h += w * std::max<double>(v->at(p.x, p.y, p.z), kHuAirClamp);
    }
    return kAtt.mu(h);
  };
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> u(-10, 25);
  for (int n = 0; n < 12; ++n) {
    const glm::dvec3 a(u(rng), u(rng), u(rng)), b(u(rng), u(rng), u(rng));
    const double s = siddon_ray(*v, table, a, b), sb = brute(a, b, nearest);
    const double t = trilinear_ray(*v, kAtt, a, b), tb = brute(a, b, trilinear);
    EXPECT_NEAR(s, sb, 2e-5 * std::max(sb, 1.0)) << "siddon ray " << n;
    EXPECT_NEAR(t, tb, 2e-6 * std::max(tb, 1.0)) << "trilinear ray " << n;
  }
}

TEST(Reference, PaddingIsAir) {
  auto air = test::random_volume({16, 16, 16}, {1, 1, 1}, -200, 200, 5);
  auto padded = std::make_shared<Volume>(*air);
  for (int k = 0; k < 16; ++k)
    for (int j = 0; j < 16; ++j)
      for (int i = 0; i < 16; ++i) {
        const std::size_t n = (std::size_t(k) * 16 + j) * 16 + i;
        if (i < 4) air->hu[n] = -1024, padded->hu[n] = -3024;  // outside the scan field
      }
  const Projection p = test::projection(90, 10, 24, air->grid.box_centre_lps(), 1100, 750, 60);
  EXPECT_EQ(render_siddon(*air, p, kAtt).px, render_siddon(*padded, p, kAtt).px);
  EXPECT_EQ(render_trilinear_reference(*air, p, kAtt).px,
            render_trilinear_reference(*padded, p, kAtt).px);
}

TEST(Reference, MetalAndLongDensePathsUnderflowCleanly) {
  auto v = test::uniform_volume({40, 40, 40}, {10, 10, 10}, 30000);
  const Projection p = test::projection(30, 20, 16, v->grid.box_centre_lps(), 1100, 750, 80);
  for (const Image& img : {render_siddon(*v, p, kAtt), render_trilinear_reference(*v, p, kAtt)}) {
    const Image i = intensity_image(img);
    const Image d = display_image(img, {});
    for (std::size_t k = 0; k < img.px.size(); ++k) {
      ASSERT_TRUE(std::isfinite(img.px[k]));
      EXPECT_GT(img.px[k], 200.0);  // hundreds of e-foldings of metal
      EXPECT_GE(i.px[k], 0.0);      // I underflows towards 0, never NaN or negative
      EXPECT_LT(i.px[k], 1e-80);
      ASSERT_TRUE(std::isfinite(d.px[k]));
    }
  }
}

TEST(Reference, AnalyticPhantomChords) {
  // A sphere of radius 10 with amplitude 1000 HU: the diameter integral is mu_water * 20.
  Phantom ph;
  ph.add(ellipsoid("ball", {0, 0, 0}, {10, 10, 10}, 1000));
  EXPECT_NEAR(ph.line_integral({-50, 0, 0}, {50, 0, 0}, 0.02), 0.02 * 20, 1e-12);
  EXPECT_NEAR(ph.line_integral({-50, 6, 0}, {50, 6, 0}, 0.02), 0.02 * 16, 1e-12);
  EXPECT_EQ(ph.line_integral({-50, 11, 0}, {50, 11, 0}, 0.02), 0.0);
  ph.add(cylinder("rod", {0, 0, -5}, {0, 0, 5}, 2, 2, 1000));
  EXPECT_NEAR(ph.line_integral({0, 0, -50}, {0, 0, 50}, 0.02), 0.02 * (20 + 10), 1e-12);
  EXPECT_NEAR(ph.line_integral({-50, 0, 3}, {50, 0, 3}, 0.02), 0.02 * (2 * std::sqrt(91.0) + 4),
              1e-12);
}

TEST(Attenuation, XraylibWaterAndBone) {
  // DESIGN.md: mu_water is about 0.0206 mm^-1 at 60 keV and 0.0193 at 70 keV.
  EXPECT_NEAR(Attenuation::water_linear_kev(60).mu_water(), 0.0206, 0.0002);
  EXPECT_NEAR(Attenuation::water_linear_kev(70).mu_water(), 0.0193, 0.0002);
  const Attenuation wb = Attenuation::water_bone_kev(60);
  EXPECT_NEAR(wb.mu(0), wb.mu_water(), 1e-12);
  EXPECT_NEAR(wb.mu(-1000), 0.0, 1e-12);
  EXPECT_GT(wb.mu(1500), Attenuation::water_linear_kev(60).mu(1500) * 0.9);
  EXPECT_THROW(Attenuation::water_linear(std::nan("")), std::invalid_argument);
  EXPECT_THROW(Attenuation::water_linear(-0.02), std::invalid_argument);
  // The LUT reproduces mu() at its kinks and between entries.
  const auto lut = Attenuation::water_linear(0.02).lut();
  EXPECT_FLOAT_EQ(lut[6], 0.0f);     // -1000 HU
  EXPECT_FLOAT_EQ(lut[256], 0.02f);  // 0 HU
}

}  // namespace
}  // namespace fluoro
