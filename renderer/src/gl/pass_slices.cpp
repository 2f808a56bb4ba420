// The slice-stack passes: seed (the founding paper: slices through the voxel centres, blended
// multiplicatively into 8 bits) and slices (planes between the centres, obliquity-corrected
// mu*dl added in float). Both draw one full-screen triangle per plane (seed: per plane pair).
#include <algorithm>
#include <cmath>

#include "cpu_slices.h"
#include "passes.h"
#include "shaders.h"

namespace fluoro::gl {

Program& slices_program(Programs& programs, const Frame& f) {
  return programs.get(f.seed ? shaders::kSeed : shaders::kSlices,
                      {{f.linear, "LINEAR_MU"}, {f.breath, "BREATH"}, {f.beat, "BEAT"}});
}

SliceStackDrawn draw_slices(Program& prog, const Frame& f, const Projection& p,
                            const RenderSettings& s, GLuint lut) {
  const VolumeGrid& g = f.gv->host->grid;
  const bool seed = f.seed;
  const auto stack = detail::slice_stack(g, p, seed ? 1.0 : f.step);  // the axis nearest the beam
  const int axis = stack.axis;
  const int na = g.dims[axis];
  const double src_a = g.lps_to_index(p.source)[axis];
  double spacing;
  int planes;
  if (seed) {
    // Section 3.3: interpolate extra slices on the fly where voxels are elongated along the
    // stack axis, so each slice stands for about one in-plane voxel of thickness.
    const double inplane = std::min(g.spacing[(axis + 1) % 3], g.spacing[(axis + 2) % 3]);
    const int sub = std::max(1, int(std::lround(g.spacing[axis] / inplane)));
    planes = na * sub;
    spacing = 1.0 / sub;
  } else {
    planes = stack.planes;
    spacing = stack.spacing;
  }
  // Back to front, as the paper draws: the first plane is the one farthest from the source.
  // seed's planes are the slices (voxel centres); slices' planes lie between them (see
  // detail::slice_stack), from face to face.
  const bool far_is_high = src_a < 0.5 * (na - 1);
  const double lo = seed ? -0.5 + 0.5 * spacing : -0.5;
  const double first = far_is_high ? lo + (planes - 1) * spacing : lo;
  set_common(prog, *f.gv, p, s.attenuation, f.linear, lut);
  if (f.motion) set_motion(prog, *f.gv, s.motion);
  glUniform1i(prog["u_axis"], axis);
  glUniform1f(prog["u_first"], float(first));
  glUniform1f(prog["u_spacing"], float(far_is_high ? -spacing : spacing));
  glEnable(GL_BLEND);
  if (seed) {
    glUniform1i(prog["u_planes"], planes);
    glUniform1f(prog["u_dd_mm"], float(g.spacing[axis] * spacing));
    glClearColor(1, 1, 1, 1);
    glClear(GL_COLOR_BUFFER_BIT);
    glBlendFunc(GL_ONE, GL_SRC_ALPHA);
    glDrawArraysInstanced(GL_TRIANGLES, 0, 3, (planes + 1) / 2);
  } else {
    glClearColor(0, 0, 0, 0);
    glClear(GL_COLOR_BUFFER_BIT);
    glBlendFunc(GL_ONE, GL_ONE);
    glDrawArraysInstanced(GL_TRIANGLES, 0, 3, planes);
  }
  glDisable(GL_BLEND);
  return {spacing, axis, planes};
}

}  // namespace fluoro::gl
