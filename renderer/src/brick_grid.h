// Private: the empty-space brick grids that let a ray skip air (the volume's grid) or skip
// everything but the vessels (the iodine march's grid), and the bolus sites' distance boxes.
// Plain C++ with no GL, so the grids are unit-tested on their own
// (tests/renderer/test_brick_grid.cpp); renderer/src/gl/ uploads what these build.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include <glm/glm.hpp>

#include "fluoro/renderer/volume.h"

namespace fluoro::detail {

inline constexpr int kBrick = 8;  // voxels per brick edge in the empty-space grids

inline glm::ivec3 brick_dims(glm::ivec3 voxels) { return (voxels + kBrick - 1) / kBrick; }

inline std::size_t flat_index(glm::ivec3 dims, int i, int j, int k) {
  return (std::size_t(k) * dims.y + j) * dims.x + i;
}

// f(a, b, c) for (i, j, k) and each of its 26 neighbours that lie inside [0, dims).
template <class F>
void for_each_neighbour(glm::ivec3 dims, int i, int j, int k, F&& f) {
  for (int dk = -1; dk <= 1; ++dk)
    for (int dj = -1; dj <= 1; ++dj)
      for (int di = -1; di <= 1; ++di) {
        const int a = i + di, b = j + dj, c = k + dk;
        if (a >= 0 && b >= 0 && c >= 0 && a < dims.x && b < dims.y && c < dims.z) f(a, b, c);
      }
}

// Sets to 255 the bricks of `raw` (nb bricks per axis) that voxel (i, j, k) reaches through
// trilinear interpolation: those whose voxel range, widened by one voxel, contains it.
void mark_reach(std::vector<std::uint8_t>& raw, glm::ivec3 nb, int i, int j, int k);

// The volume's grid is built in two passes so that a staged upload spreads the voxel pass over
// its steps: mark_occupied() for slices [k0, k1) (voxels above -1000 HU: at or below it mu is 0
// under every model), then dilate() once all are marked.
void mark_occupied(const Volume& v, glm::ivec3 nb, std::vector<std::uint8_t>& raw, int k0, int k1);

// The grid over a box of `dims` voxels, marking the reach of its non-zero voxels (undilated).
std::vector<std::uint8_t> mark_nonzero(const std::vector<std::uint8_t>& mask, glm::ivec3 dims);

// 255 where a brick or any of its 26 neighbours is marked: a ray's group of samples may stray
// up to one brick from the brick its midpoint is tested in.
std::vector<std::uint8_t> dilate(const std::vector<std::uint8_t>& raw, glm::ivec3 nb);

// The voxels with a label > 0, cropped to their bounding box plus one voxel of margin (so the
// distance fields can be extended past the vessel wall); 255 in a vessel. Empty `mask` (and
// dims 0) when no voxel is labelled.
struct VesselBox {
  glm::ivec3 lo{0}, dims{0};
  std::vector<std::uint8_t> mask;
};
VesselBox vessel_box(const std::vector<std::uint8_t>& label, glm::ivec3 n);

// A distance no bolus arrives over: half float's largest finite, so the texture holds it.
inline constexpr float kNeverMm = 65000.0f;

// A bolus site's texels over the vessels' box: per voxel, the vessel mask (1 or 0: its partial
// volume at the wall comes from filtering) and the distance (mm) from the site. A voxel the
// field does not reach takes the nearest of its reached neighbours' distances, so filtering at
// the wall blends distances of the same vessel rather than a sentinel; kNeverMm where none is.
// `distance_mm` covers the whole grid of `n` voxels.
std::vector<float> site_texels(const std::vector<float>& distance_mm, glm::ivec3 n,
                               const VesselBox& box);

}  // namespace fluoro::detail
