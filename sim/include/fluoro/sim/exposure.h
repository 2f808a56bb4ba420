// Dose and the automatic brightness control (docs/PHYSICS.md, "Detector and dose"). The tube
// pulses on the session's clock: every tick on which a frame is due (streaming, someone
// watching) is one pulse, whether the frame was rendered, skipped because the last one was
// still rendering, or reused. Threads: the session's strand counts pulses, the render thread
// asks for the rate; the per-geometry dose cache and the totals are under one leaf mutex.
#pragma once

#include <cstdint>
#include <mutex>
#include <optional>

#include "fluoro/renderer/detector.h"
#include "fluoro/renderer/image.h"
#include "fluoro/sim/state.h"

namespace fluoro::sim {

// The air kerma rate (mGy/min) where 21 CFR 1020.32 limits it (30 cm from the detector toward
// the source), at the state's frame rate as its pulse rate; and the limit (normal mode, 88).
double dose_rate_mgy_min(const SessionState& s, const DoseRate& d);
double dose_rate_cap_mgy_min();

// One pulse's dose at the state's geometry and tube (ExposureMeter::rate caches it).
DoseRate pulse_dose(const SessionState& s);

class ExposureMeter {
 public:
  // One pulse's dose at the state's geometry and tube (cached while they stay the same).
  DoseRate rate(const SessionState& s) const;
  // What some pulses gave: the beam-on time (a pulse period each, at the state's rate) and dose.
  struct Exposed {
    double time_s = 0, air_kerma_ugy = 0, dap_ugy_cm2 = 0;
    std::uint64_t pulses = 0;
    Exposed& operator+=(const Exposed& o);
  };
  // `count` pulses at the state's tube, added to the totals (to acquisition's while it records,
  // fluoroscopy's otherwise). Returns what they added.
  Exposed pulse(const SessionState& s, std::uint64_t count);
  // Render thread: the ABC's tube settings for the next frame, from this frame's mean primary
  // transmission over the measuring area (frames.h, central_transmission); nullopt when the ABC
  // is off, or held while subtracting (a mask is only valid at one kVp).
  // The ABC sees what the detector does: the primary and the scatter, spr of it over the
  // measuring area.
  std::optional<AbcState> brightness(const SessionState& s, double transmission, const DoseRate& d,
                                     double spr = 0);
  // Render thread: the scatter model's last estimate, for the session's status.
  void scattered(const ScatterEstimate& e);

  struct Totals {
    double air_kerma_ugy = 0, dap_ugy_cm2 = 0;  // cumulative, as a C-arm console shows them
    std::uint64_t pulses = 0;
    double time_s = 0;                 // beam-on (fluoroscopy) time: the pulses' periods
    Exposed fluoroscopy, acquisition;  // the two parts: not recording, recording (a run)
    double abc_ratio = 0;              // the ABC's last measured / target signal (0: off)
    bool abc_dose_capped =
        false;                // the last step wanted more current than the dose-rate cap allows
    ScatterEstimate scatter;  // the scatter model's last frame (zero while it is off)
  };
  Totals totals() const;
  // Dose an earlier part of the session gave (its record's totals, continued on another node):
  // added to the totals, as if pulsed here.
  void carry(const Exposed& fluoroscopy, const Exposed& acquisition);

 private:
  struct Key {
    double sid_mm, sod_mm;
    Detector detector;
    double kvp, al_mm, cu_mm;
    Collimation collimation;
    bool grid;
    bool operator==(const Key&) const = default;
  };
  DoseRate rate_locked(const SessionState& s) const;
  mutable std::mutex mutex_;
  mutable std::optional<std::pair<Key, DoseRate>> per_mas_;  // a cache: the dose of 1 mAs
  Totals totals_;
};

}  // namespace fluoro::sim
