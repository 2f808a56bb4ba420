// A session's share of the server's one render thread (render thread only): the quality level
// each frame takes, with its budget this session's share of the thread (FrameDemand), whether a
// full-quality frame goes in bands of rows beside the other sessions' frames, and the server-wide
// slot for one frame in bands at a time, held by a RefineClaim: the frame that holds it gives it
// back when it is drawn, dropped for a fresher plan, or fails, whichever comes first.
#pragma once

#include <chrono>
#include <memory>
#include <optional>
#include <string>

#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/renderer.h"
#include "fluoro/sim/state.h"
#include "quality.h"

namespace fluoro::server {

// The refine slot while held; moved with the frame that holds it, given back by release() or
// when it goes. Empty: not held. A session keeps at most one alive (the slot is its, not the
// claim's: releasing any one of two would give it back).
class RefineClaim {
 public:
  RefineClaim() = default;
  RefineClaim(RefineClaim&& o) noexcept { *this = std::move(o); }
  RefineClaim& operator=(RefineClaim&& o) noexcept;
  RefineClaim(const RefineClaim&) = delete;
  RefineClaim& operator=(const RefineClaim&) = delete;
  ~RefineClaim() { release(); }
  explicit operator bool() const { return demand_ != nullptr; }
  void release();

 private:
  friend class FrameScheduler;
  RefineClaim(std::shared_ptr<FrameDemand> demand, const void* who)
      : demand_(std::move(demand)), who_(who) {}
  std::shared_ptr<FrameDemand> demand_;
  const void* who_ = nullptr;
};

class FrameScheduler {
 public:
  using Clock = std::chrono::steady_clock;
  // who: the session, as FrameDemand knows it.
  FrameScheduler(std::shared_ptr<FrameDemand> demand, QualityMemory* memory, const void* who)
      : demand_(std::move(demand)), who_(who), quality_(memory) {}

  struct Level {
    RenderSettings settings;   // `full`, or one of AdaptiveQuality's cheaper levels
    bool full_quality = true;  // settings == full (only such a frame may become a DSA mask)
    bool changing = false;     // the image changes: the C-arm moves, or contrast or breathing
  };
  // The level of a frame at projection p planned at t0. A moving C-arm (still only after a few
  // periods unmoved, MotionHold), or an image that changes on its own (`content_changes`: a
  // filling bolus, a breathing patient) while nothing is subtracted, takes the cheaper levels
  // when the session is adaptive; at rest, full quality.
  Level level(const std::string& volume_id, const sim::SessionState& s, const RenderSettings& full,
              const Projection& p, bool content_changes, Clock::time_point t0);
  // The level the session would move at: a full frame whose bands would wait for another
  // session's (claim_refine() gave nothing) takes it instead.
  Level moving_level(const std::string& volume_id, const sim::SessionState& s,
                     const RenderSettings& full);

  // A frame this session renders (not a still one the encoders repeat) renews its rate.
  void renew(double fps) { demand_->renew(who_, fps); }
  // How many bands of rows a frame at this level is drawn in: 1 unless it is an adaptive
  // session's full-quality frame while others share the thread and this scene's full frame is
  // known to take more than a share (each band about a share, at least kMinBandMs and 8 rows).
  int bands(const sim::SessionState& s, const Level& l, const Projection& p) const;
  // The refine slot, when no other session's frame holds it (again for the holder, whose
  // earlier claim must be gone first).
  RefineClaim claim_refine();
  // A frame's render and readback time (ms), for the levels.
  void report(double ms) { quality_.report(ms); }

 private:
  static constexpr double kMinBandMs = 8;
  std::shared_ptr<FrameDemand> demand_;
  const void* who_;
  SceneQuality quality_;
  MotionHold motion_;
  std::optional<Projection> last_projection_;
};

}  // namespace fluoro::server
