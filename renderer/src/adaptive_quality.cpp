#include "fluoro/renderer/adaptive_quality.h"

#include <stdexcept>

namespace fluoro {

std::vector<AdaptiveQuality::Level> AdaptiveQuality::default_levels() {
  return {{0.0, 0.0}, {1.0, 0.0}, {1.0, 2.0}, {1.0, 1.0}, {2.0, 0.75}};
}

AdaptiveQuality::AdaptiveQuality(double target_ms, std::vector<Level> levels)
    : target_ms_(target_ms), levels_(std::move(levels)), ema_ms_(levels_.size(), -1.0) {
  if (!(target_ms > 0.0))
    throw std::invalid_argument("adaptive quality: target frame time must be > 0 ms");
  if (levels_.empty()) throw std::invalid_argument("adaptive quality: no levels");
}

void AdaptiveQuality::retarget(double target_ms) {
  if (!(target_ms > 0.0))
    throw std::invalid_argument("adaptive quality: target frame time must be > 0 ms");
  target_ms_ = target_ms;
}

RenderSettings AdaptiveQuality::next(const RenderSettings& full, bool moving) {
  moving_ = moving;
  if (!moving) {
    level_ = 0;  // still: full quality at once
    return full;
  }
  const int last = int(levels_.size()) - 1;
  if (level_ == 0 && ema_ms_[0] < 0.0) {
    // First moving frame with nothing measured: start from full quality and learn.
  } else if (ema_ms_[level_] > target_ms_ && level_ < last) {
    ++level_;  // over budget: cheaper, and past the levels already known to be over it too
    while (level_ < last && ema_ms_[level_] > target_ms_) ++level_;
  } else if (level_ > 0) {
    // Under budget: go back up a level when its last measured time (or, unmeasured, this
    // level's with a 2x margin) fits.
    const double up = ema_ms_[level_ - 1];
    const double predicted = up >= 0.0 ? up : 2.0 * ema_ms_[level_];
    if (predicted >= 0.0 && predicted <= 0.85 * target_ms_) --level_;
  }
  RenderSettings s = full;
  if (level_ > 0) {
    s.step = levels_[level_].step;
    s.rays_per_voxel = levels_[level_].rays_per_voxel;
  }
  return s;
}

void AdaptiveQuality::seed(const std::vector<double>& measured_ms) {
  if (measured_ms.size() != ema_ms_.size())
    throw std::invalid_argument("adaptive quality: seed has the wrong number of levels");
  for (std::size_t k = 0; k < ema_ms_.size(); ++k)
    if (ema_ms_[k] < 0.0) ema_ms_[k] = measured_ms[k];
}

void AdaptiveQuality::report(double render_ms) {
  double& e = ema_ms_[level_];
  e = e < 0.0 ? render_ms : 0.5 * e + 0.5 * render_ms;
}

}  // namespace fluoro
