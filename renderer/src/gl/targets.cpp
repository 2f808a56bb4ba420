#include "targets.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include "program.h"

namespace fluoro::gl {

Target::~Target() { release(); }

void Target::release() {
  if (!fbo_) return;
  glDeleteFramebuffers(1, &fbo_);
  glDeleteTextures(count_, tex_);
  fbo_ = 0;
}

void Target::bind(int cols, int rows) {
  if (!fbo_ || cols_ != cols || rows_ != rows) {
    release();
    glGenTextures(count_, tex_);
    glGenFramebuffers(1, &fbo_);
    glBindFramebuffer(GL_FRAMEBUFFER, fbo_);
    const GLenum buffers[2] = {GL_COLOR_ATTACHMENT0, GL_COLOR_ATTACHMENT1};
    for (int k = 0; k < count_; ++k) {
      glBindTexture(GL_TEXTURE_2D, tex_[k]);
      glTexStorage2D(GL_TEXTURE_2D, 1, format_, cols, rows);
      glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
      glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
      glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
      glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE);
      glFramebufferTexture2D(GL_FRAMEBUFFER, buffers[k], GL_TEXTURE_2D, tex_[k], 0);
    }
    glDrawBuffers(count_, buffers);
    if (glCheckFramebufferStatus(GL_FRAMEBUFFER) != GL_FRAMEBUFFER_COMPLETE)
      throw std::runtime_error("render target " + std::to_string(cols) + "x" +
                               std::to_string(rows) + " is incomplete");
    check_gl("render target");
    cols_ = cols;
    rows_ = rows;
  }
  glBindFramebuffer(GL_FRAMEBUFFER, fbo_);
  glViewport(0, 0, cols, rows);
}

Image Readback::line_integrals(int cols, int rows, RowBand band) {
  Image out(cols, rows);
  const int first = band.all() ? 0 : band.first, count = band.all() ? rows : band.count;
  glPixelStorei(GL_PACK_ALIGNMENT, 1);
  f_.resize(std::size_t(cols) * count);
  glReadPixels(0, first, cols, count, GL_RED, GL_FLOAT, f_.data());
  std::copy(f_.begin(), f_.end(), out.px.begin() + std::ptrdiff_t(first) * cols);
  return out;
}

Image Readback::from_transmission(int cols, int rows, RowBand band) {
  Image out(cols, rows);
  const int first = band.all() ? 0 : band.first, count = band.all() ? rows : band.count;
  glPixelStorei(GL_PACK_ALIGNMENT, 1);
  rgba_.resize(std::size_t(cols) * count * 4);
  glReadPixels(0, first, cols, count, GL_RGBA, GL_UNSIGNED_BYTE, rgba_.data());
  // An 8-bit framebuffer cannot hold less than 1/255: a black pixel means "at least
  // ln(510)", the method's saturation (reported by its error, not hidden).
  double* px = out.px.data() + std::ptrdiff_t(first) * cols;
  for (std::size_t k = 0; k < std::size_t(cols) * count; ++k)
    px[k] = -std::log(std::max(rgba_[4 * k] / 255.0, 0.5 / 255.0));
  return out;
}

}  // namespace fluoro::gl
