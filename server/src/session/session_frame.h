// A session's frame from its plan to its message (session.cpp conducts, frames.cpp makes it).
// Private to the session's two files.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>

#include "fluoro/sim/frame.h"
#include "session.h"

namespace fluoro::server {

// One frame from its plan to its message. Made and filled on the render thread, then moved to
// an encoder thread, which alone touches it from then on.
struct Session::Frame {
  sim::SessionState s;  // the latest state when the render started
  Viewers::Wants wants;
  Clock::time_point t0, t1;  // render start and end
  Clock::duration busy{};    // the render thread's time on it (a banded frame's waits excluded)
  Projection projection;
  FrameScheduler::Level level;  // its settings, whether they are full quality, and changing
  FrameKey key;
  std::shared_ptr<const StillFrame> still;  // the C-arm has not moved: the last payloads
  RenderResult result;
  sim::Exposed exposure;  // the pulse, the scatter, the ABC's measure (sim/frame.h, expose)
  std::uint64_t number = 0;
  sim::ExposureMeter::Totals dose;  // the session's, after this frame's pulse (recorded runs)
  DoseRate pulse;
  sim::Physiology::Frame physiology;  // breathing and the heartbeat at t0 (their "motion" event)
  int bands = 0, band = 0;  // rendered in `bands` bands of rows (0: not decided), `band` next
  RefineClaim refine;       // the refine slot while this full frame goes in bands
};

}  // namespace fluoro::server
