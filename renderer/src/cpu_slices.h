// Private: the native CPU slice-stack method (Method::cpu_slices), see cpu_slices.cpp.
#pragma once

#include <cstdint>
#include <vector>

#include "fluoro/renderer/attenuation.h"
#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/image.h"
#include "fluoro/renderer/motion.h"
#include "fluoro/renderer/volume.h"

namespace fluoro::detail {

struct SliceStack {
  int axis = 0;        // volume axis of the planes
  int planes = 0;      // at index coordinate -0.5 + k * spacing, k = 0 .. planes - 1
  double spacing = 1;  // voxels between planes
};

// The volume axis whose direction is closest to the beam, and planes `step` voxels apart from
// face to face of the box. At step 1 they lie midway between voxel centres: along the axis
// the trilinear field is linear between centres, so a plane there is exact for its slab,
// where a plane through the centres sits on the field's kink (measured: 2-3x the error).
SliceStack slice_stack(const VolumeGrid& g, const Projection& p, double step);

// How the interior slabs are summed: `best` takes eight rays of a row at a time where the
// machine has AVX-512 (BW, VL), else one ray at a time (AVX2 or portable); `per_ray` always
// one ray at a time (tests compare the two).
enum class CpuSlicesKernel { best, per_ray };
bool cpu_slices_tiles_available();  // this CPU runs the eight-ray kernel

// motion: mu sampled through the backward field (motion.h) at every plane, by the general
// path (no vector loop); null or inactive: the static volume.
// cast: only the pixels k with cast[k] != 0 (the others are 0); null: every pixel.
Image render_cpu_slices(const Volume& v, const Projection& p, const Attenuation& att,
                        const SliceStack& stack, const Motion* motion = nullptr,
                        const std::vector<std::uint8_t>* cast = nullptr,
                        CpuSlicesKernel kernel = CpuSlicesKernel::best);

// RenderSettings::refine_tolerance: the first rays, then the rest where they curve. Returns
// the image and, in `cast_share`, the share of the pixels whose rays were cast.
Image render_cpu_slices_refined(const Volume& v, const Projection& p, const Attenuation& att,
                                const SliceStack& stack, const Motion* motion, double tolerance,
                                double* cast_share = nullptr);

}  // namespace fluoro::detail
