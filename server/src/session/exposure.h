// Dose and the automatic brightness control (docs/PHYSICS.md, "Detector and dose"). Each frame
// is one pulse of the modelled tube: its dose counts whether or not the C-arm moved.
// Threads: the render thread accounts frames (the per-geometry dose cache is its alone); any
// thread reads the totals, which a leaf mutex guards.
#pragma once

#include <mutex>
#include <optional>

#include "fluoro/renderer/detector.h"
#include "fluoro/renderer/image.h"
#include "state.h"

namespace fluoro::server {

class ExposureMeter {
 public:
  // Render thread: one frame's dose at the state's geometry and tube, added to the totals.
  DoseRate account(const SessionState& s);
  // Render thread: the ABC's tube settings for the next frame, from this frame's line
  // integrals; nullopt when the ABC is off, or held while subtracting (a mask is only valid at
  // one kVp).
  std::optional<AbcState> brightness(const SessionState& s, const Image& line_integral,
                                     const DoseRate& d);

  struct Totals {
    double air_kerma_ugy = 0, dap_ugy_cm2 = 0;  // cumulative, as a C-arm console shows them
    double abc_ratio = 0;                       // the ABC's last measured / target signal (0: off)
  };
  Totals totals() const;

 private:
  struct Key {
    double sid_mm, sod_mm;
    Detector detector;
    TubeState tube;
    Collimation collimation;
    bool operator==(const Key&) const = default;
  };
  std::optional<std::pair<Key, DoseRate>> dose_;  // render thread
  mutable std::mutex mutex_;
  Totals totals_;
};

}  // namespace fluoro::server
