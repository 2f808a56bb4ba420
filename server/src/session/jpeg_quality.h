// A session's JPEG quality under a congested link (issue 29, item 4): JPEG's counterpart of the
// h264 ceiling (video_stream.h). Every viewer of a session takes the same JPEG payload, so a
// viewer whose link is slower than the stream (its connection's queue is two periods long, or
// it lost a frame to latest-wins) caps the quality until the frames fit what its path
// delivers; two seconds without a loss and its cap climbs
// back, 5 a second, to the spec's. The others keep their frame rate and get the smaller frames.
// One trainee a session, the usual case, makes this the per-viewer quality.
#pragma once

#include <chrono>
#include <cstddef>
#include <map>
#include <mutex>

namespace fluoro::server {

class JpegQuality {
 public:
  using Clock = std::chrono::steady_clock;
  static constexpr int kMinQuality = 20;  // below it the frame is blocks, not an image

  // Render thread: the quality the next frame is encoded at: the spec's, or a congested
  // viewer's cap below it.
  int quality(int spec_quality, Clock::time_point now = Clock::now());
  // Encoder threads: a frame of `bytes` went out at `quality`, `fps` frames a second.
  void encoded(int quality, std::size_t bytes, double fps);
  // Any thread: `viewer` is behind; measured_kbps is what the kernel measured its path to
  // deliver (0: not known). Its cap drops by the ratio of the last frame to what the link carries a
  // period.
  void congested(const void* viewer, double measured_kbps, Clock::time_point now = Clock::now());
  void forget(const void* viewer);  // it left

 private:
  std::mutex mutex_;  // a leaf
  int quality_ = 0;   // of the last frame encoded (0: none yet)
  double bytes_ = 0, fps_ = 30;
  struct Cap {
    int quality = 0;
    Clock::time_point cut, raised;
  };
  std::map<const void*, Cap> caps_;  // congested viewers
};

}  // namespace fluoro::server
