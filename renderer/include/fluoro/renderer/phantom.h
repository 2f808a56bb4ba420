// The built-in analytic phantom: a thorax-like body made of ellipsoids and elliptic cylinders.
// HU(x) = -1000 + sum_k amplitude_k * inside_k(x): overlapping shapes add, so a line integral of
// mu = mu_water * (1 + HU/1000) is a sum of chord lengths, exact in closed form. The phantom is
// voxelised (with partial-volume supersampling at shape boundaries) into a Volume at any grid.
#pragma once

#include <string>
#include <vector>

#include <glm/glm.hpp>

#include "fluoro/renderer/motion.h"
#include "fluoro/renderer/volume.h"

namespace fluoro {

struct Shape {
  enum class Kind { ellipsoid, cylinder };  // cylinder: elliptic, axis = local z, flat caps
  Kind kind = Kind::ellipsoid;
  std::string name;
  int label = 0;                // 0: anatomy; > 0: a vessel segment that contrast can fill
  glm::dvec3 centre{0.0};       // LPS mm
  glm::dmat3 rotation{1.0};     // columns: local axes in LPS
  glm::dvec3 half_extent{1.0};  // mm: semi-axes (ellipsoid) or radii x, y and half-length z
  double amplitude = 0.0;       // HU added inside

  // Chord length (mm) of the segment a -> b (LPS mm) inside the shape.
  double chord_length(glm::dvec3 a, glm::dvec3 b) const;
  bool contains(glm::dvec3 p) const;
};

// Axis-aligned shape builders (LPS mm).
Shape ellipsoid(std::string name, glm::dvec3 centre, glm::dvec3 semi_axes, double amplitude);
// A circular or elliptic cylinder from end point a to end point b.
Shape cylinder(std::string name, glm::dvec3 a, glm::dvec3 b, double radius_x, double radius_y,
               double amplitude, int label = 0);

struct PhantomOptions {
  bool implant = false;  // a titanium pedicle screw in a lumbar-level vertebra
};

class Phantom {
 public:
  // The default scene: body, lungs, heart, vertebrae, ribs, aorta with labelled branches.
  static Phantom thorax(const PhantomOptions& options = {});

  void add(Shape s) { shapes_.push_back(std::move(s)); }
  const std::vector<Shape>& shapes() const { return shapes_; }

  double hu(glm::dvec3 p) const;
  // Where breathing and the heartbeat act (motion.h), from the shapes: the dome at the lungs'
  // lowest point, the spine's face at the vertebrae's front, the heart's centre and the
  // radius of a sphere of its volume. Throws std::logic_error when a scene lacks the shapes.
  RespiratoryAnatomy respiratory_anatomy() const;
  CardiacAnatomy cardiac_anatomy() const;
  // Exact integral of mu = mu_water * (1 + HU/1000) along the segment a -> b (LPS mm).
  // Valid while HU >= -1000 everywhere (true for the thorax: nothing subtracts below air).
  double line_integral(glm::dvec3 a, glm::dvec3 b, double mu_water) const;

  // The field of view the thorax fits in (mm), centred on the LPS origin.
  static glm::dvec3 default_fov() { return {360.0, 360.0, 330.0}; }
  // A grid centred on the LPS origin, identity direction. Give dims, spacing or both (zero
  // components are derived from the default field of view).
  static VolumeGrid grid(glm::ivec3 dims, glm::dvec3 spacing);

  // Voxel value = -1000 + sum amplitude * (fraction of the voxel inside), rounded to int16.
  // Fractions come from 4x4x4 supersampling where a voxel straddles a boundary.
  Volume voxelize(const VolumeGrid& grid) const;
  // Label of the vessel whose shape contains the voxel centre (0 elsewhere), uint8 per voxel.
  std::vector<std::uint8_t> voxelize_labels(const VolumeGrid& grid) const;

 private:
  std::vector<Shape> shapes_;
};

}  // namespace fluoro
