// Contrast agent in the vessels (docs/PHYSICS.md, "Contrast bolus"; groundwork for the
// contrast-and-realism issue): an injection at a catheter tip starts a bolus that travels
// through a vessel label map. Arrival time = geodesic distance inside the vessels / flow
// speed; the concentration at a voxel follows a gamma variate from its arrival on. The
// distance field is computed once per injection site, off the frame path.
#pragma once

#include <cstdint>
#include <string_view>
#include <vector>

#include <glm/glm.hpp>

#include "fluoro/renderer/volume.h"

namespace fluoro {

// One byte per voxel on a CT's grid: the vessel label, 0 outside every vessel.
struct VesselMap {
  VolumeGrid grid;
  std::vector<std::uint8_t> label;
};

// Vessels grown from a seed inside a HU window, for a contrast-enhanced CT whose lumen is
// brighter than the tissue around it: the 6-connected voxels within [hu_lo, hu_hi] reachable
// from the seed, label 1. Throws InvalidSetting naming the field: "seed_mm" outside the
// volume or outside the window, "hu_max" not above "hu_min", or "hu_min" when the region grows
// past max_voxels (a leak into the surrounding tissue: narrow the window).
VesselMap grow_vessels(const Volume& v, glm::dvec3 seed_lps, double hu_lo, double hu_hi,
                       std::size_t max_voxels = 4'000'000);

// Resting mean blood flow of an adult's vessel (ml/s), by the names the built-in phantom gives
// its labels (aorta_ascending, aorta_arch, aorta_descending, brachiocephalic, carotid_left,
// subclavian_left, renal_left/right, iliac_left/right; docs/PHYSICS.md gives each source); 0
// for a name the table does not know.
double resting_blood_flow_ml_s(std::string_view vessel);
// The flow an injection mixes into where neither the vessel table nor the injection says: a
// medium artery (between a renal artery and the descending aorta).
inline constexpr double kUnknownVesselFlowMlS = 20.0;

struct BolusModel {
  double flow_speed_mm_s = 150.0;                  // how fast the bolus front travels
  double blood_flow_ml_s = kUnknownVesselFlowMlS;  // flow the contrast mixes into at the tip
  double alpha = 3.0;                              // gamma-variate shape (wash-in steepness)
};

struct ContrastInjection {
  glm::dvec3 tip_lps{0.0};           // catheter tip, LPS mm: must lie in a vessel
  double rate_ml_s = 4.0;            // (0, 50]
  double duration_s = 2.0;           // (0, 60]
  double concentration_mg_ml = 300;  // iodine in the syringe, (0, 400]
  double start_s = 0.0;              // session time of the injection
};

// The syringe's iodine fully mixed into the blood at the tip: C·R/(R+Q), mg/ml. The bolus's peak.
inline double diluted_mg_ml(const ContrastInjection& in, double blood_flow_ml_s) {
  return in.concentration_mg_ml * in.rate_ml_s / (in.rate_ml_s + blood_flow_ml_s);
}

class Bolus {
 public:
  // Throws std::invalid_argument naming the field: "tip" outside every vessel (or outside the
  // grid), a non-positive or absurd rate, duration or concentration, or a bad model, or a map
  // whose size does not match its grid.
  Bolus(const VesselMap& vessels, const ContrastInjection& injection, const BolusModel& model = {});

  // Geodesic distance (mm) from the tip through the vessels; infinity where unreachable.
  const std::vector<float>& distance_mm() const { return distance_; }
  double arrival_s(std::size_t voxel) const;  // session time the front reaches the voxel
  // Iodine concentration (mg/ml of blood) at a voxel and session time: the diluted syringe
  // concentration C·R/(R+Q) times g(tau), tau = t - arrival, with g a gamma variate of peak 1
  // at tau = duration / 2 (wash-in) and a wash-out tail; 0 before arrival.
  double concentration(std::size_t voxel, double t_s) const;
  double curve(double tau_s) const;  // the concentration a voxel sees tau after its arrival
  double washout_s() const;          // tau after which the curve stays below 1e-3 of its peak
  // The curve's parameters, for the GPU (renderer.h, IodineBolus).
  const ContrastInjection& injection() const { return injection_; }
  const BolusModel& model() const { return model_; }
  double peak_mg_ml() const { return peak_; }
  double tau_peak_s() const { return model_.alpha * beta_; }
  // The largest finite geodesic distance (mm): the bolus has passed everywhere by
  // start + max_distance / speed + washout.
  double max_distance_mm() const;

 private:
  ContrastInjection injection_;
  BolusModel model_;
  double beta_ = 0, peak_ = 0;
  std::vector<float> distance_;
};

}  // namespace fluoro
