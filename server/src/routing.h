// Request targets taken apart: path segments and query strings; the method's metric label and
// the request id. Plain functions of client bytes (no network), so they are fuzzed directly
// (tests/fuzz). Which route a path takes is the route table's (routes.h).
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
// An HTTP method as a metric label: one of the methods clients use (GET, HEAD, POST, PUT,
// PATCH, DELETE, OPTIONS), or "other".
std::string method_label(const std::string& method);
// A client's X-Request-Id is kept when it is 1-128 characters of [A-Za-z0-9._:-] (safe in a log
// line and a header); otherwise the server makes one.
bool valid_request_id(const std::string& id);
// A request id of the server's: 16 hex digits from a per-thread generator, seeded once. No
// system call that can fail (getrandom can), since it runs in the accept and header handlers;
// ids need to be distinct, not secret.
std::string make_request_id();

}  // namespace fluoro::server
