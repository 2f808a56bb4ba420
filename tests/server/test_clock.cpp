// A session's frame clock (server/src/session/clock.h): one frame in flight at most, a missed
// tick followed at once by another frame, ticks already past skipped (never caught up), and no
// tick after stop(). On a real io_context; the waits are generous (a shared machine), and what
// is asserted is counted, not timed.
#include <gtest/gtest.h>

#include <atomic>
#include <thread>

#include <boost/asio/executor_work_guard.hpp>
#include <boost/asio/io_context.hpp>

#include "session/clock.h"

namespace fluoro::server {
namespace {

using namespace std::chrono_literals;

TEST(FrameClock, OneFrameInFlightAndAMissedTickIsFollowedAtOnce) {
  boost::asio::io_context ioc;
  FrameClock c(ioc);
  EXPECT_TRUE(c.begin());
  EXPECT_FALSE(c.begin()) << "a frame in flight: the tick is missed";
  EXPECT_FALSE(c.begin());
  EXPECT_TRUE(c.end()) << "a tick was missed: the next frame is queued now, still in flight";
  EXPECT_FALSE(c.begin());
  EXPECT_TRUE(c.end());
  EXPECT_FALSE(c.end()) << "nothing missed since: nothing in flight";
  EXPECT_TRUE(c.begin());
  c.fail();  // a failed render leaves nothing in flight and forgets the missed tick
  EXPECT_TRUE(c.begin());
  EXPECT_FALSE(c.end());
}

TEST(FrameClock, TicksAlreadyPastAreSkippedNotCaughtUp) {
  boost::asio::io_context ioc;
  FrameClock c(ioc);
  std::atomic<int> ticks{0};
  c.start([&] { ++ticks; });
  ioc.run();  // the first tick, at once: the grid starts now
  ioc.restart();
  ASSERT_EQ(ticks, 1);
  EXPECT_EQ(c.advance(10), 0u) << "the next grid point is 100 ms ahead";
  std::this_thread::sleep_for(450ms);
  // 100 ms on from the grid point 100 ms ahead of the first tick: at least four are past.
  EXPECT_GE(c.advance(10), 3u);
  EXPECT_EQ(c.advance(10), 0u) << "the grid is ahead of now again: none owed";
}

TEST(FrameClock, NoTickAfterStopAndARetimeTicksAtOnce) {
  boost::asio::io_context ioc;
  auto work = boost::asio::make_work_guard(ioc);
  std::thread io([&] { ioc.run(); });
  FrameClock c(ioc);
  std::atomic<int> ticks{0};
  std::function<void()> tick = [&] {
    ++ticks;
    c.advance(0.5);  // one every 2 s: only a retime brings the next one soon
    c.wait(tick);
  };
  c.start(tick);
  for (int k = 0; k < 200 && ticks < 1; ++k) std::this_thread::sleep_for(10ms);
  ASSERT_EQ(ticks, 1);
  auto keep = std::make_shared<int>(0);
  c.retime(keep);
  for (int k = 0; k < 150 && ticks < 2; ++k) std::this_thread::sleep_for(10ms);
  EXPECT_EQ(ticks, 2) << "a retime ends the wait: the grid restarts now";
  c.stop(keep);
  EXPECT_TRUE(c.stopped());
  const int at_stop = ticks;
  std::this_thread::sleep_for(300ms);
  EXPECT_EQ(ticks, at_stop) << "stopped: no more ticks";
  work.reset();
  ioc.stop();
  io.join();
}

}  // namespace
}  // namespace fluoro::server
