#include "resample.h"

#include <algorithm>
#include <cmath>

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

Image upsample(const Image& c, int cols, int rows) {
  Image out(cols, rows);
  for (int j = 0; j < rows; ++j) {
    const double y = std::clamp((j + 0.5) * c.rows / rows - 0.5, 0.0, double(c.rows - 1));
    const int y0 = std::min(int(y), std::max(c.rows - 2, 0)), y1 = std::min(y0 + 1, c.rows - 1);
    const double fy = y - y0;
    for (int i = 0; i < cols; ++i) {
      const double x = std::clamp((i + 0.5) * c.cols / cols - 0.5, 0.0, double(c.cols - 1));
      const int x0 = std::min(int(x), std::max(c.cols - 2, 0)), x1 = std::min(x0 + 1, c.cols - 1);
      const double fx = x - x0;
      const double a = c.at(x0, y0) + fx * (c.at(x1, y0) - c.at(x0, y0));
      const double b = c.at(x0, y1) + fx * (c.at(x1, y1) - c.at(x0, y1));
      out.at(i, j) = a + fy * (b - a);
    }
  }
  return out;
}

}  // namespace fluoro::detail
