#include "files.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <stdexcept>

namespace fluoro::server {

void write_whole(const std::string& path, const std::string& bytes) {
  const std::string part = path + ".tmp";
  const int fd = ::open(part.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_NOFOLLOW | O_CLOEXEC, 0600);
  if (fd < 0) throw std::runtime_error(part + ": " + std::strerror(errno));
  const char* p = bytes.data();
  std::size_t n = bytes.size();
  while (n > 0) {
    const ssize_t w = ::write(fd, p, n);
    if (w < 0 && errno == EINTR) continue;
    if (w <= 0) {
      const int e = w < 0 ? errno : ENOSPC;
      ::close(fd);
      ::unlink(part.c_str());
      throw std::runtime_error(part + ": " + std::strerror(e));
    }
    p += w;
    n -= std::size_t(w);
  }
  if (::fsync(fd) != 0) {
    const int e = errno;
    ::close(fd);
    ::unlink(part.c_str());
    throw std::runtime_error(part + ": " + std::strerror(e));
  }
  ::close(fd);
  if (::rename(part.c_str(), path.c_str()) != 0) {
    const int e = errno;
    ::unlink(part.c_str());
    throw std::runtime_error(path + ": " + std::strerror(e));
  }
}

}  // namespace fluoro::server
