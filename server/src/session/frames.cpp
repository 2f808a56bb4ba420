#include "frames.h"

namespace fluoro::server {

std::shared_ptr<const StillFrame> StillCache::find(const FrameKey& k) const {
  std::lock_guard lock(mutex_);
  return last_ && last_->key == k ? last_ : nullptr;
}

void StillCache::keep(std::shared_ptr<const StillFrame> f) {
  std::lock_guard lock(mutex_);
  last_ = std::move(f);
}

Image develop(Image p, const SessionState& s, double n0, std::uint64_t number, EncodeOptions& o) {
  Acquisition a;
  a.collimation = s.collimation;
  a.scatter.spr = s.scatter_spr;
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

}  // namespace fluoro::server
