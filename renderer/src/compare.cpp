#include "fluoro/renderer/compare.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <vector>

namespace fluoro {

ErrorStats compare(const Image& a, const Image& ref, double floor) {
  if (a.cols != ref.cols || a.rows != ref.rows)
    throw std::invalid_argument("compare: image sizes differ");
  ErrorStats s;
  std::vector<double> rel;
  double num = 0, den = 0;
  for (std::size_t k = 0; k < a.px.size(); ++k) {
    if (!std::isfinite(a.px[k])) {
      s.finite = false;
      continue;
    }
    const double diff = std::abs(a.px[k] - ref.px[k]);
    s.max_abs = std::max(s.max_abs, diff);
    if (ref.px[k] < floor) continue;
    rel.push_back(diff / ref.px[k]);
    num += diff * diff;
    den += ref.px[k] * ref.px[k];
  }
  s.rays = long(rel.size());
  if (rel.empty()) return s;
  double sum = 0;
  for (double r : rel) sum += r;
  s.mean_rel = sum / rel.size();
  s.max_rel = *std::max_element(rel.begin(), rel.end());
  const std::size_t k99 = std::min(rel.size() - 1, std::size_t(0.99 * rel.size()));
  std::nth_element(rel.begin(), rel.begin() + k99, rel.end());
  s.p99_rel = rel[k99];
  s.rel_rms = std::sqrt(num / den);
  return s;
}

}  // namespace fluoro
