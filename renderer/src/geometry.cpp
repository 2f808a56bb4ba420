#include "fluoro/renderer/geometry.h"

#include <cmath>
#include <stdexcept>

namespace fluoro {
namespace {

void finite(double x, const char* field) {
  if (!std::isfinite(x))
    throw std::invalid_argument(std::string(field) + " must be a finite number");
}

}  // namespace

void validate(const CArmPose& p) {
  finite(p.primary_deg, "primary-angle");
  finite(p.secondary_deg, "secondary-angle");
  finite(p.sid_mm, "sid");
  finite(p.sod_mm, "sod");
  if (std::abs(p.primary_deg) > 180.0)
    throw std::invalid_argument("primary-angle must be within [-180, 180] degrees");
  if (std::abs(p.secondary_deg) > 90.0)
    throw std::invalid_argument("secondary-angle must be within [-90, 90] degrees");
  if (p.sid_mm <= 0.0 || p.sid_mm > 5000.0)
    throw std::invalid_argument("sid must be in (0, 5000] mm");
  if (p.sod_mm <= 0.0) throw std::invalid_argument("sod must be > 0 mm");
  if (p.sod_mm >= p.sid_mm) throw std::invalid_argument("sod must be smaller than sid");
  for (int a = 0; a < 3; ++a) {
    finite(p.table_mm[a], "table");
    if (p.isocenter) finite((*p.isocenter)[a], "isocenter");
  }
}

void validate(const Detector& d) {
  finite(d.width_mm, "detector-size");
  finite(d.height_mm, "detector-size");
  if (d.width_mm <= 0.0 || d.height_mm <= 0.0 || d.width_mm > 2000.0 || d.height_mm > 2000.0)
    throw std::invalid_argument("detector-size must be in (0, 2000] mm on both axes");
  if (d.cols < 1 || d.rows < 1 || d.cols > 8192 || d.rows > 8192)
    throw std::invalid_argument("detector-pixels must be between 1 and 8192 on both axes");
}

Projection Projection::from(const CArmPose& pose, const Detector& det, glm::dvec3 default_iso) {
  validate(pose);
  validate(det);
  const double a = glm::radians(pose.primary_deg), b = glm::radians(pose.secondary_deg);
  Projection p;
  p.detector = det;
  p.sid_mm = pose.sid_mm;
  p.d =
      std::cos(b) * glm::dvec3(std::sin(a), -std::cos(a), 0.0) + std::sin(b) * glm::dvec3(0, 0, 1);
  p.u = {std::cos(a), std::sin(a), 0.0};
  p.v = glm::cross(p.u, p.d);
  // Moving the table by +t moves the patient by +t relative to the fixed C-arm, so the
  // isocentre, expressed in patient coordinates, moves by -t.
  const glm::dvec3 iso = pose.isocenter.value_or(default_iso) - pose.table_mm;
  p.source = iso - pose.sod_mm * p.d;
  p.detector_centre = iso + (pose.sid_mm - pose.sod_mm) * p.d;
  return p;
}

glm::dvec3 Projection::pixel_centre(double i, double j) const {
  const double pu = detector.width_mm / detector.cols, pv = detector.height_mm / detector.rows;
  return detector_centre + ((i + 0.5) - 0.5 * detector.cols) * pu * u +
         ((j + 0.5) - 0.5 * detector.rows) * pv * v;
}

std::array<double, 12> Projection::matrix() const {
  // For r = X - source: i = SID (r.u) / (pu (r.d)) + cols/2 - 1/2, likewise j with v, pv.
  const double pu = detector.width_mm / detector.cols, pv = detector.height_mm / detector.rows;
  const glm::dvec3 r0 = sid_mm / pu * u + (0.5 * detector.cols - 0.5) * d;
  const glm::dvec3 r1 = sid_mm / pv * v + (0.5 * detector.rows - 0.5) * d;
  const glm::dvec3 r2 = d;
  return {r0.x, r0.y, r0.z, -glm::dot(r0, source), r1.x, r1.y, r1.z, -glm::dot(r1, source),
          r2.x, r2.y, r2.z, -glm::dot(r2, source)};
}

glm::dvec2 Projection::project(glm::dvec3 x) const {
  const auto m = matrix();
  const double px = m[0] * x.x + m[1] * x.y + m[2] * x.z + m[3];
  const double py = m[4] * x.x + m[5] * x.y + m[6] * x.z + m[7];
  const double w = m[8] * x.x + m[9] * x.y + m[10] * x.z + m[11];
  return {px / w, py / w};
}

}  // namespace fluoro
