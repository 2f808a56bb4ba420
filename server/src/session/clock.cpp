#include "clock.h"

#include <boost/asio/post.hpp>

namespace fluoro::server {
namespace asio = boost::asio;

FrameClock::FrameClock(asio::io_context& ioc) : strand_(asio::make_strand(ioc)), timer_(strand_) {}

void FrameClock::start(Tick tick) {
  asio::post(strand_, [this, tick = std::move(tick)] {
    next_ = Clock::now();
    tick();
  });
}

std::uint64_t FrameClock::advance(double fps) {
  const auto now = Clock::now();
  const auto period =
      std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(1.0 / fps));
  next_ += period;
  if (next_ > now) return 0;
  const auto behind = (now - next_) / period + 1;
  next_ += behind * period;
  return std::uint64_t(behind);
}

void FrameClock::wait(Tick tick) {
  timer_.expires_at(std::chrono::time_point_cast<Clock::duration>(next_));
  timer_.async_wait([this, tick = std::move(tick)](boost::system::error_code ec) {
    if (ec == asio::error::operation_aborted) {
      if (stopped_) return;
      next_ = Clock::now();  // re-timed: tick from now at the new rate
    }
    tick();
  });
}

void FrameClock::retime(std::shared_ptr<const void> keep) {
  asio::post(strand_, [this, keep = std::move(keep)] { timer_.cancel(); });
}

void FrameClock::stop(std::shared_ptr<const void> keep) {
  stopped_ = true;
  retime(std::move(keep));
}

bool FrameClock::begin() {
  if (!in_flight_.exchange(true)) return true;
  missed_ = true;
  return false;
}

bool FrameClock::end() {
  if (missed_.exchange(false)) return true;
  in_flight_ = false;
  return false;
}

void FrameClock::fail() {
  missed_ = false;
  in_flight_ = false;
}

}  // namespace fluoro::server
