#include "fluoro/renderer/volume.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace fluoro {

glm::dmat3 VolumeGrid::index_to_lps_linear() const {
  glm::dmat3 m = direction;
  m[0] *= spacing.x;
  m[1] *= spacing.y;
  m[2] *= spacing.z;
  return m;
}

glm::dvec3 VolumeGrid::index_to_lps(glm::dvec3 index) const {
  return origin + index_to_lps_linear() * index;
}

glm::dvec3 VolumeGrid::lps_to_index(glm::dvec3 lps) const {
  return glm::inverse(index_to_lps_linear()) * (lps - origin);
}

glm::dvec3 VolumeGrid::box_centre_lps() const { return index_to_lps(0.5 * glm::dvec3(dims - 1)); }

void VolumeGrid::validate() const {
  for (int a = 0; a < 3; ++a) {
    if (dims[a] < 1) throw std::invalid_argument("volume dims must be >= 1 on every axis");
    if (!std::isfinite(spacing[a]) || spacing[a] <= 0.0)
      throw std::invalid_argument("volume spacing must be finite and > 0 on every axis");
    if (!std::isfinite(origin[a])) throw std::invalid_argument("volume origin must be finite");
  }
  const double det = glm::determinant(direction);
  if (!std::isfinite(det) || std::abs(std::abs(det) - 1.0) > 1e-3)
    throw std::invalid_argument("volume direction cosines must form an orthonormal basis");
}

std::array<std::int16_t, 2> Volume::hu_range() const {
  if (hu.empty()) return {0, 0};
  const auto [lo, hi] = std::minmax_element(hu.begin(), hu.end());
  return {*lo, *hi};
}

}  // namespace fluoro
