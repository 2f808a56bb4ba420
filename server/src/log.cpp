#include "log.h"

#include <atomic>
#include <chrono>
#include <cstdio>
#include <ctime>
#include <mutex>
#include <stdexcept>

#include <nlohmann/json.hpp>

namespace fluoro::server {
namespace {
std::atomic<int> g_level{int(LogLevel::info)};
std::atomic<int> g_format{int(LogFormat::text)};
std::mutex g_mutex;  // one line at a time from any thread
const char* const kLevelNames[] = {"error", "warn", "info", "debug"};

std::string milliseconds(double ms) {
  char b[32];
  std::snprintf(b, sizeof b, "%.3f", ms);
  return b;
}
}  // namespace

LogLevel log_level_from_string(const std::string& s) {
  if (s == "error") return LogLevel::error;
  if (s == "warn") return LogLevel::warn;
  if (s == "info") return LogLevel::info;
  if (s == "debug") return LogLevel::debug;
  throw std::invalid_argument("log-level must be error, warn, info or debug (got '" + s + "')");
}

LogFormat log_format_from_string(const std::string& s) {
  if (s == "text") return LogFormat::text;
  if (s == "json") return LogFormat::json;
  throw std::invalid_argument("log-format must be text or json (got '" + s + "')");
}

void set_log_level(LogLevel l) { g_level = int(l); }
void set_log_format(LogFormat f) { g_format = int(f); }
bool log_enabled(LogLevel l) { return int(l) <= g_level; }

std::string iso8601_utc(long long epoch_ms) {
  const std::time_t s = std::time_t(epoch_ms >= 0 ? epoch_ms / 1000 : (epoch_ms - 999) / 1000);
  const int ms = int(epoch_ms - (long long)(s)*1000);
  std::tm tm{};
  gmtime_r(&s, &tm);
  char b[64];  // room for any int the compiler imagines
  std::snprintf(b, sizeof b, "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", tm.tm_year + 1900,
                tm.tm_mon + 1, tm.tm_mday, tm.tm_hour, tm.tm_min, tm.tm_sec, ms);
  return b;
}

std::string format_log_line(LogFormat f, long long epoch_ms, LogLevel l, const std::string& event,
                            const std::string& message, const LogFields& x) {
  const std::string time = iso8601_utc(epoch_ms);
  if (f == LogFormat::json) {
    nlohmann::ordered_json j{
        {"time", time}, {"level", kLevelNames[int(l)]}, {"event", event}, {"message", message}};
    for (const auto& [k, v] : {std::pair{"session", &x.session},
                               {"request_id", &x.request_id},
                               {"remote", &x.remote},
                               {"method", &x.method},
                               {"path", &x.path}})
      if (!v->empty()) j[k] = *v;
    if (x.status != 0) j["status"] = x.status;
    if (x.duration_ms >= 0) j["duration_ms"] = std::stod(milliseconds(x.duration_ms));
    // Client bytes in a message are made printable where they enter; anything else that is not
    // UTF-8 is replaced (U+FFFD), never a thrown error in the logger.
    return j.dump(-1, ' ', false, nlohmann::ordered_json::error_handler_t::replace);
  }
  std::string out = time + " " + kLevelNames[int(l)] + " " + event + ": " + message;
  for (const auto& [k, v] :
       {std::pair{"session", &x.session}, {"request_id", &x.request_id}, {"remote", &x.remote}})
    if (!v->empty()) out += std::string(" ") + k + "=" + *v;
  if (x.status != 0) out += " status=" + std::to_string(x.status);
  if (x.duration_ms >= 0) out += " duration_ms=" + milliseconds(x.duration_ms);
  return out;
}

void log_line(LogLevel l, const std::string& event, const std::string& message,
              const LogFields& fields) {
  const auto now = std::chrono::system_clock::now();
  const long long ms =
      std::chrono::duration_cast<std::chrono::milliseconds>(now.time_since_epoch()).count();
  const std::string line =
      format_log_line(LogFormat(g_format.load()), ms, l, event, message, fields);
  std::lock_guard lock(g_mutex);
  std::fprintf(stderr, "%s\n", line.c_str());
  std::fflush(stderr);
}

}  // namespace fluoro::server
