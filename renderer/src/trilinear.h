// Private: the CPU references' trilinear field and box clip (reference.cpp), shared with the
// motion references (motion.cpp).
#pragma once

#include <glm/glm.hpp>

#include "fluoro/renderer/volume.h"

namespace fluoro::detail {

// Trilinear HU at a continuous index position, clamped to the voxel-centre range (the same
// edge rule as GL_CLAMP_TO_EDGE on a texture whose texels are the voxels), padding as air.
double trilinear_hu(const Volume& v, glm::dvec3 x);

// Parameter range [t0, t1] within [0, 1] where s + t*dl lies in the box [-0.5, n-0.5]^3.
bool clip_to_box(glm::dvec3 s, glm::dvec3 dl, glm::ivec3 n, double& t0, double& t1);

}  // namespace fluoro::detail
