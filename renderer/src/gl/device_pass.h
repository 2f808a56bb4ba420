// Private: the device pass (devices.h). The scene's segments live in a shader storage buffer,
// uploaded once per scene object; each frame the CPU builds one quad per segment that can
// reach the detector (the hull of its rims' images widened by the footprint's reach) and the
// rims' shadows the footprint integral cuts at, so the fragments shaded are the pixels the
// devices cover, not the detector's. Blended
// additively into a cleared target: mu l (monochromatic) or areal density per material slot
// (two RGBA targets, for the spectral pass). Render thread only.
#pragma once

#include <memory>
#include <vector>

#include <epoxy/gl.h>
#include <glm/glm.hpp>

#include "device_segments.h"
#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/spectrum.h"
#include "program.h"

namespace fluoro::gl {

class DevicePass {
 public:
  DevicePass();
  DevicePass(const DevicePass&) = delete;
  DevicePass& operator=(const DevicePass&) = delete;
  ~DevicePass();

  // Validates and uploads a scene it has not seen last (throws InvalidSetting).
  void use(const std::shared_ptr<const DeviceScene>& scene);
  // Links the frame's program (before the frame's timer starts).
  Program& program(Programs& programs, bool footprint, bool channels);
  // The frame's quads; false when no segment reaches the detector.
  bool prepare(const Projection& p);
  // The pixels the quads cover: x0, y0, x1, y1 (exclusive), within the detector.
  glm::ivec4 bounds() const { return bounds_; }
  // Draws into the bound, cleared target. slot_values: mu (mm^-1) or density (g/cm^3) per slot.
  void draw(Program& prog, const Projection& p, const std::vector<float>& slot_values);

  // Per slot: mu (mm^-1) at kev, and density (g/cm^3).
  std::vector<float> slot_mu(double kev) const;
  std::vector<float> slot_density() const;
  // mu/rho of each slot in each of the table's bins: two RGBA32F texels a bin (slots 0-3,
  // 4-7), remade when the table or the scene changes. Iodine takes the table's own column.
  GLuint bins(const std::shared_ptr<const SpectralTable>& table);

 private:
  std::shared_ptr<const DeviceScene> scene_;
  detail::DeviceSegments cut_;
  GLuint ssbo_ = 0, frames_ssbo_ = 0, vbo_ = 0, vao_ = 0, bins_tex_ = 0;
  std::shared_ptr<const SpectralTable> bins_for_;  // reset when the slots change
  mutable double mu_kev_ = -1;                     // slot_mu's last answer, likewise
  mutable std::vector<float> mu_;
  struct Vertex {
    float x, y;
    GLint seg;
  };
  std::vector<Vertex> quads_;
  // Per segment and frame, as the shader's Frame (shaders.h): the rims' shadows along the box's
  // pixel axis (outer, inner), the shadows the box is cut at (likewise), then the axis (1:
  // columns), the planes cut at and the Gauss points off the shadows.
  std::vector<double> frames_;
  glm::ivec4 bounds_{0};
};

}  // namespace fluoro::gl
