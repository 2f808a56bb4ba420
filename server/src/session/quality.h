// AdaptiveQuality per scene (volume, detector, method, beam): cheaper levels while the image
// changes, learnt from each frame's render time; a new session starts from what its neighbours
// measured (QualityMemory). Render thread only.
#pragma once

#include <chrono>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "fluoro/renderer/adaptive_quality.h"
#include "state.h"

namespace fluoro::server {

using QualityMemory = std::map<std::string, std::vector<double>>;

class SceneQuality {
 public:
  explicit SceneQuality(QualityMemory* memory) : memory_(memory) {}
  // The settings for one frame: `full`, or a cheaper level while `changing`.
  RenderSettings pick(const std::string& volume_id, const SessionState& s,
                      const RenderSettings& full, bool changing);
  void report(double ms);  // the frame's render and readback time

 private:
  QualityMemory* memory_;
  AdaptiveQuality quality_{1000.0 / 30};
  double fps_ = 0;  // the fps and scene quality_ was made for
  std::string scene_;
};

// Whether the C-arm is moving, for AdaptiveQuality: "still" means still for a while, not "no
// control since the last frame". A client sending poses at a little under the frame rate
// leaves some ticks without a new pose; taking those as still renders them at full quality
// (5-10x the cost), which makes the session late, so that the next tick again finds no new pose:
// a cycle that held a 20 fps session at 11 fps. Render thread only.
class MotionHold {
 public:
  using Clock = std::chrono::steady_clock;
  static constexpr double kStillPeriods = 3;  // still after this many frame periods unmoved
  // moved: this frame's projection differs from the last one's.
  bool moving(bool moved, Clock::time_point now, double fps);

 private:
  std::optional<Clock::time_point> last_move_;
};

}  // namespace fluoro::server
