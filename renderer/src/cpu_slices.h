// Private: the native CPU slice-stack method (Method::cpu_slices), see cpu_slices.cpp.
#pragma once

#include "fluoro/renderer/attenuation.h"
#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/image.h"
#include "fluoro/renderer/volume.h"

namespace fluoro::detail {

struct SliceStack {
  int axis = 0;        // volume axis of the planes
  int planes = 0;
  double spacing = 1;  // voxels between planes
};

// The volume axis whose direction is closest to the beam, and its planes at `step` voxels.
SliceStack slice_stack(const VolumeGrid& g, const Projection& p, double step);

Image render_cpu_slices(const Volume& v, const Projection& p, const Attenuation& att,
                        const SliceStack& stack);

}  // namespace fluoro::detail
