#include "quality.h"

#include <algorithm>

namespace fluoro::server {
namespace {

// Ahead of the wire: the frame budget left for encoding and sending.
constexpr double kRenderShareOfFrame = 0.8;

}  // namespace

RenderSettings SceneQuality::pick(const std::string& volume_id, const sim::SessionState& s,
                                  const RenderSettings& full, bool changing, double demanded_fps) {
  const Detector& d = s.detector;
  const std::string scene = volume_id + " " + std::to_string(d.cols) + "x" +
                            std::to_string(d.rows) + " " + std::to_string(d.width_mm) + "x" +
                            std::to_string(d.height_mm) + " " + to_string(s.method) +
                            (s.tube.polychromatic ? " poly" : "");
  if (s.fps != fps_ || scene != scene_) {
    quality_ = AdaptiveQuality(kRenderShareOfFrame * 1000.0 / s.fps);
    if (const auto& m = (*memory_)[scene]; !m.empty()) quality_.seed(m);
    fps_ = s.fps;
    scene_ = scene;
  }
  // Sessions that share the thread share its second: a level that fits one session's period
  // but not its share makes every session late (8 x 30 fps at 256^2: 70 frames/s in all
  // with whole periods, 240 with shares; docs/BENCHMARKS.md).
  quality_.retarget(kRenderShareOfFrame * 1000.0 / std::max(s.fps, demanded_fps));
  return quality_.next(full, changing);
}

void FrameDemand::renew(const void* who, double fps, Clock::time_point now) {
  std::lock_guard lock(mutex_);
  claims_[who] = Claim{fps, now};
}

double FrameDemand::fps(Clock::time_point now) const {
  std::lock_guard lock(mutex_);
  double total = 0;
  for (auto it = claims_.begin(); it != claims_.end();) {
    if (now - it->second.renewed > kStale) {
      it = claims_.erase(it);
    } else {
      total += it->second.fps;
      ++it;
    }
  }
  return total;
}

bool FrameDemand::claim_refine(const void* who, Clock::time_point now) {
  std::lock_guard lock(mutex_);
  if (refining_ && refining_ != who && now - refining_since_ < kRefineStale) return false;
  if (refining_ != who) refining_since_ = now;
  refining_ = who;
  return true;
}

void FrameDemand::release_refine(const void* who) {
  std::lock_guard lock(mutex_);
  if (refining_ == who) refining_ = nullptr;
}

bool MotionHold::moving(bool moved, Clock::time_point now, double fps) {
  if (moved) last_move_ = now;
  return last_move_ && std::chrono::duration<double>(now - *last_move_).count() <
                           kStillPeriods / std::max(fps, 1e-3);
}

void SceneQuality::report(double ms) {
  quality_.report(ms);
  (*memory_)[scene_] = quality_.measured();
}

}  // namespace fluoro::server
