// Private: render targets (a colour texture and its framebuffer, reused across frames) and the
// read-back of a finished frame into line integrals. Render thread only.
#pragma once

#include <cstdint>
#include <vector>

#include <epoxy/gl.h>

#include "fluoro/renderer/image.h"
#include "fluoro/renderer/renderer.h"

namespace fluoro::gl {

// Textures filter linearly and clamp at the edges, for a pass that samples a coarser target.
class Target {
 public:
  explicit Target(GLenum format, int attachments = 1)
      : format_(format), count_(attachments) {}  // 1 or 2 colour attachments, one format
  Target(const Target&) = delete;
  Target& operator=(const Target&) = delete;
  ~Target();
  // Binds the framebuffer for a frame of cols x rows, (re)allocating it when the size changed.
  void bind(int cols, int rows);
  GLuint texture(int k = 0) const { return tex_[k]; }

 private:
  void release();
  GLenum format_;
  int count_;
  GLuint fbo_ = 0, tex_[2] = {0, 0};
  int cols_ = 0, rows_ = 0;
};

// Read-back of the bound framebuffer; the staging buffers are reused across frames.
class Readback {
 public:
  // R32F targets: the line integrals themselves. Only the band's rows are read (the others
  // are 0).
  Image line_integrals(int cols, int rows, RowBand band = {});
  // seed's RGBA8 target: transmission in red, converted to line integrals.
  Image from_transmission(int cols, int rows, RowBand band = {});

 private:
  std::vector<float> f_;
  std::vector<std::uint8_t> rgba_;
};

}  // namespace fluoro::gl
