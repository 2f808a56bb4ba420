// A minimal leveled logger to stderr (one line per message, thread-safe).
#pragma once

#include <sstream>
#include <string>

namespace fluoro::server {

enum class LogLevel { error = 0, warn = 1, info = 2, debug = 3 };
LogLevel log_level_from_string(const std::string& s);  // throws std::invalid_argument
void set_log_level(LogLevel l);
bool log_enabled(LogLevel l);
void log_line(LogLevel l, const std::string& message);

#define FLUORO_LOG(level, expr)                                                           \
  do {                                                                                    \
    if (::fluoro::server::log_enabled(::fluoro::server::LogLevel::level)) {               \
      std::ostringstream fluoro_log_os;                                                   \
      fluoro_log_os << expr; /* NOLINT(bugprone-macro-parentheses): a << chain */         \
      ::fluoro::server::log_line(::fluoro::server::LogLevel::level, fluoro_log_os.str()); \
    }                                                                                     \
  } while (0)

}  // namespace fluoro::server
