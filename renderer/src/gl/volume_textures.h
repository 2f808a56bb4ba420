// Private: a volume resident on the GPU (its HU texture, its brick grid and its contrast
// textures) and the uploads that fill it. Render thread only.
#pragma once

#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <vector>

#include <epoxy/gl.h>
#include <glm/glm.hpp>

#include "brick_grid.h"
#include "fluoro/renderer/renderer.h"
#include "fluoro/renderer/volume.h"

namespace fluoro::gl {

struct GpuVolume {
  std::shared_ptr<const Volume> host;
  GLuint texture = 0, occupancy = 0;
  glm::ivec3 bricks{0};
  double empty_share = 0;  // fraction of bricks that are air (after dilation)
  std::size_t bytes = 0;   // volume texture + brick grid
  TextureFormat format = TextureFormat::snorm16;
  int uploaded_z = 0;                // slices uploaded so far (staged upload)
  std::vector<std::uint8_t> marked;  // brick occupancy before dilation, while uploading
  bool complete = false;             // every slice and the brick grid are on the GPU
  // Contrast (contrast_textures.h): a mask and distance fields over the vessels' box.
  detail::VesselBox vessels;  // the host copy of the mask: each site's texels carry it
  GLuint vessel_bricks = 0;   // which of the box's bricks hold vessel
  glm::ivec3 vessel_nb{0};
  std::map<int, GLuint> sites;
  int next_site = 1;
  std::size_t contrast_bytes = 0;
};

void delete_textures(GpuVolume& v);

// A 3D texture over a box, zero outside it (the border).
GLuint box_texture(GLenum internal, glm::ivec3 dims, GLenum format, GLenum type, const void* data,
                   GLenum filter);

// Allocates the volume's texture (nothing uploaded yet). Throws std::runtime_error when the GPU
// has no memory for it.
GpuVolume allocate_volume(const std::shared_ptr<const Volume>& v, TextureFormat format);

// Uploads the next slab of at most max_bytes (and marks its bricks); once every slice is up,
// builds the brick grid and returns true.
bool upload_slab(GpuVolume& gv, std::size_t max_bytes);

}  // namespace fluoro::gl
