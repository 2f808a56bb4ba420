#include "fluoro/sim/exposure.h"

#include <algorithm>

#include "fluoro/sim/beams.h"

namespace fluoro::sim {
namespace {

// The ABC holds the mean air kerma behind the patient and the grid at this per frame (a typical
// fluoroscopy detector dose), converted to photons with the unattenuated spectrum.
constexpr double kAbcTargetNgy = 30.0;
// 21 CFR 1020.32(d)(3)(i): in normal mode the air kerma rate may not pass 88 mGy/min, measured
// for a C-arm 30 cm from the input surface of the image receptor, toward the source.
constexpr double kDoseRateCapMgyMin = 88.0, kCapPointFromDetectorMm = 300.0;

DoseRate dose_per_mas(const SessionState& s) {
  const Detector& det = s.detector;
  const TubeSettings tube{s.tube.kvp, s.tube.al_mm, s.tube.cu_mm};
  // The field shrinks with the shutters; the grid stops part of the primary.
  DetectorModel model;
  model.grid.present = s.effects.grid;
  return dose_per_frame(*spectrum(s.tube), tube, fluoro::Exposure{1.0, 1000.0, 0.0}, s.pose.sid_mm,
                        s.pose.sod_mm, (det.width_mm / det.cols) * (det.height_mm / det.rows),
                        det.width_mm * det.height_mm * s.effects.collimation.open_share(), model);
}

DoseRate at_mas(DoseRate d, const SessionState& s) {
  const double mas = s.tube.ma * s.tube.pulse_ms / 1000.0;
  d.photons_per_pixel *= mas;
  d.kerma_irp_ugy *= mas;
  d.kerma_detector_ugy *= mas;
  d.dap_ugy_cm2 *= mas;
  return d;
}

}  // namespace

DoseRate pulse_dose(const SessionState& s) { return at_mas(dose_per_mas(s), s); }

DoseRate ExposureMeter::rate_locked(const SessionState& s) const {
  // Cached per mAs: dose is linear in it, and the ABC moves mA every frame, which would
  // otherwise rebuild two spectra for the output model each time.
  const Key k{s.pose.sid_mm, s.pose.sod_mm,         s.detector,    s.tube.kvp, s.tube.al_mm,
              s.tube.cu_mm,  s.effects.collimation, s.effects.grid};
  if (!per_mas_ || per_mas_->first != k) per_mas_ = {k, dose_per_mas(s)};
  return at_mas(per_mas_->second, s);
}

DoseRate ExposureMeter::rate(const SessionState& s) const {
  std::lock_guard lock(mutex_);
  return rate_locked(s);
}

ExposureMeter::Exposed& ExposureMeter::Exposed::operator+=(const Exposed& o) {
  time_s += o.time_s;
  air_kerma_ugy += o.air_kerma_ugy;
  dap_ugy_cm2 += o.dap_ugy_cm2;
  pulses += o.pulses;
  return *this;
}

ExposureMeter::Exposed ExposureMeter::pulse(const SessionState& s, std::uint64_t count) {
  std::lock_guard lock(mutex_);
  const DoseRate d = rate_locked(s);
  const Exposed e{double(count) / s.fps, double(count) * d.kerma_irp_ugy,
                  double(count) * d.dap_ugy_cm2, count};
  totals_.air_kerma_ugy += e.air_kerma_ugy;
  totals_.dap_ugy_cm2 += e.dap_ugy_cm2;
  totals_.pulses += count;
  totals_.time_s += e.time_s;
  (s.recording() ? totals_.acquisition : totals_.fluoroscopy) += e;
  return e;
}

void ExposureMeter::scattered(const ScatterEstimate& e) {
  std::lock_guard lock(mutex_);
  totals_.scatter = e;
}

std::optional<AbcState> ExposureMeter::brightness(const SessionState& s, double transmission,
                                                  const DoseRate& d, double spr) {
  if (!s.tube.abc || s.subtraction != protocol::Subtraction::off) return std::nullopt;
  const double n0 = d.photons_per_pixel;
  // n0 counts the primary behind the grid: the target is the signal 30 nGy gives the detector
  // itself, so the grid costs the dose it stops (1 / T_p).
  AntiScatterGrid grid;
  grid.present = s.effects.grid;
  const double target = n0 / grid.primary_share() * kAbcTargetNgy / (d.kerma_detector_ugy * 1e3);
  const double measured = n0 * transmission * (1.0 + spr);
  // The most current the cap allows at this kVp: air kerma is linear in mA. The ABC takes it as
  // its top, so once there it raises kVp instead, as a dose-rate-limited console does.
  const double rate_per_ma = dose_rate_mgy_min(s, d) / s.tube.ma;
  AbcLimits limits;
  const double ma_cap = kDoseRateCapMgyMin / rate_per_ma;
  limits.ma_max = std::max(limits.ma_min, std::min(limits.ma_max, ma_cap));
  // A longer pulse only as far as the cap allows at the tube's most current; and within 25 %
  // of the cap the ABC counts as capped, since taking a copper step out raises the dose rate
  // per mAs by about that much.
  const double hardware = AbcLimits{}.ma_max;
  limits.pulse_ms_max = std::clamp(s.tube.pulse_ms * ma_cap / hardware, limits.pulse_ms_min,
                                   AbcLimits{}.pulse_ms_max);
  limits.dose_capped = ma_cap < 1.25 * hardware;
  const AbcState next =
      abc_step({s.tube.kvp, s.tube.ma, s.tube.pulse_ms, s.tube.cu_mm}, measured, target, limits);
  std::lock_guard lock(mutex_);
  totals_.abc_ratio = measured / target;
  // Held back: the ABC asked for more current than the cap leaves.
  totals_.abc_dose_capped =
      ma_cap < hardware && next.ma >= limits.ma_max - 1e-9 && measured < 0.98 * target;
  return next;
}

double dose_rate_mgy_min(const SessionState& s, const DoseRate& d) {
  const double sid = s.pose.sid_mm;
  const double from_source = std::max(sid - kCapPointFromDetectorMm, 0.25 * sid);
  const double per_pulse_ugy = d.kerma_detector_ugy * (sid / from_source) * (sid / from_source);
  return per_pulse_ugy * s.fps * 60.0 / 1000.0;
}

double dose_rate_cap_mgy_min() { return kDoseRateCapMgyMin; }

void ExposureMeter::carry(const Exposed& fluoroscopy, const Exposed& acquisition) {
  std::lock_guard lock(mutex_);
  for (const Exposed* e : {&fluoroscopy, &acquisition}) {
    totals_.air_kerma_ugy += e->air_kerma_ugy;
    totals_.dap_ugy_cm2 += e->dap_ugy_cm2;
    totals_.pulses += e->pulses;
    totals_.time_s += e->time_s;
  }
  totals_.fluoroscopy += fluoroscopy;
  totals_.acquisition += acquisition;
}

ExposureMeter::Totals ExposureMeter::totals() const {
  std::lock_guard lock(mutex_);
  return totals_;
}

}  // namespace fluoro::sim
