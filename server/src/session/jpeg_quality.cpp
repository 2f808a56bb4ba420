#include "jpeg_quality.h"

#include <algorithm>
#include <cmath>

namespace fluoro::server {

int JpegQuality::quality(int spec_quality, Clock::time_point now) {
  std::lock_guard lock(mutex_);
  int q = spec_quality;
  for (auto it = caps_.begin(); it != caps_.end();) {
    Cap& c = it->second;
    if (now - c.cut > std::chrono::seconds(2) && now - c.raised >= std::chrono::seconds(1)) {
      c.quality += 5;
      c.raised = now;
    }
    if (c.quality >= spec_quality) {
      it = caps_.erase(it);
      continue;
    }
    q = std::min(q, c.quality);
    ++it;
  }
  return q;
}

void JpegQuality::encoded(int quality, std::size_t bytes, double fps) {
  std::lock_guard lock(mutex_);
  quality_ = quality;
  bytes_ = double(bytes);
  if (fps > 0) fps_ = fps;
}

void JpegQuality::congested(const void* viewer, double measured_kbps, Clock::time_point now) {
  std::lock_guard lock(mutex_);
  if (quality_ == 0) return;  // nothing encoded yet
  Cap& c = caps_[viewer];
  if (c.quality > 0 && now - c.cut < std::chrono::milliseconds(500)) return;  // one backlog, once
  const int from = c.quality > 0 ? std::min(c.quality, quality_) : quality_;
  // What the link carries a period, with a margin; JPEG's size falls by about half for each
  // 20 of quality in this range (a noisy 512² frame: 53 kB at 85, docs/BENCHMARKS.md).
  int step = 5;
  if (measured_kbps > 0 && bytes_ > 0) {
    const double fits = 0.85 * measured_kbps * 1000 / 8 / fps_;
    if (bytes_ > fits) step = std::clamp(int(std::lround(20 * std::log2(bytes_ / fits))), 5, 40);
  }
  c.quality = std::max(kMinQuality, from - step);
  c.cut = c.raised = now;
}

void JpegQuality::forget(const void* viewer) {
  std::lock_guard lock(mutex_);
  caps_.erase(viewer);
}

}  // namespace fluoro::server
