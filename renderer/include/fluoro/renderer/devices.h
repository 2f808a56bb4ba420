// Interventional devices (guidewires, catheters, marker bands, coils) as the renderer sees them:
// tubes of one material each along a polyline, added to the anatomy's line integral by a pass
// of their own (docs/DEVICES.md). Beer-Lambert is additive along a ray, so a device never
// changes the CT march: the frame's p gains sum_m mu_m(E) L_m, L_m the chord length of the
// ray through the tubes of material m.
//
// A tube is the union of its segments, each a cylinder cut by the bisector planes of its joints
// (flat caps at the two ends), so segments meet without overlap or gap on either side of a bend;
// a wall (inner diameter > 0) is the outer tube less the inner one, cut by the same planes.
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <glm/glm.hpp>

#include "fluoro/renderer/motion.h"

namespace fluoro {

// A radiopaque material: a mixture by mass of parts, each an xraylib compound formula
// ("Pt", "NiTi", "BaSO4") or a name from xraylib's NIST compound database
// ("Polyethylene"), at a stated density. mu follows the beam (xraylib's total cross section).
struct DeviceMaterial {
  std::string name;  // "nitinol", "pt_w", ... (device_materials() lists them)
  std::string what;  // a line for docs and errors
  double density_g_cm3 = 0;
  std::vector<std::pair<std::string, double>> parts;  // mass fractions, summing to 1
};
// The catalogue, and a lookup that throws InvalidSetting("devices", ...) naming the known ones.
const std::vector<DeviceMaterial>& device_materials();
const DeviceMaterial& device_material(std::string_view name);
// Iodinated contrast in a catheter's lumen: element 53 at `mg_ml` (DeviceTube::density_g_cm3
// = mg_ml / 1000, material "iodine").
inline constexpr const char* kLumenIodine = "iodine";
// mu/rho in cm^2/g at `kev` (sum over the parts by mass fraction).
double mass_attenuation(const DeviceMaterial& m, double kev);

// One material along a polyline: a solid rod (inner_mm 0) or a tube wall.
struct DeviceTube {
  std::vector<glm::dvec3> points;  // LPS mm; >= 2, no segment shorter than kMinSegmentMm
  double outer_mm = 0;             // diameters
  double inner_mm = 0;             // < outer_mm; 0: solid
  std::string material;            // device_materials() name, or kLumenIodine
  double density_g_cm3 = 0;        // 0: the material's own (iodine needs one)
  bool operator==(const DeviceTube&) const = default;
};
inline constexpr double kMinSegmentMm = 1e-3;
inline constexpr int kMaxDeviceMaterials = 8;  // distinct (material, density) per frame
inline constexpr std::size_t kMaxDeviceSegments = 1u << 17;

// What a frame renders. Immutable once made: RenderSettings holds it by shared pointer and
// compares the pointer, so a session makes a new scene when its devices change.
struct DeviceScene {
  std::vector<DeviceTube> tubes;
};
// Throws InvalidSetting("devices", ...) naming the tube and point: non-finite points, too few,
// a bend_fault, diameters out of order, an unknown material, too many materials or segments.
void validate(const DeviceScene& scene);

// The bend rule, the one place it is written (validate() here and the simulation's device model,
// sim/devices.h, both call it): a tube of radius r along a polyline keeps a wall of its own when
// no segment is shorter than kMinSegmentMm, no joint turns by more than 90 degrees, and the
// bisector planes of each segment's two joints do not cross inside it: r (tan(a0/2) +
// tan(a1/2)) <= its length. The first rule broken (all lengths first, then the turns, then the
// bends, each from the first point on), or nothing. GL-free and allocation-light (bends.cpp).
struct BendFault {
  enum class Kind { short_segment, sharp_turn, tight_bend };
  Kind kind = Kind::short_segment;
  std::size_t point = 0;  // short_segment, tight_bend: the segment's end; sharp_turn: the joint
  double length_mm = 0;   // short_segment, tight_bend: the segment's length
  double turn_deg = 0;    // sharp_turn: the turn
  double need_mm = 0;     // tight_bend: r (tan(a0/2) + tan(a1/2))
};
std::optional<BendFault> bend_fault(const std::vector<glm::dvec3>& points, double r_mm);
// tan(a/2) of the turn a between directions a and b (any lengths; 0 for a straight joint).
double tan_half_turn(glm::dvec3 a, glm::dvec3 b);

// ---- Geometry helpers (GL-free; the session's device model builds tubes with them) ---------

// The scene with every point where the motion carries it (Motion::moved): devices ride on the
// anatomy they lie in.
DeviceScene moved_by(const DeviceScene& scene, const Motion& m);

double polyline_length(const std::vector<glm::dvec3>& points);
// The part of a polyline between arc lengths s0 < s1 (mm from its first point), clamped to it.
std::vector<glm::dvec3> polyline_between(const std::vector<glm::dvec3>& points, double s0,
                                         double s1);
// A path through `corners` with its corners rounded (Chaikin's corner cutting, six rounds),
// resampled every `step_mm` of arc length: a centreline a device can follow.
std::vector<glm::dvec3> smooth_polyline(const std::vector<glm::dvec3>& corners, double step_mm);
// A helix of `loop_mm` diameter and `pitch_mm` per turn around a centreline (parallel-transport
// frame), `per_turn` points a turn, starting at `phase_rad`; right-handed unless `left_handed`
// (a braid winds wires of both hands).
std::vector<glm::dvec3> helix_around(const std::vector<glm::dvec3>& centreline, double loop_mm,
                                     double pitch_mm, int per_turn = 24, double phase_rad = 0,
                                     bool left_handed = false);

// ---- Exact CPU reference ---------------------------------------------------------------------

// Length (mm) of the segment a -> b inside the tube's material (the wall for a tube), in double
// precision: the reference the GPU pass is tested against.
double chord_mm(const DeviceTube& tube, glm::dvec3 a, glm::dvec3 b);

}  // namespace fluoro
