#include "video_stream.h"

#include <algorithm>
#include <cmath>

namespace fluoro::server {

void VideoStream::want_key() {
  std::lock_guard lock(mutex_);
  wanted_ = true;
}

void VideoStream::stop() {
  std::lock_guard lock(mutex_);
  encoder_.reset();
}

std::uint64_t VideoStream::keys() const {
  std::lock_guard lock(mutex_);
  return keys_;
}

int VideoStream::max_kbps() const {
  std::lock_guard lock(mutex_);
  return kbps_;
}

void VideoStream::congested(const void* viewer, double measured_kbps, Clock::time_point now) {
  std::lock_guard lock(mutex_);
  if (kbps_ == 0) return;  // nothing encoded yet
  Limit& l = limits_[viewer];
  if (l.kbps > 0 && now - l.cut < std::chrono::milliseconds(500)) return;  // one backlog, once
  const double current = l.kbps > 0 ? std::min(l.kbps, double(kbps_)) : double(kbps_);
  // Under a measured link's rate, and no further: a queue that outlives a cut is the backlog
  // from before it, draining (cutting 0.7 again then left a 1 Mbit/s link at 0.3 Mbit/s). With
  // nothing measured, a multiplicative step.
  const double next = measured_kbps > 0 ? std::min(current, 0.85 * measured_kbps) : 0.7 * current;
  l.kbps = std::max(double(kMinKbps), next);
  // Just under what the link carried: the climb back probes slowly above it.
  l.measured = measured_kbps > 0;
  l.cut = l.raised = now;
}

void VideoStream::forget(const void* viewer) {
  std::lock_guard lock(mutex_);
  limits_.erase(viewer);
}

bool VideoStream::encode(std::uint64_t number, const std::uint8_t* grey, const sim::VideoOptions& o,
                         const std::function<bool(const sim::H264Encoder::Unit&)>& send,
                         Clock::time_point now) {
  std::lock_guard lock(mutex_);
  if (number <= last_) return false;
  last_ = number;
  // The slowest congested viewer's ceiling, each climbing back after 2 s without a loss.
  const int own = sim::video_max_kbps(o);
  double ceiling = own;
  for (auto it = limits_.begin(); it != limits_.end();) {
    Limit& l = it->second;
    if (now - l.cut > std::chrono::seconds(2) && now - l.raised >= std::chrono::seconds(1)) {
      l.kbps *= l.measured ? kProbe : kClimb;
      l.raised = now;
    }
    if (l.kbps >= own) {
      it = limits_.erase(it);
      continue;
    }
    ceiling = std::min(ceiling, l.kbps);
    ++it;
  }
  bool key = false;
  if (encoder_) {
    // A new size, rate or quality: a new stream, from an IDR.
    if (!(encoder_->options() == o)) encoder_.reset();
  }
  if (!encoder_) {
    encoder_ = std::make_unique<sim::H264Encoder>(o);
    key = true;
  }
  const int kbps = int(std::lround(ceiling));
  if (encoder_->max_kbps() != kbps) encoder_->set_max_kbps(kbps);
  kbps_ = kbps;
  const auto gap = std::uint64_t(std::max(1.0, std::ceil(kMinKeyGap * o.fps)));
  if ((wanted_ && since_key_ >= gap) || lost_) key = true;
  sim::H264Encoder::Unit u;
  try {
    u = encoder_->encode(grey, key);
  } catch (...) {
    encoder_.reset();  // whatever state it was left in: the next picture starts a new stream
    throw;
  }
  if (u.key) {
    since_key_ = 0;
    wanted_ = lost_ = false;
    ++keys_;
  }
  ++since_key_;
  // Seen by no one (a later frame went out first): whoever watches lacks this picture, and the
  // next one refers to it, so the next is an IDR whatever the gap.
  if (!send(u)) lost_ = true;
  return true;
}

}  // namespace fluoro::server
