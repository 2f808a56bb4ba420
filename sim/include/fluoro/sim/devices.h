// A session's interventional devices as the renderer draws them (docs/DEVICES.md): the
// protocol's guidewires, catheters and coils made into DeviceScene tubes, the contrast filling a
// catheter's lumen, and each device's tip in a frame's pixels. GL-free; the state (state.h)
// holds the scene, the render plan adds the lumens.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <glm/glm.hpp>

#include "fluoro/protocol/messages.h"
#include "fluoro/renderer/devices.h"
#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/motion.h"

namespace fluoro::sim {

// Contrast pushed into a catheter's lumen by an injection through it (protocol
// Injection::device): it fills from the first point at rate / lumen area and stays (no flush).
struct LumenFill {
  std::string id;       // the catheter
  double start_s = 0;   // session seconds when this injection began
  double start_mm = 0;  // arc length already filled then (an earlier injection's)
  double mm_per_s = 0;  // rate_ml_s * 1000 / lumen area
  double mg_ml = 0;     // iodine
  double filled_mm(double t_s) const { return start_mm + std::max(0.0, t_s - start_s) * mm_per_s; }
  bool operator==(const LumenFill&) const = default;
};

std::vector<glm::dvec3> lps_points(const std::vector<protocol::DevicePoint>& p);
double lumen_area_mm2(const protocol::Device& catheter);

// The bend rule (renderer/devices.h, bend_fault) on a device's centreline, for a tube of radius
// r_mm (protocol::Device::bend_radius_mm): InvalidSetting naming `field` + "[k]", the point
// where it breaks (a zero-length segment, a turn over 90 degrees, a bend sharper than the tube).
void check_bends(const std::vector<protocol::DevicePoint>& points, double r_mm,
                 const std::string& field);

// The tubes of a device set (guidewire: core and tip; catheter: wall, marker bands, and the
// lumen's contrast up to each fill's length at t_s; coil: its helix), validated by the
// renderer's rules, each centreline first by the bend rule (check_bends, field
// "devices[k].points"). Null for no devices. Throws InvalidSetting naming the device
// ("devices[2]") or "devices" for the whole set (too many segments or materials).
std::shared_ptr<const DeviceScene> device_scene(const std::vector<protocol::Device>& devices,
                                                const std::vector<LumenFill>& lumens = {},
                                                double t_s = 0);

// Each device's tip (its last point) in the frame's pixels, where the frame's motion carries it.
std::vector<protocol::TipPixel> tip_pixels(const std::vector<protocol::Device>& devices,
                                           const Projection& p, const Motion& motion = {});

// The detector pixels within margin_px of a device's silhouette (1: covered): where the
// roadmap must not gather opacity, since a device that moved since the mask is not contrast.
std::vector<std::uint8_t> device_cover(const DeviceScene& scene, const Projection& p,
                                       double margin_px);

}  // namespace fluoro::sim
