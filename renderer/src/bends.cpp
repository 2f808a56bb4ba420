// The bend rule (devices.h, bend_fault): on its own, GL- and xraylib-free, so that what checks
// a device's centreline (the simulation, the trainer demo) links nothing else of the renderer.
#include <cmath>

#include "fluoro/renderer/devices.h"

namespace fluoro {

double tan_half_turn(glm::dvec3 a, glm::dvec3 b) {
  const double ll = glm::length(a) * glm::length(b);
  return glm::length(glm::cross(a, b)) / (ll + glm::dot(a, b));
}

std::optional<BendFault> bend_fault(const std::vector<glm::dvec3>& p, double r) {
  using Kind = BendFault::Kind;
  const std::size_t n = p.size();
  if (n < 2) return std::nullopt;
  std::vector<double> len(n - 1), tan_half(n, 0.0);
  for (std::size_t k = 0; k + 1 < n; ++k) {
    len[k] = glm::distance(p[k], p[k + 1]);
    if (!(len[k] >= kMinSegmentMm)) return BendFault{Kind::short_segment, k + 1, len[k]};
  }
  for (std::size_t k = 1; k + 1 < n; ++k) {
    const glm::dvec3 a = p[k] - p[k - 1], b = p[k + 1] - p[k];
    const double dot = glm::dot(a, b), cross = glm::length(glm::cross(a, b));
    if (dot < -1e-9 * len[k - 1] * len[k]) {
      BendFault f{Kind::sharp_turn, k};
      f.turn_deg = std::atan2(cross, dot) * 180 / 3.14159265358979323846;
      return f;
    }
    tan_half[k] = cross / (len[k - 1] * len[k] + dot);
  }
  for (std::size_t k = 0; k + 1 < n; ++k) {
    const double need = r * (tan_half[k] + tan_half[k + 1]);
    if (need > len[k] * (1 + 1e-9)) {
      BendFault f{Kind::tight_bend, k + 1, len[k]};
      f.need_mm = need;
      return f;
    }
  }
  return std::nullopt;
}

}  // namespace fluoro
