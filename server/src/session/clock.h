// A session's frame clock: ticks on a fixed grid from a steady clock, on the session's strand,
// and the one frame it may have in flight. A tick that finds the previous frame still queued or
// rendering is skipped, never queued; ticks already past are skipped, not caught up.
// Threads: the grid (next_, the timer) is the strand's alone; the in-flight flags are atomics
// shared by the strand (begin) and the render thread (end, fail); stop and retime come from
// any thread and reach the timer through the strand.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>

#include <boost/asio/io_context.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/strand.hpp>

namespace fluoro::server {

class FrameClock {
 public:
  using Clock = std::chrono::steady_clock;
  using Tick = std::function<void()>;
  explicit FrameClock(boost::asio::io_context& ioc);

  // The first tick, now, on the strand. `tick` must hold the clock's owner alive.
  void start(Tick tick);
  // Strand: moves the grid one period at `fps` past the last tick; returns the ticks skipped
  // because they are past already.
  std::uint64_t advance(double fps);
  // Strand: `tick` runs at the next grid point, or at once from now after a retime().
  void wait(Tick tick);
  // Any thread: the rate changed (the wait ends, the grid restarts now); no more ticks. `keep`
  // holds the clock's owner until the strand has run it.
  void retime(std::shared_ptr<const void> keep);
  void stop(std::shared_ptr<const void> keep);
  bool stopped() const { return stopped_; }

  // A tick wants a frame: false when one is in flight (the tick is missed, and the frame in
  // flight is followed at once by another).
  bool begin();
  // The render thread, a frame rendered: true when a tick was missed meanwhile; then the next
  // frame is queued now (one job each: every session behind gets the same share). Otherwise
  // nothing is in flight and the next tick may queue a render while this one is encoded.
  bool end();
  void fail();  // a render failed: nothing in flight

 private:
  boost::asio::strand<boost::asio::io_context::executor_type> strand_;
  boost::asio::steady_timer timer_;
  Clock::time_point next_;  // strand only
  std::atomic<bool> stopped_{false};
  std::atomic<bool> in_flight_{false};
  std::atomic<bool> missed_{false};
};

}  // namespace fluoro::server
