// The server's quality control (server/src/session/quality.h): the C-arm's stillness, each
// session's share of the render thread, one refine in bands at a time. No daemon, no GL.
#include <gtest/gtest.h>

#include "session/quality.h"
#include "session/scheduler.h"

namespace fluoro::server {
namespace {

using sim::SessionState;

// "Still" is still for three periods (issue 14, the lock-in): poses a little slower than the
// frame rate keep the session moving, so AdaptiveQuality never falls back to full quality
// between them; the first frame three periods after the last pose is still.
TEST(MotionHold, TheCArmIsStillOnlyAfterThreePeriodsWithoutAMove) {
  using namespace std::chrono_literals;
  MotionHold hold;
  const auto t0 = MotionHold::Clock::now();
  EXPECT_FALSE(hold.moving(false, t0, 20)) << "never moved: still";
  EXPECT_TRUE(hold.moving(true, t0, 20));
  // Ticks every 50 ms, poses every 55 ms: a tick with no new pose is still moving.
  int still = 0;
  for (int tick = 1; tick <= 120; ++tick) {
    const auto t = t0 + tick * 50ms;
    const bool pose_since_last_tick = (tick * 50) / 55 != ((tick - 1) * 50) / 55;
    still += !hold.moving(pose_since_last_tick, t, 20);
  }
  EXPECT_EQ(still, 0);
  // The poses stop at 6 s (the last at 5995 ms): moving at +100 ms, still from +150 ms on.
  const auto last = t0 + 5995ms;
  hold.moving(true, last, 20);
  EXPECT_TRUE(hold.moving(false, last + 100ms, 20));
  EXPECT_FALSE(hold.moving(false, last + 151ms, 20));
  // At 30 fps three periods are 100 ms.
  EXPECT_FALSE(hold.moving(false, last + 101ms, 30));
}

// Sessions on one render thread share its second (issue 14): a level that fits one session's
// period but not its share of the thread makes every session late.
TEST(SceneQuality, SessionsSharingTheRenderThreadShareItsSecond) {
  QualityMemory memory;
  SceneQuality q(&memory);
  SessionState s;
  s.fps = 30;
  const RenderSettings full;
  // Alone, a 10 ms frame fits the 26.7 ms budget (0.8 of the period): full quality.
  EXPECT_EQ(q.pick("phantom", s, full, true, 30), full);
  q.report(10);
  EXPECT_EQ(q.pick("phantom", s, full, true, 30), full);
  q.report(10);
  // Eight sessions at 30 fps: 3.3 ms each, so a cheaper level.
  const RenderSettings shared = q.pick("phantom", s, full, true, 240);
  EXPECT_FALSE(shared == full);
  EXPECT_GT(shared.rays_per_voxel + shared.step, 0.0);
  q.report(3);
  // The others gone: full quality again, its 10 ms known to fit.
  EXPECT_EQ(q.pick("phantom", s, full, true, 30), full);
  // A demand below the session's own rate (not yet renewed) is its own rate: a 30 ms frame is
  // over its 26.7 ms budget (an unbounded budget would keep it at full quality).
  SceneQuality alone(&memory);
  SessionState other = s;
  other.method = Method::slices;  // another scene: nothing learnt yet
  EXPECT_EQ(alone.pick("phantom", other, full, true, 0), full);
  alone.report(30);
  EXPECT_FALSE(alone.pick("phantom", other, full, true, 0) == full);
}

TEST(SceneQuality, TheDemandIsTheSumOfTheRatesRenewedInTheLastSecond) {
  using namespace std::chrono_literals;
  FrameDemand d;
  const auto t0 = FrameDemand::Clock::now();
  int a = 0, b = 0;
  EXPECT_EQ(d.fps(t0), 0.0);
  d.renew(&a, 30, t0);
  d.renew(&b, 20, t0);
  d.renew(&a, 25, t0 + 100ms);  // a session renews its own claim, never adds a second
  EXPECT_DOUBLE_EQ(d.fps(t0 + 200ms), 45.0);
  EXPECT_DOUBLE_EQ(d.fps(t0 + 1050ms), 25.0) << "b stopped renewing: stale after 1 s";
  EXPECT_DOUBLE_EQ(d.fps(t0 + 1200ms), 0.0);
  d.renew(&b, 20, t0 + 1300ms);
  EXPECT_DOUBLE_EQ(d.fps(t0 + 1300ms), 20.0);
}

// One full-quality frame in bands at a time, server-wide: the others wait (at their moving
// level) until the holder releases, or until it has held the slot past kRefineStale.
TEST(SceneQuality, OneSessionAtATimeRefinesInBands) {
  using namespace std::chrono_literals;
  FrameDemand d;
  const auto t0 = FrameDemand::Clock::now();
  int a = 0, b = 0, c = 0;
  EXPECT_TRUE(d.claim_refine(&a, t0));
  EXPECT_FALSE(d.claim_refine(&b, t0 + 10ms));
  EXPECT_TRUE(d.claim_refine(&a, t0 + 20ms)) << "the holder's next band";
  d.release_refine(&b);  // not b's: nothing changes
  EXPECT_FALSE(d.claim_refine(&c, t0 + 30ms));
  d.release_refine(&a);
  EXPECT_TRUE(d.claim_refine(&c, t0 + 40ms));
  EXPECT_FALSE(d.claim_refine(&b, t0 + 40ms + FrameDemand::kRefineStale - 1ms));
  EXPECT_TRUE(d.claim_refine(&b, t0 + 40ms + FrameDemand::kRefineStale)) << "c held it too long";
  EXPECT_FALSE(d.claim_refine(&c, t0 + 50ms + FrameDemand::kRefineStale));
}

// The refine slot is held by the frame that claimed it: moved with it, given back when it goes
// (drawn, dropped for a fresher plan, or failed), so no path can leave it held.
TEST(FrameScheduler, ARefineClaimIsGivenBackWhenItsFrameGoes) {
  auto demand = std::make_shared<FrameDemand>();
  QualityMemory memory;
  int x = 0, y = 0;
  FrameScheduler a(demand, &memory, &x), b(demand, &memory, &y);
  {
    RefineClaim claim = a.claim_refine();
    EXPECT_TRUE(claim);
    EXPECT_FALSE(b.claim_refine()) << "a holds it";
    RefineClaim moved = std::move(claim);
    EXPECT_FALSE(claim);  // NOLINT(bugprone-use-after-move): what a move leaves is the point
    EXPECT_TRUE(moved);
    EXPECT_FALSE(b.claim_refine());
  }
  EXPECT_TRUE(b.claim_refine()) << "the frame went, and the slot with it";
  RefineClaim held = a.claim_refine();
  held.release();
  EXPECT_FALSE(held);
  EXPECT_TRUE(b.claim_refine());
}

}  // namespace
}  // namespace fluoro::server
