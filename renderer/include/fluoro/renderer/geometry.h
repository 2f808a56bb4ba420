// C-arm geometry (DICOM XA conventions), see docs/GEOMETRY.md and ../shared/DESIGN.md.
//   d      = cos b (sin a, -cos a, 0) + sin b (0, 0, 1)   beam direction, source -> detector
//   source = iso - SOD d,  detector centre = iso + (SID - SOD) d
//   u = (cos a, sin a, 0) image columns (left -> right),  v = u x d image rows (top -> bottom)
//   pixel (i, j) centre = det + ((i + 1/2) - cols/2) pu u + ((j + 1/2) - rows/2) pv v
// All positions in patient LPS millimetres; angles in degrees at the interface.
#pragma once

#include <array>
#include <optional>
#include <string>

#include <glm/glm.hpp>

namespace fluoro {

struct CArmPose {
  double primary_deg = 0.0;             // LAO positive, RAO negative
  double secondary_deg = 0.0;           // CRA positive, CAU negative
  double sid_mm = 1100.0;               // source to detector
  double sod_mm = 750.0;                // source to isocentre
  std::optional<glm::dvec3> isocenter;  // LPS mm; default: centre of the volume box
  glm::dvec3 table_mm{0.0};             // table (and patient) shift relative to the C-arm, LPS mm
};

struct Detector {
  double width_mm = 300.0;
  double height_mm = 300.0;
  int cols = 512;
  int rows = 512;
  bool operator==(const Detector&) const = default;
};

// Throws std::invalid_argument naming the field (primary-angle, sid, ...) and the reason.
void validate(const CArmPose& pose);
void validate(const Detector& det);

// A resolved projection: everything a renderer needs for one frame.
struct Projection {
  glm::dvec3 source, detector_centre, d, u, v;  // LPS mm / unit vectors
  Detector detector;
  double sid_mm = 0.0;

  static Projection from(const CArmPose& pose, const Detector& det, glm::dvec3 default_iso);

  glm::dvec3 pixel_centre(double i, double j) const;  // LPS mm of the centre of pixel (i, j)
  // 3x4 matrix, row-major: [x y w] = P [X Y Z 1] with X in LPS mm; pixel (i, j) = (x/w, y/w)
  // in continuous pixel coordinates whose integers are pixel centres (column i, row j, row 0 at
  // the top of the image).
  std::array<double, 12> matrix() const;
  glm::dvec2 project(glm::dvec3 lps) const;
  bool operator==(const Projection&) const = default;
};

}  // namespace fluoro
