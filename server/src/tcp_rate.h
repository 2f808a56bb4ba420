// What a TCP connection's path delivers and what waits in it, by the kernel (tcp_rate.cpp), and
// what a stream lets wait there.
#pragma once

#include <cstddef>

namespace fluoro::server::net {

// What a stream's socket may hold unsent in the kernel (TCP_NOTSENT_LOWAT, net.h's
// bound_unsent). A frame's write then completes only when the frame has nearly left, so the next
// frame waits in LatestFrame, where a newer one replaces it, and not in a send buffer that holds
// seconds of frames on a slow link (Linux autotunes it to megabytes). 16 KiB: a tenth of a
// 5 Mbit/s link's 30 ms, and on loopback a wake-up per 16 KiB sent.
constexpr int kUnsentBytes = 16 * 1024;

struct Path {
  // kbit/s, from the kernel's latest rate sample (the one BBR uses); 0 when the kernel does not
  // say.
  double kbps = 0;
  // The sample was taken while the sender had too little to send (or since it last had, as at
  // a connection's start): the path carries at least kbps, which is then no measure of it.
  bool app_limited = false;
  // Bytes sent and not yet acknowledged (in flight, or in a shaper's queue on the way) and bytes
  // not yet sent: what a frame written now waits behind.
  std::size_t queued_bytes = 0;
  // How long the queue takes to drain at kbps (0 when kbps is not known); at most that when the
  // sample was app-limited.
  double queued_s() const { return kbps > 0 ? double(queued_bytes) * 8 / (kbps * 1000) : 0; }
};
Path path(int fd);

}  // namespace fluoro::server::net
