#include "exposure.h"

#include "beams.h"

namespace fluoro::server {
namespace {

// The ABC holds the mean air kerma behind the patient at this per frame (a typical
// fluoroscopy detector dose), converted to photons with the unattenuated spectrum.
constexpr double kAbcTargetNgy = 30.0;

}  // namespace

DoseRate ExposureMeter::account(const SessionState& s) {
  const Key k{s.pose.sid_mm, s.pose.sod_mm, s.detector, s.tube, s.collimation};
  if (!dose_ || dose_->first != k) {
    const Detector& det = s.detector;
    // The field shrinks with the shutters.
    dose_ = {k,
             dose_per_frame(*spectrum(s.tube), s.tube.kvp,
                            fluoro::Exposure{s.tube.ma, s.tube.pulse_ms, 0.0}, s.pose.sid_mm,
                            s.pose.sod_mm, (det.width_mm / det.cols) * (det.height_mm / det.rows),
                            det.width_mm * det.height_mm * s.collimation.open_share())};
  }
  std::lock_guard lock(mutex_);
  totals_.air_kerma_ugy += dose_->second.kerma_irp_ugy;
  totals_.dap_ugy_cm2 += dose_->second.dap_ugy_cm2;
  return dose_->second;
}

std::optional<AbcState> ExposureMeter::brightness(const SessionState& s, const Image& line_integral,
                                                  const DoseRate& d) {
  if (!s.tube.abc || s.subtraction != protocol::Subtraction::off) return std::nullopt;
  const double n0 = d.photons_per_pixel;
  const double target = n0 * kAbcTargetNgy / (d.kerma_detector_ugy * 1e3);
  const double measured = central_signal(line_integral, n0, s.collimation);
  const AbcState next = abc_step({s.tube.kvp, s.tube.ma}, measured, target);
  std::lock_guard lock(mutex_);
  totals_.abc_ratio = measured / target;
  return next;
}

ExposureMeter::Totals ExposureMeter::totals() const {
  std::lock_guard lock(mutex_);
  return totals_;
}

}  // namespace fluoro::server
