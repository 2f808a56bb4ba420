#include "resample.h"

#include <algorithm>
#include <cmath>
#include <vector>

namespace fluoro::detail {

glm::ivec2 ray_grid(const VolumeGrid& g, const Projection& p, double rays_per_voxel) {
  const double voxel = std::min({g.spacing.x, g.spacing.y, g.spacing.z});
  // Pixel pitch at the isocentre: detector pitch / magnification (SID / SOD).
  const double sod = glm::dot(g.box_centre_lps() - p.source, p.d);
  const double scale = sod > 0 ? sod / p.sid_mm : 1.0;
  const double want = voxel / rays_per_voxel;
  const int cols = p.detector.cols, rows = p.detector.rows;
  return {std::clamp(int(std::ceil(p.detector.width_mm * scale / want)), 1, cols),
          std::clamp(int(std::ceil(p.detector.height_mm * scale / want)), 1, rows)};
}

namespace {

struct Tap {  // one output coordinate's two input neighbours and the weight of the second
  int lo, hi;
  double f;
};

std::vector<Tap> taps(int in, int out) {
  std::vector<Tap> t(static_cast<std::size_t>(out));
  for (int i = 0; i < out; ++i) {
    const double x = std::clamp((i + 0.5) * in / out - 0.5, 0.0, double(in - 1));
    const int lo = std::min(int(x), std::max(in - 2, 0));
    t[std::size_t(i)] = {lo, std::min(lo + 1, in - 1), x - lo};
  }
  return t;
}

}  // namespace

// The columns' taps once per image, not once per pixel: this runs on the render thread for
// every frame of the cheaper adaptive levels.
Image upsample(const Image& c, int cols, int rows) {
  Image out(cols, rows);
  const std::vector<Tap> tx = taps(c.cols, cols), ty = taps(c.rows, rows);
  for (int j = 0; j < rows; ++j) {
    const Tap& y = ty[std::size_t(j)];
    const double* r0 = &c.px[std::size_t(y.lo) * c.cols];
    const double* r1 = &c.px[std::size_t(y.hi) * c.cols];
    double* o = &out.px[std::size_t(j) * cols];
    for (int i = 0; i < cols; ++i) {
      const Tap& x = tx[std::size_t(i)];
      const double a = r0[x.lo] + x.f * (r0[x.hi] - r0[x.lo]);
      const double b = r1[x.lo] + x.f * (r1[x.hi] - r1[x.lo]);
      o[i] = a + y.f * (b - a);
    }
  }
  return out;
}

}  // namespace fluoro::detail
