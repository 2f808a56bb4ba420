// A session's breathing and heartbeat in time (motion.h has the field, docs/PHYSICS.md the
// model): each signal's phase integrated frame by frame at the current period and rate, so a
// new rate bends the trace instead of jumping it; a breath-hold stops the breathing phase
// where it is; the R waves between two frames for the frame's "motion" event. Render thread
// only (Session::plan); a session with neither on pays one branch.
#pragma once

#include <optional>
#include <vector>

#include "fluoro/renderer/motion.h"
#include "fluoro/sim/state.h"

namespace fluoro::sim {

// The R waves a frame reports go back this far at most (at 200 bpm: 4).
inline constexpr double kRWavesWithinS = 1.0;

class Physiology {
 public:
  struct Frame {
    Motion motion;  // inactive when neither is on
    std::optional<double> breathing_phase, breathing_signal;
    std::optional<double> cardiac_phase, cardiac_signal;
    std::vector<double> r_waves_s;  // session time of each R wave since the previous frame,
                                    // within the last kRWavesWithinS
  };
  // The frame at session time t_s (non-decreasing from call to call).
  Frame at(const SessionState& s, double t_s);

 private:
  double last_t_ = 0;
  double breath_ = 0, beat_ = 0;  // phases in cycles (whole cycles kept: R waves count them)
};

}  // namespace fluoro::sim
