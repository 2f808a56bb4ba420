// AdaptiveQuality per scene (volume, detector, method, beam): cheaper levels while the image
// changes, learnt from each frame's render time; a new session starts from what its neighbours
// measured (QualityMemory). Render thread only.
#pragma once

#include <chrono>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "fluoro/renderer/adaptive_quality.h"
#include "fluoro/sim/state.h"

namespace fluoro::server {

using QualityMemory = std::map<std::string, std::vector<double>>;

// The frame rates asked of the server's one render thread. Each session renews its own with
// every frame it renders (`who` names it); one not renewed for a second (at rest, or no longer
// streaming) no longer counts. A frame's fair share of the thread is then 1 / fps() seconds:
// one session alone has its whole period, eight at 30 fps a 240th of a second each. Any thread.
class FrameDemand {
 public:
  using Clock = std::chrono::steady_clock;
  static constexpr std::chrono::seconds kStale{1};
  void renew(const void* who, double fps, Clock::time_point now = Clock::now());
  double fps(Clock::time_point now = Clock::now()) const;  // the total

  // One full-quality frame in bands at a time: a still scene refines when the thread has
  // room, not every still scene at once (twelve sessions each coming to rest once a second ask
  // 12 x 0.3 s of full frames a second at 512^2 on llvmpipe, and the streaming sessions' frames
  // wait behind them). true: `who` may render one now (again true for the holder); a holder
  // that has neither released nor finished in kRefineStale loses it.
  static constexpr std::chrono::seconds kRefineStale{5};
  bool claim_refine(const void* who, Clock::time_point now = Clock::now());
  void release_refine(const void* who);  // done, or given up (no-op for another's)

 private:
  struct Claim {
    double fps;
    Clock::time_point renewed;
  };
  mutable std::mutex mutex_;
  mutable std::map<const void*, Claim> claims_;  // stale ones pruned by fps()
  const void* refining_ = nullptr;
  Clock::time_point refining_since_;
};

class SceneQuality {
 public:
  explicit SceneQuality(QualityMemory* memory) : memory_(memory) {}
  // The settings for one frame: `full`, or a cheaper level while `changing`. demanded_fps:
  // what all the sessions on this render thread ask of it (FrameDemand::fps); the
  // budget is this session's share of the thread, not its whole period.
  RenderSettings pick(const std::string& volume_id, const sim::SessionState& s,
                      const RenderSettings& full, bool changing, double demanded_fps);
  void report(double ms);  // the frame's render and readback time
  // Full quality's measured time on this scene (ms; < 0: not measured yet), by any session.
  double full_ms() const { return quality_.measured().front(); }
  // The last frame's budget (ms): its share of the render thread, as pick() set it.
  double budget_ms() const { return quality_.target_ms(); }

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
