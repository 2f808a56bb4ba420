#include "fluoro/sim/physiology.h"

#include <algorithm>
#include <cmath>

namespace fluoro::sim {

Physiology::Frame Physiology::at(const SessionState& s, double t_s) {
  const double dt = std::max(0.0, t_s - last_t_);
  last_t_ = std::max(last_t_, t_s);
  Frame f;
  if (!s.moving_patient()) return f;
  double inhale = 0, contraction = 0;
  if (s.breathing.on) {
    if (!s.breathing.hold) breath_ += dt / s.breathing.period_s;
    const double phase = breath_ - std::floor(breath_);
    // The trace's own time within its cycle (sin^2n has period T: phase 1 is T).
    inhale =
        breathing_signal(phase * s.breathing.period_s, s.breathing.period_s, s.breathing.shape);
    f.breathing_phase = phase;
    f.breathing_signal = inhale;
  }
  if (s.heart.on) {
    const double per_s = s.heart.rate_bpm / 60.0, before = beat_;
    beat_ += dt * per_s;
    // Each whole cycle crossed is an R wave, at the time the phase passed it; after a long
    // pause (the pedal up for an hour) only those of the last second, not thousands.
    const double first =
        std::max(std::floor(before) + 1, std::ceil(beat_ - kRWavesWithinS * per_s));
    for (double k = first; k <= beat_; ++k) f.r_waves_s.push_back(t_s - (beat_ - k) / per_s);
    const double phase = beat_ - std::floor(beat_);
    contraction = cardiac_signal(phase);
    f.cardiac_phase = phase;
    f.cardiac_signal = contraction;
  }
  f.motion = s.motion(inhale, contraction);
  return f;
}

}  // namespace fluoro::sim
