// The empty-space brick grids (renderer/src/brick_grid.h) without a GL context: a brick is
// marked exactly where a trilinear sample can see a non-air voxel, the dilation reaches the 26
// neighbours and no further, the vessels' box is the labels' bounding box plus one voxel, and a
// site's texels extend its distances one voxel past the reached ones.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "brick_grid.h"

namespace fluoro::detail {
namespace {

Volume air(glm::ivec3 dims) {
  Volume v;
  v.grid.dims = dims;
  v.hu.assign(v.grid.voxel_count(), -1000);
  return v;
}

std::vector<std::uint8_t> occupancy(const Volume& v) {
  const glm::ivec3 nb = brick_dims(v.grid.dims);
  std::vector<std::uint8_t> raw(std::size_t(nb.x) * nb.y * nb.z, 0);
  mark_occupied(v, nb, raw, 0, v.grid.dims.z);
  return raw;
}

int marked(const std::vector<std::uint8_t>& g) {
  int n = 0;
  for (auto b : g) n += b == 255;
  return n;
}

TEST(BrickGrid, BricksCoverThePartialLastBrick) {
  EXPECT_EQ(brick_dims({8, 9, 17}), glm::ivec3(1, 2, 3));
  EXPECT_EQ(brick_dims({1, 1, 1}), glm::ivec3(1, 1, 1));
}

TEST(BrickGrid, AirMarksNothingAtOrBelowMinus1000Hu) {
  Volume v = air({20, 20, 20});
  v.hu[0] = -1024;  // padding: air for every model too
  EXPECT_EQ(marked(occupancy(v)), 0);
  EXPECT_EQ(marked(dilate(occupancy(v), brick_dims(v.grid.dims))), 0);
}

TEST(BrickGrid, AVoxelMarksTheBricksItsTrilinearReachTouches) {
  const glm::ivec3 n(24, 24, 24), nb = brick_dims(n);
  {
    Volume v = air(n);
    v.hu[flat_index(n, 12, 12, 12)] = -999;  // inside brick 1, one voxel from no face
    const auto g = occupancy(v);
    EXPECT_EQ(marked(g), 1);
    EXPECT_EQ(g[flat_index(nb, 1, 1, 1)], 255);
  }
  {
    Volume v = air(n);
    v.hu[flat_index(n, 8, 15, 12)] = 0;  // on brick 1's low i face and high j face
    const auto g = occupancy(v);
    EXPECT_EQ(marked(g), 4);
    for (int bi : {0, 1})
      for (int bj : {1, 2}) EXPECT_EQ(g[flat_index(nb, bi, bj, 1)], 255) << bi << " " << bj;
  }
  {
    Volume v = air(n);
    v.hu[flat_index(n, 0, 0, 23)] = 0;  // a corner of the grid: nothing outside to mark
    const auto g = occupancy(v);
    EXPECT_EQ(marked(g), 1);
    EXPECT_EQ(g[flat_index(nb, 0, 0, 2)], 255);
  }
}

TEST(BrickGrid, StagedMarkingEqualsMarkingAtOnce) {
  Volume v = air({17, 19, 33});
  for (std::size_t k = 0; k < v.hu.size(); k += 97) v.hu[k] = 40;
  const glm::ivec3 nb = brick_dims(v.grid.dims);
  std::vector<std::uint8_t> staged(std::size_t(nb.x) * nb.y * nb.z, 0);
  for (int z = 0; z < v.grid.dims.z; z += 5)
    mark_occupied(v, nb, staged, z, std::min(z + 5, v.grid.dims.z));
  EXPECT_EQ(staged, occupancy(v));
}

TEST(BrickGrid, DilationReachesTheNeighboursOnly) {
  const glm::ivec3 nb(5, 5, 5);
  std::vector<std::uint8_t> raw(125, 0);
  raw[flat_index(nb, 2, 2, 2)] = 255;
  auto out = dilate(raw, nb);
  EXPECT_EQ(marked(out), 27);
  EXPECT_EQ(out[flat_index(nb, 1, 3, 1)], 255);
  EXPECT_EQ(out[flat_index(nb, 0, 2, 2)], 0);
  raw.assign(125, 0);
  raw[flat_index(nb, 0, 0, 4)] = 255;  // a corner: 8 of its 27 inside
  out = dilate(raw, nb);
  EXPECT_EQ(marked(out), 8);
}

TEST(BrickGrid, TheVesselBoxIsTheLabelsBoundsPlusOneVoxel) {
  const glm::ivec3 n(10, 12, 14);
  std::vector<std::uint8_t> label(std::size_t(n.x) * n.y * n.z, 0);
  EXPECT_TRUE(vessel_box(label, n).mask.empty()) << "no vessel voxel";
  label[flat_index(n, 3, 0, 5)] = 2;
  label[flat_index(n, 6, 4, 13)] = 1;
  const VesselBox box = vessel_box(label, n);
  EXPECT_EQ(box.lo, glm::ivec3(2, 0, 4));
  EXPECT_EQ(box.dims, glm::ivec3(6, 6, 10));  // clipped to the grid at j = 0 and k = 13
  ASSERT_EQ(box.mask.size(), std::size_t(6 * 6 * 10));
  int vessel = 0;
  for (auto m : box.mask) vessel += m == 255;
  EXPECT_EQ(vessel, 2);
  EXPECT_EQ(box.mask[flat_index(box.dims, 1, 0, 1)], 255);
  EXPECT_EQ(box.mask[flat_index(box.dims, 4, 4, 9)], 255);
  // The iodine march's grid over that box marks the reach of its vessel voxels.
  const auto raw = mark_nonzero(box.mask, box.dims);
  EXPECT_EQ(raw.size(), std::size_t(1 * 1 * 2));
  EXPECT_EQ(marked(raw), 2);
}

TEST(BrickGrid, SiteTexelsExtendReachedDistancesOneVoxel) {
  const glm::ivec3 n(6, 5, 4);
  const float inf = std::numeric_limits<float>::infinity();
  std::vector<std::uint8_t> label(std::size_t(n.x) * n.y * n.z, 0);
  std::vector<float> dist(label.size(), inf);
  label[flat_index(n, 2, 2, 1)] = 1;
  label[flat_index(n, 3, 2, 1)] = 1;
  dist[flat_index(n, 2, 2, 1)] = 5.0f;
  dist[flat_index(n, 3, 2, 1)] = 7e4f;  // beyond half float: held as "never"
  const VesselBox box = vessel_box(label, n);
  ASSERT_EQ(box.lo, glm::ivec3(1, 1, 0));
  ASSERT_EQ(box.dims, glm::ivec3(4, 3, 3));
  const auto t = site_texels(dist, n, box);
  ASSERT_EQ(t.size(), std::size_t(4 * 3 * 3 * 2));
  auto mask = [&](int i, int j, int k) { return t[2 * flat_index(box.dims, i, j, k)]; };
  auto d = [&](int i, int j, int k) { return t[2 * flat_index(box.dims, i, j, k) + 1]; };
  EXPECT_EQ(mask(1, 1, 1), 1.0f);
  EXPECT_EQ(mask(0, 1, 1), 0.0f);
  EXPECT_EQ(d(1, 1, 1), 5.0f);
  EXPECT_EQ(d(2, 1, 1), kNeverMm);
  EXPECT_EQ(d(0, 0, 0), 5.0f) << "an unreached neighbour takes the nearest reached distance";
  EXPECT_EQ(d(3, 2, 2), kNeverMm) << "two voxels from the reached one";
}

}  // namespace
}  // namespace fluoro::detail
