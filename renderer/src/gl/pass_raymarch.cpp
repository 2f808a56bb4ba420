// The raymarch pass: per pixel, the ray clipped to the box and marched at a fixed step; with a
// polychromatic beam it accumulates areal densities per material (and iodine per bolus) into
// the channels target for the spectral pass.
#include <algorithm>
#include <string>

#include "brick_grid.h"
#include "passes.h"
#include "shaders.h"

namespace fluoro::gl {
namespace {

// IODINE: the vessel box, its distance fields (texture units 4..) and the boluses; `sites`
// are the boluses' distinct sites in texture order; `pad` (voxels) grows the box by the
// largest displacement of the motion, whose vessels may have moved out of it.
void set_iodine(Program& prog, const GpuVolume& gv, const Contrast& c,
                const std::vector<int>& sites, double pad) {
  auto set3 = [&](const char* name, glm::dvec3 x) {
    glUniform3f(prog[name], float(x.x), float(x.y), float(x.z));
  };
  set3("u_vlo", glm::dvec3(gv.vessels.lo));
  set3("u_vdims", glm::dvec3(gv.vessels.dims));
  glUniform1i(prog["u_vessel_bricks"], 8);
  glActiveTexture(GL_TEXTURE8);
  glBindTexture(GL_TEXTURE_3D, gv.vessel_bricks);
  set3("u_vbrick_dims", glm::dvec3(gv.vessel_nb * detail::kBrick));
  set3("u_vpad", glm::dvec3(pad));
  std::vector<GLfloat> a, sel, rate;
  for (const IodineBolus& bolus : c.boluses) {
    const auto at = std::find(sites.begin(), sites.end(), bolus.site) - sites.begin();
    a.insert(a.end(), {GLfloat(c.time_s - bolus.start_s), GLfloat(1.0 / bolus.speed_mm_s),
                       GLfloat(bolus.peak_mg_ml), GLfloat(bolus.alpha)});
    for (int k = 0; k < 4; ++k) sel.push_back(k == at ? 1.0f : 0.0f);
    rate.push_back(GLfloat(1.0 / bolus.tau_peak_s));
  }
  for (std::size_t k = 0; k < std::size_t(kMaxBolusSites); ++k) {
    const std::string name = "u_site" + std::to_string(k);
    glUniform1i(prog[name.c_str()], GLint(4 + k));
    glActiveTexture(GLenum(GL_TEXTURE4 + k));
    glBindTexture(GL_TEXTURE_3D, k < sites.size() ? gv.sites.at(sites[k]) : 0);
  }
  glUniform4fv(prog["u_bolus_a"], GLsizei(c.boluses.size()), a.data());
  glUniform4fv(prog["u_bolus_site"], GLsizei(c.boluses.size()), sel.data());
  glUniform1fv(prog["u_bolus_rate"], GLsizei(c.boluses.size()), rate.data());
}

}  // namespace

Program& raymarch_program(Programs& programs, const Frame& f, const RenderSettings& s) {
  std::string sites_define;  // IODINE: how many sites and boluses, compiled in (shaders.h says why)
  if (f.iodine)
    sites_define = "SITES " + std::to_string(f.sites.size()) + "\n#define BOLUSES " +
                   std::to_string(s.contrast.boluses.size());
  return programs.get(shaders::kRaymarch, {{f.skip, "SKIP_EMPTY"},
                                           {f.linear, "LINEAR_MU"},
                                           {f.channels, "CHANNELS"},
                                           {f.iodine, "IODINE"},
                                           {f.breath, "BREATH"},
                                           {f.beat, "BEAT"},
                                           {f.iodine, sites_define.c_str()}});
}

void draw_raymarch(Program& prog, const Frame& f, const Projection& p, const RenderSettings& s,
                   GLuint lut) {
  glDisable(GL_BLEND);
  set_common(prog, *f.gv, p, s.attenuation, f.linear, lut);
  glUniform1f(prog["u_step"], float(f.step));
  // Groups of samples no longer than a brick, so a group's points stay within one brick of
  // its midpoint (the grid is dilated by one brick); with motion, shorter by the field's
  // stretch, so the warped points do too.
  const double stretch = f.motion ? 1.0 + f.lipschitz : 1.0;
  glUniform1i(prog["u_group"], std::max(1, int(detail::kBrick / (f.step * stretch))));
  if (f.motion) set_motion(prog, *f.gv, s.motion);
  if (f.channels) {
    const MaterialModel& m = s.beam.materials;
    glUniform3f(prog["u_mat"], float(m.rho_tissue), float(m.rho_bone), float(1.0 / m.hu_bone));
  }
  if (f.iodine) set_iodine(prog, *f.gv, s.contrast, f.sites, f.pad_voxels);
  glDrawArrays(GL_TRIANGLES, 0, 3);
}

}  // namespace fluoro::gl
