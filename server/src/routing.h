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
// The route a path takes, as its template ("/v1/sessions/{id}"): one of a fixed set, so that a
// metric's label cannot grow with what clients send. "static" for the page's files, "other"
// for a path no route knows.
std::string route_template(const std::string& path);
// An HTTP method as a metric label: the methods a route answers, or "other".
std::string method_label(const std::string& method);
// A client's X-Request-Id is kept when it is 1-128 characters of [A-Za-z0-9._:-] (safe in a log
// line and a header); otherwise the server makes one.
bool valid_request_id(const std::string& id);
// A request id of the server's: 16 hex digits from a per-thread generator, seeded once. No
// system call that can fail (getrandom can), since it runs in the accept and header handlers;
// ids need to be distinct, not secret.
std::string make_request_id();

}  // namespace fluoro::server
