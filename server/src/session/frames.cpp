#include "frames.h"

#include <algorithm>

#include "beams.h"

namespace fluoro::server {

std::shared_ptr<const StillFrame> StillCache::find(const FrameKey& k) const {
  std::lock_guard lock(mutex_);
  return last_ && last_->key == k ? last_ : nullptr;
}

void StillCache::keep(std::shared_ptr<const StillFrame> f) {
  std::lock_guard lock(mutex_);
  last_ = std::move(f);
}

Image develop(Image p, const SessionState& s, double n0, double spr, std::uint64_t number,
              EncodeOptions& o) {
  Acquisition a;
  a.collimation = s.collimation;
  a.scatter.spr = spr;
  a.noise = s.noise;
  a.photons_per_pixel = n0;
  a.detector.psf_sigma_px = s.blur_px;
  if (a.any())
    p = acquire(p, a, s.detector.width_mm / s.detector.cols, number * 0x9E3779B97F4A7C15ull);
  if (s.collimation.any()) {
    const auto w = field_window(p, s.collimation);
    o.window_lo = w[0];
    o.window_hi = w[1];
  }
  return p;
}

double central_transmission(const SessionState& s, const Image& line_integral) {
  return central_signal(line_integral, 1.0, s.collimation);
}

ScatterEstimate frame_scatter(const SessionState& s, double transmission) {
  if (s.scatter_spr > 0) return {0.0, 0.0, s.scatter_spr};
  if (!s.scatter) return {};
  AntiScatterGrid g;
  g.present = s.grid;
  const double t = std::clamp(transmission, 1e-12, 1.0);
  const double field_mm2 = s.detector.width_mm * s.detector.height_mm * s.collimation.open_share();
  // The thickness through the beam the frame was rendered with: one bin at the mean energy
  // in the effective-energy mode.
  const auto beam = spectrum(s.tube);
  const Spectrum& through =
      s.tube.polychromatic ? *beam : Spectrum::monochromatic(beam->mean_kev());
  return estimate_scatter(water_equivalent_mm(through, t), field_mm2, g);
}

}  // namespace fluoro::server
