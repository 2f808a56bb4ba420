// What an operator reads: log lines (ISO-8601 UTC, text or one JSON object a line), the route
// and method labels of /metrics (a fixed set whatever clients send: the route table's), the
// request id kept from a client, and the Prometheus text with fluoro_build_info and the
// per-route histograms.
#include <gtest/gtest.h>

#include <regex>

#include <nlohmann/json.hpp>

#include "log.h"
#include "metrics.h"
#include "routes.h"
#include "routing.h"

using namespace fluoro::server;
using nlohmann::json;

TEST(Logging, TimesAreIso8601Utc) {
  EXPECT_EQ(iso8601_utc(1797867001123), "2026-12-21T15:30:01.123Z");
  EXPECT_EQ(iso8601_utc(0), "1970-01-01T00:00:00.000Z");
  EXPECT_EQ(iso8601_utc(-1), "1969-12-31T23:59:59.999Z");
}

TEST(Logging, TextLinesCarryTheirContext) {
  const LogFields f{"s1", "req-7", "127.0.0.1:5000", "GET", "/v1", 200, 1.25};
  EXPECT_EQ(format_log_line(LogFormat::text, 1797867001123, LogLevel::info, "http_request",
                            "GET /v1 200", f),
            "2026-12-21T15:30:01.123Z info http_request: GET /v1 200 session=s1 request_id=req-7 "
            "remote=127.0.0.1:5000 status=200 duration_ms=1.250");
  EXPECT_EQ(format_log_line(LogFormat::text, 0, LogLevel::warn, "log", "plain", {}),
            "1970-01-01T00:00:00.000Z warn log: plain");
}

TEST(Logging, JsonLinesAreOneObjectWithOnlyTheFieldsTheyHave) {
  const LogFields f{"", "abc", "", "POST", "/v1/sessions", 201, 12.3456};
  const std::string line = format_log_line(LogFormat::json, 1797867001123, LogLevel::info,
                                           "http_request", "POST /v1/sessions 201", f);
  EXPECT_EQ(line.find('\n'), std::string::npos);
  const json j = json::parse(line);
  EXPECT_EQ(j["time"], "2026-12-21T15:30:01.123Z");
  EXPECT_EQ(j["level"], "info");
  EXPECT_EQ(j["event"], "http_request");
  EXPECT_EQ(j["request_id"], "abc");
  EXPECT_EQ(j["method"], "POST");
  EXPECT_EQ(j["status"], 201);
  EXPECT_DOUBLE_EQ(j["duration_ms"].get<double>(), 12.346);
  EXPECT_FALSE(j.contains("session"));
  EXPECT_FALSE(j.contains("remote"));
  // Bytes that are not UTF-8 become U+FFFD, a newline stays escaped: still one parseable line.
  const std::string bad = format_log_line(LogFormat::json, 0, LogLevel::error, "log",
                                          std::string("a\xff\xfe b\nc"), {});
  EXPECT_EQ(bad.find('\n'), std::string::npos);
  EXPECT_EQ(json::parse(bad)["message"], "a\xEF\xBF\xBD\xEF\xBF\xBD b\nc");
  EXPECT_THROW(log_format_from_string("xml"), std::invalid_argument);
}

TEST(Routing, RouteLabelsAreAFixedSet) {
  EXPECT_EQ(route_template("/healthz"), "/healthz");
  EXPECT_EQ(route_template("/metrics"), "/metrics");
  EXPECT_EQ(route_template("/v1"), "/v1");
  EXPECT_EQ(route_template("/v1/openapi.json"), "/v1/openapi.json");
  EXPECT_EQ(route_template("/v1/volumes"), "/v1/volumes");
  EXPECT_EQ(route_template("/v1/files"), "/v1/files");
  EXPECT_EQ(route_template("/v1/volumes/upload"), "/v1/volumes/upload");
  EXPECT_EQ(route_template("/v1/volumes/phantom"), "/v1/volumes/{id}");
  EXPECT_EQ(route_template("/v1/volumes/ct-1/vessels"), "/v1/volumes/{id}/vessels");
  EXPECT_EQ(route_template("/v1//sessions/s123"), "/v1/sessions/{id}");
  EXPECT_EQ(route_template("/v1/sessions/s123/ws"), "/v1/sessions/{id}/ws");
  EXPECT_EQ(route_template("/v1/sessions/s123/mjpeg"), "/v1/sessions/{id}/mjpeg");
  EXPECT_EQ(route_template("/v1/sessions/s123/runs"), "/v1/sessions/{id}/runs");
  EXPECT_EQ(route_template("/v1/sessions/s123/runs/7"), "/v1/sessions/{id}/runs/{run}");
  EXPECT_EQ(route_template("/v1/render"), "/v1/render");
  EXPECT_EQ(route_template("/app.js"), "static");
  EXPECT_EQ(route_template("/v1/sessions/s1/x/y"), "other");
  EXPECT_EQ(route_template("/v1/\"}injected"), "other");  // never a label of the client's
  EXPECT_EQ(route_template(""), "other");                 // refused before the target was read
  EXPECT_EQ(method_label("PATCH"), "PATCH");
  EXPECT_EQ(method_label("BREW"), "other");
}

// Each route of the table is its own label, so no route is counted under "other", and no route
// hides another (a parameter before a literal in the table would take its paths).
TEST(Routing, EveryRouteIsItsOwnMetricLabel) {
  ASSERT_FALSE(routes().empty());
  for (const Route& r : routes()) {
    std::string path;  // the template, each parameter filled in
    for (const std::string& seg : split_path(std::string(r.path)))
      path += "/" + (seg.front() == '{' ? "x7" : seg);
    EXPECT_EQ(route_template(path), r.path);
    EXPECT_EQ(route_template(path + "/"), r.path);
    EXPECT_FALSE(r.methods.empty()) << r.path;
  }
}

TEST(Routing, ARequestIdIsKeptOnlyWhenItIsSafe) {
  EXPECT_TRUE(valid_request_id("abc-123_x.y:z"));
  EXPECT_TRUE(valid_request_id(std::string(128, 'a')));
  EXPECT_FALSE(valid_request_id(std::string(129, 'a')));
  EXPECT_FALSE(valid_request_id(""));
  EXPECT_FALSE(valid_request_id("a b"));
  EXPECT_FALSE(valid_request_id("a\r\nSet-Cookie: x"));
  EXPECT_FALSE(valid_request_id("caf\xc3\xa9"));
  const std::string a = make_request_id(), b = make_request_id();
  EXPECT_TRUE(std::regex_match(a, std::regex("[0-9a-f]{16}"))) << a;
  EXPECT_NE(a, b);
  EXPECT_TRUE(valid_request_id(a));
}

TEST(Metrics, BuildInfoAndOneHistogramPerRouteAndMethod) {
  Metrics m;
  m.http_seconds.observe("/v1/sessions", "POST", 0.004);
  m.http_seconds.observe("/v1/sessions", "POST", 0.2);
  m.http_seconds.observe("/v1", "GET", 0.0005);
  const std::string text = prometheus_text(m, {});
  EXPECT_TRUE(std::regex_search(
      text, std::regex(R"(\nfluoro_build_info\{version="[0-9.]+",protocol_version="1",)"
                       R"(build_type="[A-Za-z]*"\} 1\n)")))
      << text;
  EXPECT_NE(text.find("# TYPE fluoro_http_request_duration_seconds histogram\n"),
            std::string::npos);
  const std::string s = R"(fluoro_http_request_duration_seconds_bucket{route="/v1/sessions",)"
                        R"(method="POST",le=)";
  EXPECT_NE(text.find(s + "\"0.005\"} 1\n"), std::string::npos) << text;
  EXPECT_NE(text.find(s + "\"0.25\"} 2\n"), std::string::npos);
  EXPECT_NE(text.find(s + "\"+Inf\"} 2\n"), std::string::npos);
  EXPECT_NE(text.find("fluoro_http_request_duration_seconds_count{route=\"/v1/sessions\","
                      "method=\"POST\"} 2\n"),
            std::string::npos);
  EXPECT_NE(text.find("fluoro_http_request_duration_seconds_sum{route=\"/v1\",method=\"GET\"} "
                      "0.0005\n"),
            std::string::npos);
}
