// Private: a volume's contrast textures: the vessels' brick grid (set_vessels) and one
// mask-and-distance texture per bolus site (add_bolus_site). Render thread only.
#pragma once

#include <vector>

#include "fluoro/renderer/contrast.h"
#include "volume_textures.h"

namespace fluoro::gl {

// Replaces the volume's vessels (and drops its sites, which were fields over the old box).
// The map's grid must be the volume's (checked by the caller).
void set_vessel_textures(GpuVolume& gv, const VesselMap& map);

// Uploads a site's distance field over the vessels' box; returns its id. The volume has
// vessels and `distance_mm` one value per voxel of its grid (checked by the caller).
int add_site_texture(GpuVolume& gv, const std::vector<float>& distance_mm);

// false when the volume has no such site.
bool remove_site_texture(GpuVolume& gv, int site);

}  // namespace fluoro::gl
