// The kernel's view of a connection's path (tcp_rate.h) on a real loopback TCP connection: what
// waits in it while the reader does not read, and a delivery rate once it has.
#include <gtest/gtest.h>

#include <array>
#include <chrono>
#include <thread>
#include <vector>

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include "tcp_rate.h"

namespace fluoro::server::net {
namespace {

struct Fd {
  int fd = -1;
  explicit Fd(int f) : fd(f) {}
  Fd(const Fd&) = delete;
  Fd& operator=(const Fd&) = delete;
  ~Fd() {
    if (fd >= 0) ::close(fd);
  }
};

TEST(TcpRate, TheQueueIsWhatTheReaderHasNotTakenAndTheRateIsMeasured) {
  Fd listener(::socket(AF_INET, SOCK_STREAM, 0));
  ASSERT_GE(listener.fd, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ASSERT_EQ(::bind(listener.fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr), 0);
  ASSERT_EQ(::listen(listener.fd, 1), 0);
  socklen_t len = sizeof addr;
  ASSERT_EQ(::getsockname(listener.fd, reinterpret_cast<sockaddr*>(&addr), &len), 0);
  Fd client(::socket(AF_INET, SOCK_STREAM, 0));
  const int small = 64 * 1024;  // the reader's window: what it does not read waits at the sender
  ASSERT_EQ(::setsockopt(client.fd, SOL_SOCKET, SO_RCVBUF, &small, sizeof small), 0);
  ASSERT_EQ(::connect(client.fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr), 0);
  Fd server(::accept(listener.fd, nullptr, nullptr));
  ASSERT_GE(server.fd, 0);

  const Path idle = path(server.fd);
  EXPECT_EQ(idle.queued_bytes, 0u);
  EXPECT_EQ(idle.queued_s(), 0.0);

  // 1 MB written, nothing read: most of it waits in the sender's queue.
  const std::vector<char> data(1 << 20, 'x');
  std::size_t written = 0;
  ASSERT_EQ(::fcntl(server.fd, F_SETFL, O_NONBLOCK), 0);
  while (written < data.size()) {
    const ssize_t n = ::write(server.fd, data.data() + written, data.size() - written);
    if (n <= 0) break;
    written += std::size_t(n);
  }
  ASSERT_GT(written, 0u);
  const Path full = path(server.fd);
  EXPECT_GT(full.queued_bytes, 0u) << "written " << written;
  EXPECT_LE(full.queued_bytes, written);

  // Read it all: the queue empties, and the kernel has measured the path.
  std::array<char, 65536> buf{};
  std::size_t got = 0;
  while (got < written) {
    const ssize_t n = ::read(client.fd, buf.data(), buf.size());
    ASSERT_GT(n, 0);
    got += std::size_t(n);
  }
  Path drained = path(server.fd);
  for (int k = 0; k < 100 && drained.queued_bytes > 0; ++k) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
    drained = path(server.fd);
  }
  EXPECT_EQ(drained.queued_bytes, 0u);
  EXPECT_GT(drained.kbps, 1000.0) << "loopback delivers more than 1 Mbit/s";
}

TEST(TcpRate, NotASocketSaysNothing) {
  const Path p = path(-1);
  EXPECT_EQ(p.kbps, 0.0);
  EXPECT_EQ(p.queued_bytes, 0u);
  EXPECT_EQ(p.queued_s(), 0.0);
}

}  // namespace
}  // namespace fluoro::server::net
