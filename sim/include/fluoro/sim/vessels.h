// The vessels of a label map as straight lines (GET /v1/volumes/{id}/vessels; the trainer demo
// follows them). GL-free.
#pragma once

#include <array>
#include <cstddef>
#include <vector>

#include <glm/glm.hpp>

#include "fluoro/renderer/contrast.h"

namespace fluoro::sim {

// A vessel label's straight-line summary (GET /v1/volumes/{id}/vessels): the principal axis of
// its voxel centres (PCA, LPS mm), its ends at the extreme projections of those centres onto the
// axis, and the radius of the cylinder of that length holding the label's volume. A curved or
// branching label is summarised by one line all the same: it suits straight vessels (the
// phantom's) and gives a rough direction for others.
struct VesselAxis {
  int label = 0;
  std::size_t voxels = 0;
  double radius_mm = 0;  // sqrt(voxels * voxel volume / (pi * length))
  // ends[0] -> ends[1] runs along the axis's largest LPS component (+x, +y or +z); a label of
  // one voxel has both ends at its centre.
  std::array<glm::dvec3, 2> ends{};
};
// Every non-zero label of the map, in label order. Two passes over the map (moments, then the
// extreme projections); a map whose size does not match its grid gives an empty list.
std::vector<VesselAxis> vessel_axes(const VesselMap& map);

}  // namespace fluoro::sim
