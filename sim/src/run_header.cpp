#include "fluoro/sim/run_header.h"

#include <stdexcept>

namespace fluoro::sim {

dicom::Run run_header(const SessionState& s, const Projection& p, double window_lo,
                      double window_hi) {
  dicom::Run d;
  d.cols = s.detector.cols;
  d.rows = s.detector.rows;
  d.radiograph = s.display.radiograph;
  d.window_lo = window_lo;
  d.window_hi = window_hi;
  d.pixel_spacing_mm[0] = s.detector.height_mm / s.detector.rows;
  d.pixel_spacing_mm[1] = s.detector.width_mm / s.detector.cols;
  d.sid_mm = s.pose.sid_mm;
  d.sod_mm = s.pose.sod_mm;
  d.table_mm = {s.pose.table_mm.x, s.pose.table_mm.y, s.pose.table_mm.z};
  d.u = {p.u.x, p.u.y, p.u.z};
  d.v = {p.v.x, p.v.y, p.v.z};
  d.collimation[0] = s.effects.collimation.left;
  d.collimation[1] = s.effects.collimation.right;
  d.collimation[2] = s.effects.collimation.top;
  d.collimation[3] = s.effects.collimation.bottom;
  d.kvp = s.tube.kvp;
  d.ma = s.tube.ma;
  d.pulse_ms = s.tube.pulse_ms;
  d.al_mm = s.tube.al_mm;
  d.cu_mm = s.tube.cu_mm;
  d.grid = s.effects.grid;
  d.fps = s.fps;
  return d;
}

std::optional<dicom::Identity> run_identity(const PatientTags& tags, bool allowed,
                                            std::string* refused) {
  if (!allowed || tags.empty()) return std::nullopt;
  try {
    return dicom::patient_identity(tags.name, tags.id, tags.birth_date, tags.sex);
  } catch (const std::invalid_argument& e) {
    if (refused) *refused = e.what();
    return std::nullopt;
  }
}

}  // namespace fluoro::sim
