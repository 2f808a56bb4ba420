// A session's H.264 stream (session/video_stream.h) without a daemon: its pictures in frame
// order, and key frames when asked, at most one a kMinKeyGap however often.
#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <vector>

#include "session/video_stream.h"

namespace fluoro::server {
namespace {

// What the stream handed its viewers: each unit's key flag and size. callback(taken) is the
// `send` VideoStream::encode calls; taken false: no viewer took the unit.
struct Sent {
  std::vector<bool> keys;
  std::vector<std::size_t> sizes;
  std::function<bool(const sim::H264Encoder::Unit&)> callback(bool taken = true) {
    return [this, taken](const sim::H264Encoder::Unit& u) {
      keys.push_back(u.key);
      sizes.push_back(u.bytes.size());
      return taken;
    };
  }
};

sim::VideoOptions options(int size = 64, double fps = 20) {
  sim::VideoOptions o;
  o.width = o.height = size;
  o.fps = fps;
  return o;
}

TEST(VideoStream, StartsWithAnIdrAndMakesOneWhenAsked) {
  VideoStream v;
  std::vector<std::uint8_t> grey(64 * 64, 100);
  Sent sent;
  const auto send = sent.callback();
  for (std::uint64_t n = 1; n <= 10; ++n) EXPECT_TRUE(v.encode(n, grey.data(), options(), send));
  EXPECT_TRUE(sent.keys[0]);
  for (std::size_t k = 1; k < 10; ++k) EXPECT_FALSE(sent.keys[k]) << k;
  v.want_key();
  EXPECT_TRUE(v.encode(11, grey.data(), options(), send));
  EXPECT_TRUE(sent.keys.back());
  EXPECT_EQ(v.keys(), 2u);
}

// Two encoder threads: frame 5 reaching the stream after 6 is not encoded (6 went out first).
TEST(VideoStream, AFrameBehindOneEncodedAlreadyIsNotEncoded) {
  VideoStream v;
  std::vector<std::uint8_t> grey(64 * 64, 100);
  Sent sent;
  const auto send = sent.callback();
  EXPECT_TRUE(v.encode(6, grey.data(), options(), send));
  EXPECT_FALSE(v.encode(5, grey.data(), options(), send));
  EXPECT_FALSE(v.encode(6, grey.data(), options(), send));
  EXPECT_TRUE(v.encode(7, grey.data(), options(), send));
  EXPECT_EQ(sent.keys.size(), 2u);
}

// A flood of requests (a `keyframe` control each frame, viewers dropping frames) coalesces: at
// 20 fps, at most one IDR every ceil(0.25 * 20) = 5 frames.
TEST(VideoStream, AFloodOfRequestsMakesAtMostOneIdrAQuarterSecond) {
  VideoStream v;
  std::vector<std::uint8_t> grey(64 * 64, 100);
  Sent sent;
  const auto send = sent.callback();
  for (std::uint64_t n = 1; n <= 100; ++n) {
    v.want_key();
    v.want_key();
    ASSERT_TRUE(v.encode(n, grey.data(), options(), send));
  }
  int keys = 0;
  for (std::size_t k = 0; k < sent.keys.size(); ++k)
    if (sent.keys[k]) {
      ++keys;
      EXPECT_EQ(k % 5, 0u) << "an IDR " << k << " frames in";
    }
  EXPECT_EQ(keys, 20);
}

// A new size or rate is a new stream: it starts from an IDR at once.
TEST(VideoStream, ANewSizeStartsANewStreamFromAnIdr) {
  VideoStream v;
  std::vector<std::uint8_t> grey(96 * 96, 100);
  Sent sent;
  const auto send = sent.callback();
  EXPECT_TRUE(v.encode(1, grey.data(), options(64), send));
  EXPECT_TRUE(v.encode(2, grey.data(), options(64), send));
  EXPECT_TRUE(v.encode(3, grey.data(), options(96), send));
  EXPECT_TRUE(v.encode(4, grey.data(), options(96, 30), send));
  EXPECT_EQ(sent.keys, (std::vector<bool>{true, false, true, true}));
  // A unit no viewer took (a later frame went out first): the next is an IDR.
  EXPECT_TRUE(v.encode(5, grey.data(), options(96, 30), sent.callback(false)));
  EXPECT_TRUE(v.encode(6, grey.data(), options(96, 30), send));
  EXPECT_EQ(sent.keys, (std::vector<bool>{true, false, true, true, false, true}));
  v.stop();  // frames in another format between: the next h264 frame is an IDR
  EXPECT_TRUE(v.encode(7, grey.data(), options(96, 30), send));
  EXPECT_TRUE(sent.keys.back());
}

// A congested viewer brings the ceiling down to what its link carried, at once and in the same
// stream (no IDR); two seconds without a loss and it climbs back, 3 % a second above a measured
// link.
TEST(VideoStream, ACongestedViewerLowersTheCeilingUntilItsLinkKeepsUp) {
  VideoStream v;
  sim::VideoOptions o = options(256, 20);
  o.max_kbps = 4000;  // 25 kB a frame
  std::vector<std::uint8_t> noise(256 * 256);
  std::uint32_t x = 3;
  Sent sent;
  const auto send = sent.callback();
  const std::vector<std::size_t>& sizes = sent.sizes;
  const std::vector<bool>& keys = sent.keys;
  auto t = VideoStream::Clock::time_point{} + std::chrono::hours(1);
  std::uint64_t n = 0;
  auto frames = [&](int count) {
    for (int k = 0; k < count; ++k) {
      for (auto& p : noise) p = std::uint8_t((x = x * 1664525u + 1013904223u) >> 24);
      t += std::chrono::milliseconds(50);
      ASSERT_TRUE(v.encode(++n, noise.data(), o, send, t));
    }
  };
  frames(5);
  EXPECT_EQ(v.max_kbps(), 4000);
  EXPECT_GT(sizes.back(), 15000u) << "pure noise fills the ceiling";
  const int viewer = 0;
  v.congested(&viewer, 800, t);  // its link carried 800 kbit/s
  frames(5);
  EXPECT_EQ(v.max_kbps(), 680);  // 0.85 of what it carried
  for (std::size_t k = 6; k < sizes.size(); ++k) {
    EXPECT_LT(sizes[k], 680 * 1000 / 8 / 20 * 3 / 2) << "frame " << k + 1;
    EXPECT_FALSE(keys[k]) << "a new ceiling is no new stream";
  }
  v.congested(&viewer, 0, t);  // the same backlog, again at once: counted once
  EXPECT_EQ(v.max_kbps(), 680);
  frames(34);  // 1.95 s since the cut
  EXPECT_EQ(v.max_kbps(), 680) << "held for 2 s";
  frames(100);  // 5 s more: a probe a second, 3 % each, slowly past what the link carried
  EXPECT_GE(v.max_kbps(), int(680 * std::pow(VideoStream::kProbe, 4)));
  EXPECT_LE(v.max_kbps(), int(680 * std::pow(VideoStream::kProbe, 6)) + 1);
  EXPECT_LT(v.max_kbps(), 800);
  // A cut without a measurement (0.7 of the ceiling) climbs back quickly: nothing says where
  // the link's edge is.
  const int other = 0;
  v.forget(&viewer);
  frames(1);
  v.congested(&other, 0, t);
  frames(1);
  EXPECT_EQ(v.max_kbps(), 2800);
  frames(40 + 20 * 3);  // 2 s held, then 3 climbs of 15 %
  EXPECT_GE(v.max_kbps(), int(2800 * std::pow(VideoStream::kClimb, 2)));
  v.forget(&other);
  frames(1);
  EXPECT_EQ(v.max_kbps(), 4000);
}

}  // namespace
}  // namespace fluoro::server
