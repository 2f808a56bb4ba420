#include "volume_textures.h"

#include <algorithm>
#include <stdexcept>
#include <string>

#include "brick_grid.h"
#include "program.h"

namespace fluoro::gl {

void delete_textures(GpuVolume& v) {
  glDeleteTextures(1, &v.texture);
  glDeleteTextures(1, &v.occupancy);
  glDeleteTextures(1, &v.vessel_bricks);
  for (auto& [id, t] : v.sites) glDeleteTextures(1, &t);
}

GLuint box_texture(GLenum internal, glm::ivec3 dims, GLenum format, GLenum type, const void* data,
                   GLenum filter) {
  GLuint t = 0;
  glGenTextures(1, &t);
  glBindTexture(GL_TEXTURE_3D, t);
  glTexStorage3D(GL_TEXTURE_3D, 1, internal, dims.x, dims.y, dims.z);
  glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
  glTexSubImage3D(GL_TEXTURE_3D, 0, 0, 0, 0, dims.x, dims.y, dims.z, format, type, data);
  glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MIN_FILTER, filter);
  glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MAG_FILTER, filter);
  const float border[4] = {0, 0, 0, 0};
  glTexParameterfv(GL_TEXTURE_3D, GL_TEXTURE_BORDER_COLOR, border);
  for (GLenum w : {GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T, GL_TEXTURE_WRAP_R})
    glTexParameteri(GL_TEXTURE_3D, w, GL_CLAMP_TO_BORDER);
  return t;
}

GpuVolume allocate_volume(const std::shared_ptr<const Volume>& v, TextureFormat format) {
  const glm::ivec3 n = v->grid.dims;
  // An earlier, unrelated error would otherwise read as this allocation failing.
  while (glGetError() != GL_NO_ERROR) {
  }
  GpuVolume gv;
  gv.host = v;
  gv.format = format;
  gv.bytes = v->grid.voxel_count() * (format == TextureFormat::float32 ? 4 : 2);
  glGenTextures(1, &gv.texture);
  glBindTexture(GL_TEXTURE_3D, gv.texture);
  glTexStorage3D(GL_TEXTURE_3D, 1,
                 format == TextureFormat::snorm16  ? GL_R16_SNORM
                 : format == TextureFormat::half16 ? GL_R16F
                                                   : GL_R32F,
                 n.x, n.y, n.z);
  if (glGetError() != GL_NO_ERROR) {
    glDeleteTextures(1, &gv.texture);
    throw std::runtime_error(v->name + ": not enough GPU memory for " +
                             std::to_string(gv.bytes >> 20) + " MiB");
  }
  glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
  glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
  for (GLenum w : {GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T, GL_TEXTURE_WRAP_R})
    glTexParameteri(GL_TEXTURE_3D, w, GL_CLAMP_TO_EDGE);
  return gv;
}

bool upload_slab(GpuVolume& gv, std::size_t max_bytes) {
  const Volume& v = *gv.host;
  const glm::ivec3 n = v.grid.dims;
  const bool snorm = gv.format == TextureFormat::snorm16;
  glBindTexture(GL_TEXTURE_3D, gv.texture);
  glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
  // Slabs through a small staging buffer: padding (-2048, -3024 HU) is clamped to -1024 so
  // that interpolation next to it sees air, and no full host copy is made.
  const std::size_t slice = std::size_t(n.x) * n.y;
  const int slab = std::max(1, int(std::min<std::size_t>(max_bytes, 8u << 20) / (slice * 2)));
  const int z = gv.uploaded_z, nz = std::min(slab, n.z - z);
  const std::int16_t* src = v.hu.data() + slice * z;
  if (snorm) {
    std::vector<std::int16_t> staging(slice * nz);
    for (std::size_t k = 0; k < staging.size(); ++k) staging[k] = std::max(src[k], kHuAirClamp);
    glTexSubImage3D(GL_TEXTURE_3D, 0, 0, 0, z, n.x, n.y, nz, GL_RED, GL_SHORT, staging.data());
  } else {
    std::vector<float> staging(slice * nz);  // GL rounds to half for half16
    for (std::size_t k = 0; k < staging.size(); ++k)
      staging[k] = float(std::max(src[k], kHuAirClamp)) / 32767.0f;
    glTexSubImage3D(GL_TEXTURE_3D, 0, 0, 0, z, n.x, n.y, nz, GL_RED, GL_FLOAT, staging.data());
  }
  gv.bricks = detail::brick_dims(n);
  if (gv.marked.empty()) gv.marked.assign(std::size_t(gv.bricks.x) * gv.bricks.y * gv.bricks.z, 0);
  detail::mark_occupied(v, gv.bricks, gv.marked, z, z + nz);
  gv.uploaded_z += nz;
  if (gv.uploaded_z < n.z) {
    check_gl("volume upload");
    return false;
  }
  const auto occ = detail::dilate(gv.marked, gv.bricks);
  gv.marked = {};
  glGenTextures(1, &gv.occupancy);
  glBindTexture(GL_TEXTURE_3D, gv.occupancy);
  glTexStorage3D(GL_TEXTURE_3D, 1, GL_R8, gv.bricks.x, gv.bricks.y, gv.bricks.z);
  glTexSubImage3D(GL_TEXTURE_3D, 0, 0, 0, 0, gv.bricks.x, gv.bricks.y, gv.bricks.z, GL_RED,
                  GL_UNSIGNED_BYTE, occ.data());
  glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MIN_FILTER, GL_NEAREST);
  glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MAG_FILTER, GL_NEAREST);
  for (GLenum w : {GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T, GL_TEXTURE_WRAP_R})
    glTexParameteri(GL_TEXTURE_3D, w, GL_CLAMP_TO_EDGE);
  gv.bytes += occ.size();
  gv.empty_share = double(std::count(occ.begin(), occ.end(), 0)) / double(occ.size());
  check_gl("volume upload");
  gv.complete = true;
  return true;
}

}  // namespace fluoro::gl
