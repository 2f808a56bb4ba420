// The kernel's view of a TCP connection's path: its delivery rate (TCP_INFO: Linux's rate
// sampler, bytes acknowledged over the time they took, per ACK) and what is queued (SIOCOUTQ). Its
// own file: <linux/tcp.h> has the fields and glibc's <netinet/tcp.h>, which Asio includes, does
// not, and the two cannot meet in one translation unit.
#include <cstddef>

#include <linux/sockios.h>
#include <linux/tcp.h>
#include <netinet/in.h>
#include <sys/ioctl.h>
#include <sys/socket.h>

#include "tcp_rate.h"

namespace fluoro::server::net {

Path path(int fd) {
  struct tcp_info info {};
  socklen_t size = sizeof info;
  Path p;
  if (::getsockopt(fd, IPPROTO_TCP, TCP_INFO, &info, &size) != 0) return p;
  // An older kernel fills less of the struct: the fields are there only if size covers them.
  if (size < offsetof(struct tcp_info, tcpi_delivery_rate) + sizeof info.tcpi_delivery_rate)
    return p;
  // Everything written and not yet acknowledged, unsent or in flight, in bytes (tcpi_unacked
  // counts segments, which on loopback are up to 64 KiB each).
  int outq = 0;
  if (::ioctl(fd, SIOCOUTQ, &outq) == 0 && outq > 0) p.queued_bytes = std::size_t(outq);
  p.kbps = double(info.tcpi_delivery_rate) * 8 / 1000;
  p.app_limited = info.tcpi_delivery_rate_app_limited != 0;
  return p;
}

}  // namespace fluoro::server::net
