// Private: the GPU passes, one file each: raymarch (pass_raymarch.cpp), the slice stacks of
// seed and slices (pass_slices.cpp) and the spectral sum after a polychromatic raymarch
// (pass_spectral.cpp); the uniforms they share in pass_common.cpp. A pass draws into the bound
// target; choosing the target and reading it back is the renderer's. Render thread only.
#pragma once

#include <vector>

#include <epoxy/gl.h>

#include "fluoro/renderer/renderer.h"
#include "program.h"
#include "volume_textures.h"

namespace fluoro::gl {

// A frame that passed Renderer::render's validation, as the GPU passes read it.
struct Frame {
  const GpuVolume* gv = nullptr;
  double step = 0;        // voxels: the setting, or the method's default when it is 0
  bool seed = false;      // Method::seed: 8-bit transmission, not line integrals
  bool channels = false;  // a polychromatic beam: areal densities, then the spectral sum
  bool iodine = false;    // boluses to evaluate (implies channels)
  bool linear = false;    // mu computed in the shader, no LUT fetch
  bool skip = false;      // raymarch skips air bricks (worth it on this volume)
  bool devices = false;   // a device pass (RenderSettings::devices has tubes)
  bool motion = false;    // RenderSettings::motion is active: the march samples warp(x)
  bool breath = false, beat = false;  // which parts of it move (compiled in: shaders.h)
  double lipschitz = 0;    // motion: Motion::lipschitz() in index space (voxels per voxel)
  double pad_voxels = 0;   // motion: Motion::max_displacement_mm() in voxels
  std::vector<int> sites;  // the boluses' distinct sites, in texture order
  RowBand band;            // the rows to render (Renderer::render's band; all by default)
};

// Uniforms shared by every GPU method: the pixel grid mapped into index space and LPS mm, the
// volume, its brick grid and mu (LUT or pieces). Also makes `prog` current.
void set_common(Program& prog, const GpuVolume& gv, const Projection& p, const Attenuation& att,
                bool linear_mu, GLuint lut);
// BREATH's and BEAT's uniforms (shaders.h, warp): the field of `m` in the volume's index space.
void set_motion(Program& prog, const GpuVolume& gv, const Motion& m);

// Programs are fetched (linked on first use) before a frame's timer starts.
Program& raymarch_program(Programs& programs, const Frame& f, const RenderSettings& s);
void draw_raymarch(Program& prog, const Frame& f, const Projection& p, const RenderSettings& s,
                   GLuint lut);

Program& slices_program(Programs& programs, const Frame& f);
struct SliceStackDrawn {
  double step = 0;  // voxels between planes
  int axis = 0, planes = 0;
};
SliceStackDrawn draw_slices(Program& prog, const Frame& f, const Projection& p,
                            const RenderSettings& s, GLuint lut);

// upsample: the channels are coarser than the bound target; devices: add the device pass's
// areal densities (SpectralDevices) to the sum.
Program& spectral_program(Programs& programs, bool upsample = false, bool devices = false);
struct SpectralDevices {
  GLuint slots0 = 0, slots1 = 0;  // the device targets (slots 0-3, 4-7)
  GLuint bins = 0;                // DevicePass::bins
};
// The per-pixel spectral sum, the channels texture -> p, into the bound R32F target of
// cols x rows (the detector's pixels).
void draw_spectral(Program& prog, GLuint channels, GLuint bins, int bin_count, int cols, int rows,
                   const SpectralDevices* devices = nullptr);

}  // namespace fluoro::gl
