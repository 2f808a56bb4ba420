#include "tables.h"

#include <stdexcept>
#include <string>
#include <vector>

#include "fluoro/renderer/renderer.h"

namespace fluoro::gl {

HuLut::HuLut() {
  GLint max_1d = 0;
  glGetIntegerv(GL_MAX_TEXTURE_SIZE, &max_1d);
  if (max_1d < Attenuation::kLutSize)
    throw std::runtime_error("GL_MAX_TEXTURE_SIZE " + std::to_string(max_1d) +
                             " is too small for the HU lookup table");
  glGenTextures(1, &tex_);
  glBindTexture(GL_TEXTURE_1D, tex_);
  glTexStorage1D(GL_TEXTURE_1D, 1, GL_R32F, Attenuation::kLutSize);
  glTexParameteri(GL_TEXTURE_1D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
  glTexParameteri(GL_TEXTURE_1D, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
  glTexParameteri(GL_TEXTURE_1D, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
}

HuLut::~HuLut() { glDeleteTextures(1, &tex_); }

void HuLut::use(const Attenuation& a) {
  if (for_ && *for_ == a) return;  // the LUT is tiny, but unchanged is free
  const auto table = a.lut();
  glBindTexture(GL_TEXTURE_1D, tex_);
  glTexSubImage1D(GL_TEXTURE_1D, 0, 0, Attenuation::kLutSize, GL_RED, GL_FLOAT, table.data());
  for_ = a;
}

SpectralBins::SpectralBins() {
  glGenTextures(1, &tex_);
  glBindTexture(GL_TEXTURE_1D, tex_);
  glTexStorage1D(GL_TEXTURE_1D, 1, GL_RGBA32F, GLsizei(kMaxSpectralBins));
  glTexParameteri(GL_TEXTURE_1D, GL_TEXTURE_MIN_FILTER, GL_NEAREST);
  glTexParameteri(GL_TEXTURE_1D, GL_TEXTURE_MAG_FILTER, GL_NEAREST);
}

SpectralBins::~SpectralBins() { glDeleteTextures(1, &tex_); }

void SpectralBins::use(const std::shared_ptr<const SpectralTable>& t) {
  if (for_ == t) return;
  const auto& mu = t->mu_rho();
  const auto& f = t->spectrum().fluence;
  std::vector<float> texels;
  for (std::size_t k = 0; k < mu.size(); ++k) {
    const auto m = [&](Material x) { return float(mu[k][std::size_t(x)]); };
    texels.insert(texels.end(),
                  {m(Material::soft_tissue), m(Material::bone), m(Material::iodine), float(f[k])});
  }
  glBindTexture(GL_TEXTURE_1D, tex_);
  glTexSubImage1D(GL_TEXTURE_1D, 0, 0, GLsizei(mu.size()), GL_RGBA, GL_FLOAT, texels.data());
  for_ = t;
}

}  // namespace fluoro::gl
