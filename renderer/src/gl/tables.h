// Private: the 1D lookup textures the passes sample: mu over HU (the attenuation model's LUT)
// and the beam's spectral table (one texel per energy bin). Each is re-uploaded only when the
// frame's model or table differs from the last one. Render thread only.
#pragma once

#include <memory>
#include <optional>

#include <epoxy/gl.h>

#include "fluoro/renderer/attenuation.h"
#include "fluoro/renderer/spectrum.h"

namespace fluoro::gl {

class HuLut {
 public:
  HuLut();  // throws std::runtime_error when 1D textures cannot hold the table
  HuLut(const HuLut&) = delete;
  HuLut& operator=(const HuLut&) = delete;
  ~HuLut();
  void use(const Attenuation& a);
  GLuint texture() const { return tex_; }

 private:
  GLuint tex_ = 0;
  std::optional<Attenuation> for_;
};

class SpectralBins {
 public:
  SpectralBins();
  SpectralBins(const SpectralBins&) = delete;
  SpectralBins& operator=(const SpectralBins&) = delete;
  ~SpectralBins();
  // The table's bins count is the caller's to check (1 to kMaxSpectralBins).
  void use(const std::shared_ptr<const SpectralTable>& t);
  GLuint texture() const { return tex_; }

 private:
  GLuint tex_ = 0;
  std::shared_ptr<const SpectralTable> for_;  // the table in it
};

}  // namespace fluoro::gl
