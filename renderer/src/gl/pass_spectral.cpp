// The spectral pass: p = -ln sum_E S(E) exp(-sum_m (mu/rho)_m(E) (rho l)_m) per pixel, from the
// channels the raymarch accumulated, so the energy bins cost one pass over the pixels and not
// a traversal each (renderer.h, Beam).
#include "passes.h"
#include "shaders.h"

namespace fluoro::gl {

Program& spectral_program(Programs& programs, bool upsample, bool devices) {
  return programs.get(shaders::kSpectral, {{upsample, "UPSAMPLE"}, {devices, "DEVICES"}});
}

void draw_spectral(Program& prog, GLuint channels, GLuint bins, int bin_count, int cols, int rows,
                   const SpectralDevices* devices) {
  glUseProgram(prog.id);
  glUniform2f(prog["u_inv_size"], 1.0f / float(cols), 1.0f / float(rows));  // UPSAMPLE
  if (devices) {
    glActiveTexture(GL_TEXTURE2);
    glBindTexture(GL_TEXTURE_2D, devices->slots0);
    glActiveTexture(GL_TEXTURE3);
    glBindTexture(GL_TEXTURE_2D, devices->slots1);
    glActiveTexture(GL_TEXTURE4);
    glBindTexture(GL_TEXTURE_1D, devices->bins);
    glUniform1i(prog["u_dev0"], 2);
    glUniform1i(prog["u_dev1"], 3);
    glUniform1i(prog["u_dbins"], 4);
  }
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
