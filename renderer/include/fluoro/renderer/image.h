// A detector image: row 0 is the top of the image, column 0 its left (see geometry.h).
#pragma once

#include <cstddef>
#include <vector>

namespace fluoro {

struct Image {
  int cols = 0, rows = 0;
  std::vector<double> px;  // cols * rows, row-major

  Image() = default;
  Image(int c, int r, double fill = 0.0) : cols(c), rows(r), px(std::size_t(c) * r, fill) {}
  double& at(int i, int j) { return px[std::size_t(j) * cols + i]; }
  double at(int i, int j) const { return px[std::size_t(j) * cols + i]; }
};

}  // namespace fluoro
