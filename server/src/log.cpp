#include "log.h"

#include <atomic>
#include <chrono>
#include <cstdio>
#include <mutex>
#include <stdexcept>

namespace fluoro::server {
namespace {
std::atomic<int> g_level{int(LogLevel::info)};
std::mutex g_mutex;  // one line at a time from any thread
}  // namespace

LogLevel log_level_from_string(const std::string& s) {
  if (s == "error") return LogLevel::error;
  if (s == "warn") return LogLevel::warn;
  if (s == "info") return LogLevel::info;
  if (s == "debug") return LogLevel::debug;
  throw std::invalid_argument("log-level must be error, warn, info or debug (got '" + s + "')");
}

void set_log_level(LogLevel l) { g_level = int(l); }
bool log_enabled(LogLevel l) { return int(l) <= g_level; }

void log_line(LogLevel l, const std::string& message) {
  static const char* names[] = {"error", "warn", "info", "debug"};
  const auto now = std::chrono::system_clock::now();
  const auto ms =
      std::chrono::duration_cast<std::chrono::milliseconds>(now.time_since_epoch()).count();
  std::lock_guard lock(g_mutex);
  std::fprintf(stderr, "fluorod %lld.%03lld %s: %s\n", (long long)(ms / 1000),
               (long long)(ms % 1000), names[int(l)], message.c_str());
  std::fflush(stderr);
}

}  // namespace fluoro::server
