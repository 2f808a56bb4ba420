// $FLUORO_WIRE_LOG=FILE: every HTTP answer, event and frame header this process's clients
// receive, appended to FILE as one JSON object a line (docs/PROTOCOL.md, "Wire log"): for
// debugging an integration, and for the conformance test that checks what the end-to-end tests
// provoked against docs/openapi.yaml and docs/asyncapi.yaml.
#include <cctype>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <mutex>

#include <nlohmann/json.hpp>

#include "client_transport.h"

namespace fluoro::protocol::detail {
namespace {

using nlohmann::json;

class WireLog {
 public:
  static WireLog& get() {
    static WireLog w;
    return w;
  }
  bool on() const { return file_ != nullptr; }
  void write(const json& j) {
    const std::string line = j.dump(-1, ' ', false, json::error_handler_t::replace) + "\n";
    std::lock_guard lock(mutex_);
    std::fwrite(line.data(), 1, line.size(), file_.get());
    std::fflush(file_.get());
  }

 private:
  WireLog() {
    const char* path = std::getenv("FLUORO_WIRE_LOG");
    if (path && *path) file_.reset(std::fopen(path, "a"));
  }
  struct Close {
    void operator()(std::FILE* f) const { std::fclose(f); }
  };
  std::unique_ptr<std::FILE, Close> file_;
  std::mutex mutex_;
};

}  // namespace

void wire_http(const std::string& method, const std::string& target, const HttpReply& r) {
  if (!WireLog::get().on()) return;
  json headers = json::object();
  for (const auto& [k, v] : r.headers) {
    std::string name = k;
    for (char& c : name) c = char(std::tolower(static_cast<unsigned char>(c)));
    headers[name] = v;
  }
  json j{{"kind", "http"},
         {"method", method},
         {"target", target},
         {"status", r.status},
         {"content_type", r.content_type},
         {"headers", headers}};
  const bool text =
      r.content_type.rfind("application/json", 0) == 0 || r.content_type.rfind("text/", 0) == 0;
  if (text)
    j["body"] = r.body;
  else
    j["body_bytes"] = r.body.size();
  WireLog::get().write(j);
}

void wire_event(const std::string& session, const std::string& text) {
  if (WireLog::get().on())
    WireLog::get().write({{"kind", "event"}, {"session", session}, {"text", text}});
}

void wire_frame(const std::string& session, const FrameHeader& h, std::size_t bytes) {
  if (!WireLog::get().on()) return;
  WireLog::get().write({{"kind", "frame"},
                        {"session", session},
                        {"bytes", bytes},
                        {"header",
                         {{"version", h.version},
                          {"format", to_string(h.format)},
                          {"frame", h.frame},
                          {"capture_us", h.capture_us},
                          {"last_seq", h.last_seq},
                          {"render_us", h.render_us},
                          {"encode_us", h.encode_us},
                          {"width", h.width},
                          {"height", h.height},
                          {"payload_bytes", h.payload_bytes},
                          {"flags", h.flags},
                          {"projection", h.projection}}}});
}

}  // namespace fluoro::protocol::detail
