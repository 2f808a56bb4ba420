#include "contrast_textures.h"

#include "brick_grid.h"
#include "program.h"

namespace fluoro::gl {
namespace {

// Two half floats per voxel of the box: the mask and the distance.
std::size_t site_bytes(const GpuVolume& gv) {
  const glm::ivec3 d = gv.vessels.dims;
  return std::size_t(d.x) * d.y * d.z * 4;
}

}  // namespace

void set_vessel_textures(GpuVolume& gv, const VesselMap& map) {
  glDeleteTextures(1, &gv.vessel_bricks);
  for (auto& [id, t] : gv.sites) glDeleteTextures(1, &t);
  gv.vessel_bricks = 0;
  gv.sites.clear();
  gv.contrast_bytes = 0;
  gv.vessels = detail::vessel_box(map.label, gv.host->grid.dims);
  const detail::VesselBox& box = gv.vessels;
  if (box.mask.empty()) return;  // no vessel voxel: nothing to fill
  // Vessels are thin tubes in a large box: bricks with no vessel voxel within reach of a
  // sample's trilinear footprint are skipped by the iodine march, as air is by the main one.
  const glm::ivec3 nb = detail::brick_dims(box.dims);
  const auto bricks = detail::dilate(detail::mark_nonzero(box.mask, box.dims), nb);
  gv.vessel_bricks = box_texture(GL_R8, nb, GL_RED, GL_UNSIGNED_BYTE, bricks.data(), GL_NEAREST);
  gv.vessel_nb = nb;
  gv.contrast_bytes = bricks.size();
  check_gl("vessel mask");
}

int add_site_texture(GpuVolume& gv, const std::vector<float>& distance_mm) {
  const std::vector<float> texels =
      detail::site_texels(distance_mm, gv.host->grid.dims, gv.vessels);
  const GLuint t =
      box_texture(GL_RG16F, gv.vessels.dims, GL_RG, GL_FLOAT, texels.data(), GL_LINEAR);
  check_gl("bolus distance field");
  const int id = gv.next_site++;
  gv.sites[id] = t;
  gv.contrast_bytes += site_bytes(gv);
  return id;
}

bool remove_site_texture(GpuVolume& gv, int site) {
  auto it = gv.sites.find(site);
  if (it == gv.sites.end()) return false;
  glDeleteTextures(1, &it->second);
  gv.sites.erase(it);
  gv.contrast_bytes -= site_bytes(gv);
  return true;
}

}  // namespace fluoro::gl
