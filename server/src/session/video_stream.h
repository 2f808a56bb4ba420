// A session's H.264 stream (docs/PROTOCOL.md, "h264"): one encoder that every WebSocket viewer
// of the session shares (they all take the session's format), fed the session's pictures
// strictly in frame order, and the key frames its viewers need. A decoder needs every frame
// since the last IDR, so a viewer that joins, asks (`keyframe`) or lost a frame to latest-wins
// waits for the next IDR (SessionStream) and asks for one here. Requests coalesce: at most one
// forced IDR every kMinKeyGap of a second, however many viewers or controls ask.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>

#include "fluoro/sim/video.h"

namespace fluoro::server {

class VideoStream {
 public:
  static constexpr double kMinKeyGap = 0.25;  // seconds of frames between forced IDRs

  void want_key();  // any thread
  // Encoder threads: the session streams another format now; a later h264 frame starts a new
  // stream from an IDR.
  void stop();

  // Encoder threads: frame `number`'s picture (width x height grey levels) encoded and handed to
  // `send`, both under the stream's lock, so that access units leave in the order they were
  // encoded. False, and nothing encoded, when a later frame has been encoded already (its
  // encoder thread got there first; this one's picture would come after its successor).
  // Throws what the encoder throws (the next picture is then an IDR).
  bool encode(std::uint64_t number, const std::uint8_t* grey, const sim::VideoOptions& o,
              const std::function<void(const sim::H264Encoder::Unit&)>& send);

  std::uint64_t keys() const;  // IDRs made so far

 private:
  mutable std::mutex mutex_;  // a leaf but for `send`'s Viewers::deliver (Viewers' own leaf)
  std::unique_ptr<sim::H264Encoder> encoder_;
  std::uint64_t last_ = 0;       // the last frame number encoded
  std::uint64_t since_key_ = 0;  // pictures since the last IDR
  bool wanted_ = true;           // a key frame was asked for and not yet made
  std::uint64_t keys_ = 0;
};

}  // namespace fluoro::server
