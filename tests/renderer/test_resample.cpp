// RenderSettings::rays_per_voxel without a GL context (renderer/src/resample.h): the ray grid
// follows the voxel size at the isocentre, capped by the detector, and the bilinear upsample
// keeps constants and linear ramps exact (to 1e-12) and takes edge pixels from the edge rays.
#include <gtest/gtest.h>

#include <algorithm>

#include "fluoro/renderer/geometry.h"
#include "resample.h"

namespace fluoro::detail {
namespace {

Projection ap(int pixels, double width_mm, glm::dvec3 iso) {
  CArmPose pose;
  pose.sid_mm = 1000;
  pose.sod_mm = 500;  // magnification 2
  return Projection::from(pose, Detector{width_mm, width_mm, pixels, pixels}, iso);
}

TEST(Resample, RayGridFollowsTheVoxelAtTheIsocentre) {
  VolumeGrid g;
  g.dims = {100, 100, 100};
  g.spacing = {1.0, 0.5, 2.0};  // the smallest edge, 0.5 mm, sets the rays
  g.origin = glm::dvec3(-49.5 * g.spacing);
  // 400 mm at the detector is 200 mm at the isocentre: 400 rays of 0.5 mm, 800 at 2 per voxel.
  EXPECT_EQ(ray_grid(g, ap(1024, 400, g.box_centre_lps()), 1.0), glm::ivec2(400, 400));
  EXPECT_EQ(ray_grid(g, ap(1024, 400, g.box_centre_lps()), 2.0), glm::ivec2(800, 800));
  EXPECT_EQ(ray_grid(g, ap(256, 400, g.box_centre_lps()), 1.0), glm::ivec2(256, 256))
      << "never more rays than pixels";
  EXPECT_EQ(ray_grid(g, ap(64, 400, g.box_centre_lps()), 1e-6), glm::ivec2(1, 1))
      << "at least one ray";
}

TEST(Resample, UpsampleKeepsConstantsAndRampsExact) {
  Image c(4, 3);
  for (int j = 0; j < c.rows; ++j)
    for (int i = 0; i < c.cols; ++i) c.at(i, j) = 2.0 + 0.5 * i - 0.25 * j;
  const Image f = upsample(c, 8, 6);
  ASSERT_EQ(f.cols, 8);
  ASSERT_EQ(f.rows, 6);
  // Fine pixel (i, j) sits at coarse coordinate (i + 0.5) / 2 - 0.5, clamped to the edge rays.
  for (int j = 0; j < f.rows; ++j)
    for (int i = 0; i < f.cols; ++i) {
      const double x = std::clamp((i + 0.5) / 2 - 0.5, 0.0, 3.0);
      const double y = std::clamp((j + 0.5) / 2 - 0.5, 0.0, 2.0);
      EXPECT_NEAR(f.at(i, j), 2.0 + 0.5 * x - 0.25 * y, 1e-12) << i << " " << j;
    }
  EXPECT_NEAR(f.at(0, 0), c.at(0, 0), 1e-12);
  EXPECT_NEAR(f.at(7, 5), c.at(3, 2), 1e-12);
}

TEST(Resample, UpsampleFromOneRay) {
  const Image f = upsample(Image(1, 1, 3.5), 5, 4);
  for (double v : f.px) EXPECT_EQ(v, 3.5);
  const Image row = upsample(Image(1, 3, 1.0), 2, 6);  // one column: no neighbour along x
  for (double v : row.px) EXPECT_EQ(v, 1.0);
}

}  // namespace
}  // namespace fluoro::detail
