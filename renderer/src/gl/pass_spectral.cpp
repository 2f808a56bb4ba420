// The spectral pass: p = -ln sum_E S(E) exp(-sum_m (mu/rho)_m(E) (rho l)_m) per pixel, from the
// channels the raymarch accumulated, so the energy bins cost one pass over the pixels and not
// a traversal each (renderer.h, Beam).
#include "passes.h"
#include "shaders.h"

namespace fluoro::gl {

Program& spectral_program(Programs& programs) { return programs.get(shaders::kSpectral, {}); }

void draw_spectral(Program& prog, GLuint channels, GLuint bins, int bin_count) {
  glUseProgram(prog.id);
  glActiveTexture(GL_TEXTURE0);
  glBindTexture(GL_TEXTURE_2D, channels);
  glActiveTexture(GL_TEXTURE1);
  glBindTexture(GL_TEXTURE_1D, bins);
  glUniform1i(prog["u_channels"], 0);
  glUniform1i(prog["u_bins"], 1);
  glUniform1i(prog["u_nbins"], GLint(bin_count));
  glDrawArrays(GL_TRIANGLES, 0, 3);
}

}  // namespace fluoro::gl
