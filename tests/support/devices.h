// Devices built in code for the tests (protocol::Device, as a client sends them): a guidewire,
// a catheter and a coil of typical sizes, along lines or up the phantom's descending aorta.
#pragma once

#include <utility>
#include <vector>

#include "fluoro/protocol/messages.h"

namespace fluoro::test {

// n points along +x from (x0, 0, 0), step_mm apart.
inline std::vector<protocol::DevicePoint> line(int n, double step_mm = 1.0, double x0 = 0) {
  std::vector<protocol::DevicePoint> p;
  for (int k = 0; k < n; ++k) p.push_back({x0 + k * step_mm, 0, 0});
  return p;
}

// Points along the phantom's descending aorta (x 20, y 45, z from z0 up to z1; 12 mm radius),
// proximal (low z) to distal, 0.5 mm apart, offset dy in y.
inline std::vector<protocol::DevicePoint> up_the_aorta(double z0, double z1, double dy = 0) {
  std::vector<protocol::DevicePoint> p;
  for (double z = z0; z <= z1 + 1e-9; z += 0.5) p.push_back({20, 45 + dy, z});
  return p;
}

// A 0.035" nitinol wire with a Pt-W tip of tip_mm (0: none), id "wire1".
inline protocol::Device wire(std::vector<protocol::DevicePoint> p, double tip_mm = 30) {
  protocol::Device d;
  d.id = "wire1";
  d.kind = protocol::DeviceKind::guidewire;
  d.points = std::move(p);
  d.diameter_mm = 0.89;
  d.material = "nitinol";
  if (tip_mm > 0) d.tip = protocol::DeviceTip{tip_mm, "pt_w"};
  return d;
}

// A 5 F catheter (1.67 mm, 1.07 mm lumen) with Pt-Ir marker bands, id "cath1".
inline protocol::Device catheter(std::vector<protocol::DevicePoint> p,
                                 std::vector<protocol::DeviceMarker> markers = {
                                     {1.5, 1.0, "pt_ir"}}) {
  protocol::Device d;
  d.id = "cath1";
  d.kind = protocol::DeviceKind::catheter;
  d.points = std::move(p);
  d.outer_mm = 1.67;
  d.inner_mm = 1.07;
  d.material = "pebax_baso4_30";
  d.markers = std::move(markers);
  return d;
}

// A platinum coil: a 0.25 mm wire in 4 mm loops at a 0.35 mm pitch, id "coil1".
inline protocol::Device coil(std::vector<protocol::DevicePoint> p) {
  protocol::Device d;
  d.id = "coil1";
  d.kind = protocol::DeviceKind::coil;
  d.points = std::move(p);
  d.wire_mm = 0.25;
  d.loop_mm = 4;
  d.pitch_mm = 0.35;
  d.material = "platinum";
  return d;
}

}  // namespace fluoro::test
