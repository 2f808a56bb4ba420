// A session's H.264 stream (docs/PROTOCOL.md, "h264"): one encoder that every WebSocket viewer
// of the session shares (they all take the session's format), fed the session's pictures
// strictly in frame order, and the key frames its viewers need. A decoder needs every frame
// since the last IDR, so a viewer that joins, asks (`keyframe`) or lost a frame to latest-wins
// waits for the next IDR (SessionStream) and asks for one here. Requests coalesce: at most one
// forced IDR every kMinKeyGap of a second, however many viewers or controls ask.
//
// The rate follows the slowest viewer's link: a viewer whose connection holds more than two
// periods of queue, or that lost a frame to latest-wins, says so (congested, with the rate the
// kernel measured its path to deliver; SessionStream), and the ceiling drops
// to 0.85 of that (without a measurement 0.7 of what it was; once a half second at most). Two
// seconds without a loss and it climbs back to the session's own ceiling: 3 % a second after a
// cut to a measured rate, 15 % after one without. The slow probe above a measured link keeps
// the lag down: each probe that finds the link's edge costs a backlog, and at 3 % a second it
// finds it about every 7 s, overshooting by a few per cent (15 % a second overshot a 1 Mbit/s
// link twice as often and by more). With a VBV of one frame no frame is then
// larger than the link carries in one period, so the viewer's frame rate holds; the others
// keep theirs too (they get the smaller frames, never fewer). One trainee a session, the
// usual case, makes this the per-viewer rate.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>

#include "fluoro/sim/video.h"

namespace fluoro::server {

class VideoStream {
 public:
  using Clock = std::chrono::steady_clock;
  static constexpr double kMinKeyGap = 0.25;  // seconds of frames between forced IDRs
  static constexpr int kMinKbps = 64;         // the lowest ceiling a congested link brings
  static constexpr double kProbe = 1.03;      // a second's climb above a measured link's rate
  static constexpr double kClimb = 1.15;      // and after a cut that measured nothing

  void want_key();  // any thread
  // Encoder threads: the session streams another format now; a later h264 frame starts a new
  // stream from an IDR.
  void stop();

  // Encoder threads: frame `number`'s picture (width x height grey levels) encoded and handed to
  // `send`, both under the stream's lock, so that access units leave in the order they were
  // encoded. False, and nothing encoded, when a later frame has been encoded already (its
  // encoder thread got there first; this one's picture would come after its successor).
  // `send` says whether any viewer took the unit; when none did, the next picture is an IDR
  // (a viewer may have missed it). It must not call back into this stream.
  // Throws what the encoder throws (the next picture is then an IDR).
  bool encode(std::uint64_t number, const std::uint8_t* grey, const sim::VideoOptions& o,
              const std::function<bool(const sim::H264Encoder::Unit&)>& send,
              Clock::time_point now = Clock::now());

  // Any thread: `viewer` is behind (its link is slower than the stream); measured_kbps is
  // what the kernel measured its path to deliver (0: not known).
  void congested(const void* viewer, double measured_kbps, Clock::time_point now = Clock::now());
  void forget(const void* viewer);  // it left

  std::uint64_t keys() const;  // IDRs made so far
  int max_kbps() const;        // the ceiling the last picture had (0: none yet)

 private:
  mutable std::mutex mutex_;  // a leaf but for `send`'s Viewers::deliver (Viewers' own leaf)
  std::unique_ptr<sim::H264Encoder> encoder_;
  std::uint64_t last_ = 0;       // the last frame number encoded
  std::uint64_t since_key_ = 0;  // pictures since the last IDR
  bool wanted_ = true;           // a key frame was asked for and not yet made
  bool lost_ = false;            // the last unit reached no viewer: the next must be an IDR
  std::uint64_t keys_ = 0;
  struct Limit {
    double kbps = 0;
    bool measured = false;  // the last cut came from the link's measured rate
    Clock::time_point cut, raised;
  };
  std::map<const void*, Limit> limits_;  // congested viewers
  int kbps_ = 0;                         // the ceiling applied last
};

}  // namespace fluoro::server
