// Request targets taken apart: path segments, query strings, the session stream routes. Plain
// functions of client bytes (no network), so they are fuzzed directly (tests/fuzz).
#pragma once

#include <map>
#include <string>
#include <vector>

namespace fluoro::server {

// "/v1//sessions/x" -> {"v1", "sessions", "x"}.
std::vector<std::string> split_path(const std::string& path);
// %XX and '+' decoded; a malformed escape stays as it is.
std::string url_decode(const std::string& s);
// "a=1&b=%20" -> {a: "1", b: " "}; a key given twice keeps the last.
std::map<std::string, std::string> parse_query(const std::string& query);
// Splits "/v1/sessions/{id}/{what}" into id and what; false when the target is not that shape.
bool session_target(const std::string& path, std::string& id, std::string& what);

}  // namespace fluoro::server
