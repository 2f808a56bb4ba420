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

bool VideoStream::encode(std::uint64_t number, const std::uint8_t* grey, const sim::VideoOptions& o,
                         const std::function<void(const sim::H264Encoder::Unit&)>& send) {
  std::lock_guard lock(mutex_);
  if (number <= last_) return false;
  last_ = number;
  bool key = false;
  if (encoder_) {
    const sim::VideoOptions& was = encoder_->options();
    if (was.width != o.width || was.height != o.height || was.fps != o.fps ||
        was.max_kbps != o.max_kbps || was.crf != o.crf)
      encoder_.reset();  // a new size or rate: a new stream, from an IDR
  }
  if (!encoder_) {
    encoder_ = std::make_unique<sim::H264Encoder>(o);
    key = true;
  }
  const auto gap = std::uint64_t(std::max(1.0, std::ceil(kMinKeyGap * o.fps)));
  if (wanted_ && since_key_ >= gap) key = true;
  sim::H264Encoder::Unit u;
  try {
    u = encoder_->encode(grey, key);
  } catch (...) {
    encoder_.reset();  // whatever state it was left in: the next picture starts a new stream
    throw;
  }
  if (u.key) {
    since_key_ = 0;
    wanted_ = false;
    ++keys_;
  }
  ++since_key_;
  send(u);
  return true;
}

}  // namespace fluoro::server
