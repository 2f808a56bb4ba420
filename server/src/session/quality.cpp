#include "quality.h"

#include <algorithm>

namespace fluoro::server {
namespace {

// Ahead of the wire: the frame budget left for encoding and sending.
constexpr double kRenderShareOfFrame = 0.8;

}  // namespace

RenderSettings SceneQuality::pick(const std::string& volume_id, const SessionState& s,
                                  const RenderSettings& full, bool changing) {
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
  return quality_.next(full, changing);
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
