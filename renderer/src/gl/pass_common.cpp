#include <algorithm>

#include <glm/gtc/type_ptr.hpp>

#include "brick_grid.h"
#include "fluoro/renderer/motion.h"
#include "passes.h"

namespace fluoro::gl {

void set_motion(Program& prog, const GpuVolume& gv, const Motion& m) {
  const VolumeGrid& g = gv.host->grid;
  const glm::mat3 i2mm(g.index_to_lps_linear()), mm2i(glm::inverse(g.index_to_lps_linear()));
  glUniformMatrix3fv(prog["u_i2mm"], 1, GL_FALSE, glm::value_ptr(i2mm));
  glUniformMatrix3fv(prog["u_mm2i"], 1, GL_FALSE, glm::value_ptr(mm2i));
  glUniform3f(prog["u_org"], float(g.origin.x), float(g.origin.y), float(g.origin.z));
  const RespiratoryAnatomy lungs = m.lungs.value_or(RespiratoryAnatomy{});
  glUniform4f(prog["u_lungs"], float(lungs.dome_mm), float(lungs.spine_mm),
              float(m.breathing() ? m.breath_mm * m.inhale : 0.0), float(m.ap_ratio));
  glUniform4f(prog["u_reach"], float(kLungFalloffMm), float(kAbdomenPlateauMm),
              float(kAbdomenFalloffMm), float(kSpineFalloffMm));
  const CardiacAnatomy heart = m.heart.value_or(CardiacAnatomy{{0, 0, 0}, 1.0});
  glUniform4f(prog["u_heart"], float(heart.centre_mm.x), float(heart.centre_mm.y),
              float(heart.centre_mm.z), float(heart.radius_mm));
  const double b = m.beating() ? m.beat_mm * m.contraction : 0.0;
  glUniform2f(prog["u_beat"], float(b / (heart.radius_mm - b)), float(kHeartReachMm));
}

void set_common(Program& prog, const GpuVolume& gv, const Projection& p, const Attenuation& att,
                bool linear_mu, GLuint lut) {
  const VolumeGrid& g = gv.host->grid;
  const glm::dmat3 inv = glm::inverse(g.index_to_lps_linear());
  const double pu = p.detector.width_mm / p.detector.cols,
               pv = p.detector.height_mm / p.detector.rows;
  const glm::dvec3 mm0 =
      p.detector_centre - 0.5 * p.detector.cols * pu * p.u - 0.5 * p.detector.rows * pv * p.v;
  const glm::dvec3 mm_u = pu * p.u, mm_v = pv * p.v;
  auto set3 = [&](const char* name, glm::dvec3 x) {
    glUniform3f(prog[name], float(x.x), float(x.y), float(x.z));
  };
  glUseProgram(prog.id);
  set3("u_dims", glm::dvec3(g.dims));
  set3("u_src", g.lps_to_index(p.source));
  set3("u_pix0", inv * (mm0 - g.origin));
  set3("u_pix_u", inv * mm_u);
  set3("u_pix_v", inv * mm_v);
  set3("u_src_mm", p.source);
  set3("u_mm0", mm0);
  set3("u_mm_u", mm_u);
  set3("u_mm_v", mm_v);
  if (linear_mu) {
    const Attenuation::Pieces q = att.pieces();
    glUniform4f(prog["u_mu_a"], float(q.a0), float(q.b0), float(q.a1), float(q.b1));
    glUniform3f(prog["u_mu_b"], float(std::min(q.knee, 1e30)), float(q.a2), float(q.b2));
  } else {
    // snorm texel value h = HU / 32767 -> LUT coordinate of that HU's texel.
    const double n = Attenuation::kLutSize;
    const double per = (Attenuation::kLutHuHi - Attenuation::kLutHuLo) / (n - 1);
    glUniform2f(prog["u_lut_map"], float(32767.0 / per / n),
                float((-Attenuation::kLutHuLo / per + 0.5) / n));
  }
  glUniform1i(prog["u_volume"], 0);
  glUniform1i(prog["u_lut"], 1);
  glActiveTexture(GL_TEXTURE0);
  glBindTexture(GL_TEXTURE_3D, gv.texture);
  glActiveTexture(GL_TEXTURE1);
  glBindTexture(GL_TEXTURE_1D, lut);
  glUniform1i(prog["u_occupancy"], 2);
  glActiveTexture(GL_TEXTURE2);
  glBindTexture(GL_TEXTURE_3D, gv.occupancy);
  set3("u_occ_dims", glm::dvec3(gv.bricks * detail::kBrick));
}

}  // namespace fluoro::gl
