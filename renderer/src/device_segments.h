// Private: a device scene cut into the segments the GPU pass draws (and chord_mm walks): each a
// cylinder piece between the bisector planes of its joints, with the material slot it adds to.
#pragma once

#include <array>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <glm/glm.hpp>

#include "fluoro/renderer/devices.h"

namespace fluoro::detail {

struct DeviceSegment {
  glm::dvec3 p0;      // start point, LPS mm
  glm::dvec3 axis;    // unit, p0 -> p1
  double length = 0;  // mm
  glm::dvec3 n0, n1;  // the start and end planes: inside where (x - p0).n0 >= 0, (x - p1).n1 <= 0
  double r_out = 0, r_in = 0;       // mm
  double tan0 = 0, tan1 = 0;        // tan(turn / 2) at the start and end joints; 0 at a flat cap
  bool cap0 = false, cap1 = false;  // the tube's own ends
  int slot = 0;                     // DeviceSlots index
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

// Where a plane's rim (the ellipse where plane 0 or 1 of the segment cuts its cylinder of
// radius r) lies in the detector along `dir`: min and max over the rim of dir . (x/w, y/w),
// [x y w] = m [X 1] (Projection::matrix, pixel coordinates). The segment's image is the convex
// hull of its two rims' images, and a line of the detector crosses a rim's image only between
// these. nullopt when part of the rim is at or behind the source (w <= 0): no bounded image.
std::optional<std::pair<double, double>> rim_extent(const DeviceSegment& s, int plane, double r,
                                                    const std::array<double, 12>& m,
                                                    glm::dvec2 dir);

// Where that rim touches the cylinder's edges in the image (the two generators along which rays
// from `source` graze the cylinder): dir . (x/w, y/w) of the two points, as for rim_extent. A
// line of the detector through one of them meets the rim exactly where the cylinder's edge
// does: the footprint integral has a kink there.
std::pair<double, double> rim_contacts(const DeviceSegment& s, int plane, double r,
                                       const std::array<double, 12>& m, glm::dvec2 dir,
                                       glm::dvec3 source);

}  // namespace fluoro::detail
