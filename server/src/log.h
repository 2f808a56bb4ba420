// A leveled logger to stderr: one line per message, thread-safe. Text lines for a terminal
// ("2026-12-21T15:50:01.123Z info http_request: GET /v1 200 ... request_id=..."), or with
// --log-format json one JSON object per line for a log stack: time (ISO-8601 UTC), level,
// event, message, and the context fields a line has (session, request_id, remote, method,
// path, status, duration_ms).
#pragma once

#include <sstream>
#include <string>

namespace fluoro::server {

enum class LogLevel { error = 0, warn = 1, info = 2, debug = 3 };
enum class LogFormat { text, json };
LogLevel log_level_from_string(const std::string& s);    // throws std::invalid_argument
LogFormat log_format_from_string(const std::string& s);  // throws std::invalid_argument
void set_log_level(LogLevel l);
void set_log_format(LogFormat f);
bool log_enabled(LogLevel l);

// What a line is about, beyond its message; empty strings, status 0 and a negative duration are
// left out.
struct LogFields {
  std::string session, request_id, remote, method, path;
  int status = 0;
  double duration_ms = -1;
};
inline LogFields session_fields(std::string session) {
  LogFields f;
  f.session = std::move(session);
  return f;
}

// "2026-12-21T15:50:01.123Z" for a time in milliseconds since the epoch.
std::string iso8601_utc(long long epoch_ms);
// One line as it is written (no newline): the format's text or JSON object.
std::string format_log_line(LogFormat f, long long epoch_ms, LogLevel l, const std::string& event,
                            const std::string& message, const LogFields& fields);
void log_line(LogLevel l, const std::string& event, const std::string& message,
              const LogFields& fields = {});

// FLUORO_LOG(info, "volume " << id << " ready"): a line of event "log".
// FLUORO_EVENT(info, "session_created", fields, "...") names its event and context.
#define FLUORO_EVENT(level, event, fields, expr)                                                \
  do {                                                                                          \
    if (::fluoro::server::log_enabled(::fluoro::server::LogLevel::level)) {                     \
      std::ostringstream fluoro_log_os;                                                         \
      fluoro_log_os << expr; /* NOLINT(bugprone-macro-parentheses): a << chain */               \
      ::fluoro::server::log_line(::fluoro::server::LogLevel::level, event, fluoro_log_os.str(), \
                                 fields);                                                       \
    }                                                                                           \
  } while (0)
#define FLUORO_LOG(level, expr) FLUORO_EVENT(level, "log", {}, expr)

}  // namespace fluoro::server
