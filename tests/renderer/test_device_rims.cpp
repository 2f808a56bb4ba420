// The rims of a device segment in the detector (device_segments.h): their extent along a pixel
// axis (rim_extent) and where they touch the cylinder's edges (rim_contacts), the cuts the device
// pass integrates its footprint between, against the rim sampled densely.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <vector>

#include "device_segments.h"
#include "fluoro/renderer/geometry.h"

namespace fluoro {
namespace {

using glm::dvec3;

TEST(DeviceRims, TheExtentIsTheSampledRimsMinAndMax) {
  CArmPose pose;
  pose.primary_deg = 23;
  pose.secondary_deg = -17;
  const Projection p = Projection::from(pose, Detector{300, 300, 192, 192}, dvec3(0));
  const auto m = p.matrix();
  DeviceScene scene;
  DeviceTube t;
  t.points = {{-20, 5, -30}, {-5, 0, -10}, {0, 3, 10}, {2, 10, 22}, {30, 10, 40}};
  t.outer_mm = 1.67;
  t.inner_mm = 1.07;
  t.material = "pebax";
  scene.tubes = {t};
  const detail::DeviceSegments cut = detail::cut(scene);
  double worst = 0;
  int checked = 0;
  for (const detail::DeviceSegment& s : cut.segments)
    for (int plane = 0; plane < 2; ++plane)
      for (double r : {s.r_out, s.r_in})
        for (glm::dvec2 dir : {glm::dvec2(1, 0), glm::dvec2(0, 1), glm::dvec2(0.6, -0.8)}) {
          const auto got = detail::rim_extent(s, plane, r, m, dir);
          ASSERT_TRUE(got.has_value());
          // The rim: the points at distance r from the axis on the plane, sampled.
          const dvec3 c = plane == 0 ? s.p0 : s.p1(), n = plane == 0 ? s.n0 : s.n1;
          const dvec3 b1 = glm::normalize(glm::cross(s.axis, dvec3(0.3, 0.5, 0.8)));
          const dvec3 b2 = glm::cross(s.axis, b1);
          double lo = 1e300, hi = -1e300;
          for (int k = 0; k < 200000; ++k) {
            const double th = 2 * M_PI * k / 200000;
            dvec3 x = c + r * (std::cos(th) * b1 + std::sin(th) * b2);
            x -= glm::dot(x - c, n) / glm::dot(s.axis, n) * s.axis;
            ASSERT_NEAR(glm::dot(x - c, n), 0, 1e-9);
            const glm::dvec2 q = p.project(x);
            lo = std::min(lo, glm::dot(q, dir));
            hi = std::max(hi, glm::dot(q, dir));
          }
          worst = std::max({worst, std::abs(got->first - lo), std::abs(got->second - hi)});
          EXPECT_NEAR(got->first, lo, 1e-6);
          EXPECT_NEAR(got->second, hi, 1e-6);
          EXPECT_GT(got->second - got->first, 0.01);
          ++checked;
        }
  std::printf("  %d rims: extent within %.1e px of the sampled rim's\n", checked, worst);
}

TEST(DeviceRims, TheContactsAreWhereRaysGrazeTheRim) {
  // Along the sampled rim, the points where the ray from the source turns from entering the
  // cylinder to leaving it (x - source, against the surface's normal, changes sign).
  CArmPose pose;
  pose.primary_deg = -31;
  pose.secondary_deg = 12;
  const Projection p = Projection::from(pose, Detector{300, 300, 192, 192}, dvec3(0));
  const auto m = p.matrix();
  DeviceScene scene;
  DeviceTube t;
  t.points = {{-20, 5, -30}, {-5, 0, -10}, {0, 3, 10}, {2, 10, 22}};
  t.outer_mm = 1.67;
  t.material = "pebax";
  scene.tubes = {t};
  double worst = 0;
  for (const detail::DeviceSegment& s : detail::cut(scene).segments)
    for (int plane = 0; plane < 2; ++plane) {
      const glm::dvec2 dir(0.6, 0.8);
      const auto [c1, c2] = detail::rim_contacts(s, plane, s.r_out, m, dir, p.source);
      const dvec3 c = plane == 0 ? s.p0 : s.p1(), n = plane == 0 ? s.n0 : s.n1;
      const dvec3 b1 = glm::normalize(glm::cross(s.axis, dvec3(0.3, 0.5, 0.8)));
      const dvec3 b2 = glm::cross(s.axis, b1);
      std::vector<double> found;
      double before = 0;
      const int steps = 100000;
      for (int k = 0; k <= steps; ++k) {
        const double th = 2 * M_PI * k / steps;
        const dvec3 normal = std::cos(th) * b1 + std::sin(th) * b2;
        dvec3 x = c + s.r_out * normal;
        x -= glm::dot(x - c, n) / glm::dot(s.axis, n) * s.axis;
        const double g = glm::dot(x - p.source, normal);
        if (k > 0 && (g > 0) != (before > 0)) found.push_back(glm::dot(p.project(x), dir));
        before = g;
      }
      ASSERT_EQ(found.size(), 2u);
      const double e = std::min(std::max(std::abs(found[0] - c1), std::abs(found[1] - c2)),
                                std::max(std::abs(found[0] - c2), std::abs(found[1] - c1)));
      worst = std::max(worst, e);
      EXPECT_LT(e, 1e-3);
    }
  std::printf("  contacts within %.1e px of the sampled rim's (1e5 samples)\n", worst);
}

}  // namespace
}  // namespace fluoro
