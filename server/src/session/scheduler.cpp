#include "scheduler.h"

#include <algorithm>
#include <cmath>

namespace fluoro::server {

RefineClaim& RefineClaim::operator=(RefineClaim&& o) noexcept {
  if (this != &o) {
    release();
    demand_ = std::move(o.demand_);
    who_ = o.who_;
    o.demand_.reset();
  }
  return *this;
}

void RefineClaim::release() {
  if (demand_) demand_->release_refine(who_);
  demand_.reset();
}

FrameScheduler::Level FrameScheduler::level(const std::string& volume_id,
                                            const sim::SessionState& s, const RenderSettings& full,
                                            const Projection& p, bool content_changes,
                                            Clock::time_point t0) {
  const bool moving = motion_.moving(last_projection_ && !(*last_projection_ == p), t0, s.fps);
  last_projection_ = p;
  Level l;
  // A filling bolus or a breathing patient changes the image every frame as a moving C-arm
  // does, so it may use the cheaper levels too; not while subtracting, where only full-quality
  // frames match the mask.
  l.changing = moving || (content_changes && s.subtraction == protocol::Subtraction::off);
  l.settings = s.adaptive ? quality_.pick(volume_id, s, full, l.changing, demand_->fps()) : full;
  l.full_quality = l.settings == full;
  return l;
}

FrameScheduler::Level FrameScheduler::moving_level(const std::string& volume_id,
                                                   const sim::SessionState& s,
                                                   const RenderSettings& full) {
  Level l;
  l.changing = true;
  l.settings = quality_.pick(volume_id, s, full, true, demand_->fps());
  l.full_quality = l.settings == full;
  return l;
}

// A full-quality frame costs 5-10x a moving one (0.2-0.4 s at 512^2 on llvmpipe). In one job it
// would hold every other session's next frame that long, so while others share the thread it
// goes in bands of about one frame's share each, never under kMinBandMs (each band pays the
// pass's set-up and a read-back) nor under 8 rows.
int FrameScheduler::bands(const sim::SessionState& s, const Level& l, const Projection& p) const {
  if (!s.adaptive || !l.full_quality || !renders_in_bands(l.settings)) return 1;
  const double demand = demand_->fps();
  const double full_ms = quality_.full_ms();      // unknown before this scene's first full frame
  if (demand <= s.fps || full_ms <= 0) return 1;  // alone, one job is quickest
  const double band_ms = std::max(kMinBandMs, quality_.budget_ms());
  const int most = std::max(1, p.detector.rows / 8);
  return std::clamp(int(std::ceil(full_ms / band_ms)), 1, most);
}

RefineClaim FrameScheduler::claim_refine() {
  if (!demand_->claim_refine(who_)) return {};
  return RefineClaim(demand_, who_);
}

}  // namespace fluoro::server
