// Private: a device scene cut into the segments the GPU pass draws (and chord_mm walks): each a
// cylinder piece between the bisector planes of its joints, with the material slot it adds to.
#pragma once

#include <string>
#include <vector>

#include <glm/glm.hpp>

#include "fluoro/renderer/devices.h"

namespace fluoro::detail {

struct DeviceSegment {
  glm::dvec3 p0;      // start point, LPS mm
  glm::dvec3 axis;    // unit, p0 -> p1
  double length = 0;  // mm
  glm::dvec3 n0, n1;  // the start and end planes: inside where (x - p0).n0 >= 0, (x - p1).n1 <= 0
  double r_out = 0, r_in = 0;  // mm
  double overhang = 0;         // mm the planes reach past p0 or p1 on a bend's outside
  int slot = 0;                // DeviceSlots index
  glm::dvec3 p1() const { return p0 + length * axis; }
};

// The distinct (material, density) pairs of a scene, in first-seen order.
struct DeviceSlot {
  std::string material;
  double density_g_cm3 = 0;
};

struct DeviceSegments {
  std::vector<DeviceSlot> slots;
  std::vector<DeviceSegment> segments;
};
// Validates (devices.h, validate) and cuts. Throws InvalidSetting("devices", ...).
DeviceSegments cut(const DeviceScene& scene);

// The parameter interval [t0, t1] within [0, 1] of the ray o + t D inside the segment's solid
// cylinder of radius r and between its planes; false when empty.
bool ray_interval(const DeviceSegment& s, double r, glm::dvec3 o, glm::dvec3 D, double& t0,
                  double& t1);

}  // namespace fluoro::detail
