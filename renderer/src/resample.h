// Private: RenderSettings::rays_per_voxel, GL-free: how many rays a frame needs across the beam,
// and the bilinear resampling of that coarse image onto the detector's pixels.
#pragma once

#include <glm/glm.hpp>

#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/image.h"
#include "fluoro/renderer/volume.h"

namespace fluoro::detail {

// Columns and rows of rays that give `rays_per_voxel` rays per smallest voxel edge at the
// volume's box centre, never more than the detector's pixels (nor fewer than one).
// rays_per_voxel > 0; the detector is valid.
glm::ivec2 ray_grid(const VolumeGrid& g, const Projection& p, double rays_per_voxel);

// Bilinear resampling of a coarse image onto a finer pixel grid covering the same detector.
Image upsample(const Image& coarse, int cols, int rows);

}  // namespace fluoro::detail
