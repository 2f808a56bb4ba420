// A session's JPEG quality under a congested link (session/jpeg_quality.h) without a daemon:
// a loss caps it by the ratio of the last frame to what the link carries a period, once a half
// second at most; it climbs back 5 a second after 2 s without a loss; the slowest viewer's cap
// holds until it leaves.
#include <gtest/gtest.h>

#include "session/jpeg_quality.h"

namespace fluoro::server {
namespace {

using namespace std::chrono_literals;
using Clock = JpegQuality::Clock;

TEST(JpegQuality, ALossCapsTheQualityByWhatTheLinkCarriesAndItClimbsBack) {
  JpegQuality j;
  const Clock::time_point t0{};
  int a = 0;
  EXPECT_EQ(j.quality(85, t0), 85);
  j.congested(&a, 5000, t0);  // nothing encoded yet: nothing to scale
  EXPECT_EQ(j.quality(85, t0), 85);
  // 50 kB frames at 30 fps through a link whose writes carried 5 Mbit/s: 17.7 kB fit a period,
  // 2.8 times less, so 20 log2(2.8) = 30 off.
  j.encoded(85, 50000, 30);
  j.congested(&a, 5000, t0);
  EXPECT_EQ(j.quality(85, t0), 55);
  j.encoded(55, 25000, 30);
  j.congested(&a, 5000, t0 + 300ms);  // the same backlog: once
  EXPECT_EQ(j.quality(85, t0 + 300ms), 55);
  j.congested(&a, 5000, t0 + 600ms);  // 25 kB against 17.7: 10 off
  EXPECT_EQ(j.quality(85, t0 + 600ms), 45);
  // A loss with the frame already small enough (jitter): 5 off.
  j.encoded(45, 15000, 30);
  j.congested(&a, 5000, t0 + 1200ms);
  EXPECT_EQ(j.quality(85, t0 + 1200ms), 40);
  // Two seconds without a loss, then 5 a second back to the spec's.
  EXPECT_EQ(j.quality(85, t0 + 3100ms), 40);
  EXPECT_EQ(j.quality(85, t0 + 3300ms), 45);
  EXPECT_EQ(j.quality(85, t0 + 3800ms), 45);
  int q = 0;
  for (int s = 4; s <= 14; ++s) q = j.quality(85, t0 + std::chrono::milliseconds(s * 1000 + 300));
  EXPECT_EQ(q, 85);
  // A spec that asks for less than a cap gets what it asks for.
  j.congested(&a, 5000, t0 + 20s);
  EXPECT_EQ(j.quality(30, t0 + 20s), 30);
}

TEST(JpegQuality, TheSlowestViewerCapsUntilItLeavesAndTheFloorHolds) {
  JpegQuality j;
  const Clock::time_point t0{};
  int fast = 0, slow = 0;
  j.encoded(85, 50000, 30);
  j.congested(&fast, 8000, t0);  // 28 kB fit: 16 off
  j.congested(&slow, 10, t0);    // 10 kbit/s: 40 off at most a loss
  EXPECT_EQ(j.quality(85, t0), 45);
  j.congested(&slow, 10, t0 + 600ms);  // then the floor
  EXPECT_EQ(j.quality(85, t0 + 600ms), JpegQuality::kMinQuality);
  j.forget(&slow);
  EXPECT_EQ(j.quality(85, t0), 69);
  j.forget(&fast);
  EXPECT_EQ(j.quality(85, t0), 85);
}

}  // namespace
}  // namespace fluoro::server
