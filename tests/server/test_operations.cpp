// What an operator sees of a running fluorod: a request id on every answer (kept from the
// client when safe), --log-format json lines with each request's context, and /metrics as
// Prometheus's own promtool reads it, with one duration histogram per route and the build.
#include <algorithm>
#include <regex>
#include <vector>

#include <boost/asio/read_until.hpp>
#include <boost/asio/streambuf.hpp>
#include <boost/beast/http.hpp>

#include "routes.h"
#include "support/daemon.h"

namespace fluoro::test {
namespace {

namespace http = boost::beast::http;

// One raw request with the headers a test chooses; the answer's status and headers.
http::response<http::string_body> raw_get(
    const Daemon& d, const std::string& target,
    const std::vector<std::pair<std::string, std::string>>& h) {
  boost::asio::io_context ioc;
  beast::tcp_stream s(ioc);
  connect(s, d);
  http::request<http::empty_body> req(http::verb::get, target, 11);
  req.set(http::field::host, "127.0.0.1");
  for (const auto& [k, v] : h) req.set(k, v);
  http::write(s, req);
  beast::flat_buffer b;
  http::response_parser<http::string_body> p;
  p.body_limit(1 << 20);
  http::read(s, b, p);
  return p.release();
}

bool hex16(const std::string& s) { return std::regex_match(s, std::regex("[0-9a-f]{16}")); }

TEST(Operations, EveryAnswerCarriesARequestId) {
  Daemon d({});
  const auto kept = raw_get(d, "/v1", {{"X-Request-Id", "trainer-7:frame.42_a"}});
  EXPECT_EQ(kept.result_int(), 200);
  EXPECT_EQ(kept["X-Request-Id"], "trainer-7:frame.42_a");
  // Unsafe for a log line or a header: replaced by the server's own.
  const auto replaced = raw_get(d, "/v1", {{"X-Request-Id", "a b\"c"}});
  EXPECT_TRUE(hex16(std::string(replaced["X-Request-Id"]))) << replaced["X-Request-Id"];
  const auto made = raw_get(d, "/v1/no-such-route", {});
  EXPECT_EQ(made.result_int(), 404);
  EXPECT_TRUE(hex16(std::string(made["X-Request-Id"])));
  EXPECT_NE(raw_get(d, "/v1", {})["X-Request-Id"], made["X-Request-Id"]);
  // Refused before any route ran: a header over the limit.
  const auto big = raw_get(d, "/v1", {{"X-Padding", std::string(20000, 'x')}});
  EXPECT_EQ(big.result_int(), 400);
  EXPECT_TRUE(hex16(std::string(big["X-Request-Id"])));
  // The stream routes: the WebSocket upgrade and the MJPEG answer.
  const std::string id = create_session(d.url(), R"({"detector": {"cols": 32, "rows": 32}})");
  boost::asio::io_context ioc;
  RawWebSocket ws(ioc);
  connect(beast::get_lowest_layer(ws), d);
  ws.set_option(beast::websocket::stream_base::decorator(
      [](beast::websocket::request_type& r) { r.set("X-Request-Id", "ws-upgrade-1"); }));
  beast::websocket::response_type up;
  ws.handshake(up, "127.0.0.1", "/v1/sessions/" + id + "/ws");
  EXPECT_EQ(up.result_int(), 101);
  EXPECT_EQ(up["X-Request-Id"], "ws-upgrade-1");
  ws.close(beast::websocket::close_code::normal);
  beast::tcp_stream m(ioc);
  connect(m, d);
  const std::string get = "GET /v1/sessions/" + id +
                          "/mjpeg HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Request-Id: mjpeg-1\r\n\r\n";
  boost::asio::write(m, boost::asio::buffer(get));
  boost::asio::streambuf b;
  boost::asio::read_until(m.socket(), b, "\r\n\r\n");
  const std::string head(boost::asio::buffers_begin(b.data()), boost::asio::buffers_end(b.data()));
  EXPECT_NE(head.find("200 OK"), std::string::npos) << head;
  EXPECT_NE(head.find("X-Request-Id: mjpeg-1\r\n"), std::string::npos) << head;
}

// The spec this build was made with (docs/openapi.yaml, built in), whose every route the
// conformance test (tests/conformance) holds the recorded answers to.
TEST(Operations, ServesItsOwnOpenApiDocument) {
  Daemon d({});
  const json spec = get_json(d.url(), "/v1/openapi.json");
  EXPECT_EQ(spec["openapi"], "3.1.0");
  EXPECT_EQ(spec["info"]["version"], std::to_string(protocol::kVersion));
  for (const server::Route& r : server::routes()) {  // the server's own table
    const std::string path(r.path);
    ASSERT_TRUE(spec["paths"].contains(path)) << "the spec has no " << path;
    for (const server::MethodRule& m : r.methods) {
      std::string method(m.method);
      std::transform(method.begin(), method.end(), method.begin(), ::tolower);
      EXPECT_TRUE(spec["paths"][path].contains(method))
          << "the spec has no " << m.method << " " << path;
    }
  }
  EXPECT_EQ(http_request(d.url(), "POST", "/v1/openapi.json", "{}").status, 405);
}

// A method a route lacks, through the network side: 405 with an Allow header naming the route's
// methods, a stream route's (refused by its connection, not the router) as well.
TEST(Operations, AMethodARouteLacksIsAnsweredWithAllow) {
  Daemon d({});
  const auto sessions = http_request(d.url(), "PUT", "/v1/sessions");
  EXPECT_EQ(sessions.status, 405);
  EXPECT_EQ(sessions.header("Allow"), "GET, POST");
  const auto health = http_request(d.url(), "DELETE", "/healthz");
  EXPECT_EQ(health.status, 405);
  EXPECT_EQ(health.header("Allow"), "GET");
  const std::string id = create_session(d.url(), R"({"detector": {"cols": 32, "rows": 32}})");
  const auto ws = http_request(d.url(), "POST", "/v1/sessions/" + id + "/ws", "{}");
  EXPECT_EQ(ws.status, 405);
  EXPECT_EQ(ws.header("Allow"), "GET");
  EXPECT_NE(ws.body.find("allowed: GET"), std::string::npos) << ws.body;
}

// A HEAD answer has GET's headers and no body, so the next answer on the connection is whole.
TEST(Operations, AHeadAnswerHasNoBodyAndKeepsTheConnectionUsable) {
  Daemon d({});
  boost::asio::io_context ioc;
  beast::tcp_stream s(ioc);
  connect(s, d);
  beast::flat_buffer b;
  http::request<http::empty_body> head(http::verb::head, "/v1", 11);
  head.set(http::field::host, "127.0.0.1");
  http::write(s, head);
  http::response_parser<http::string_body> p;
  p.skip(true);  // a HEAD answer: no body follows, whatever its length says
  http::read(s, b, p);
  EXPECT_EQ(p.get().result_int(), 405);  // /v1 answers GET
  EXPECT_EQ(p.get()[http::field::allow], "GET");
  EXPECT_GT(std::stoul(std::string(p.get()[http::field::content_length])), 0u);
  EXPECT_FALSE(p.get()["X-Request-Id"].empty());
  http::request<http::empty_body> get(http::verb::get, "/v1", 11);
  get.set(http::field::host, "127.0.0.1");
  http::write(s, get);
  http::response<http::string_body> next;
  http::read(s, b, next);
  EXPECT_EQ(next.result_int(), 200);
  EXPECT_EQ(json::parse(next.body())["service"], "fluorod") << next.body();
}

TEST(Operations, JsonLogsAreOneObjectALineWithEachRequestsContext) {
  Daemon d({"--log-format", "json"});
  EXPECT_EQ(raw_get(d, "/v1", {{"X-Request-Id", "log-check-1"}}).result_int(), 200);
  const std::string id = create_session(d.url(), "{}");
  EXPECT_EQ(http_request(d.url(), "DELETE", "/v1/sessions/" + id).status, 204);
  EXPECT_EQ(raw_get(d, "/v1/volumes/nothing", {{"X-Request-Id", "log-check-2"}}).result_int(), 404);
  EXPECT_EQ(d.stop(), 0);
  std::istringstream in(d.log());
  std::string line;
  int lines = 0;
  std::map<std::string, json> by_request;
  std::vector<std::string> events;
  const std::regex iso(R"(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z)");
  while (std::getline(in, line)) {
    ++lines;
    json j;
    ASSERT_NO_THROW(j = json::parse(line)) << "not one JSON object: " << line;
    ASSERT_TRUE(j.is_object()) << line;
    EXPECT_TRUE(std::regex_match(j.value("time", ""), iso)) << line;
    EXPECT_TRUE(j.contains("level") && j.contains("event") && j.contains("message")) << line;
    events.push_back(j["event"]);
    if (j["event"] == "http_request") by_request[j.value("request_id", "")] = j;
    if (j["event"] == "session_created") {
      EXPECT_EQ(j["session"], id) << line;
    }
  }
  EXPECT_GT(lines, 5);
  ASSERT_TRUE(by_request.count("log-check-1"));
  const json& a = by_request["log-check-1"];
  EXPECT_EQ(a["method"], "GET");
  EXPECT_EQ(a["path"], "/v1");
  EXPECT_EQ(a["status"], 200);
  EXPECT_GE(a["duration_ms"].get<double>(), 0);
  EXPECT_LT(a["duration_ms"].get<double>(), 5000);
  EXPECT_TRUE(std::regex_match(a.value("remote", ""), std::regex(R"(127\.0\.0\.1:\d+)"))) << a;
  ASSERT_TRUE(by_request.count("log-check-2"));
  EXPECT_EQ(by_request["log-check-2"]["status"], 404);
  for (const char* e : {"listening", "session_created", "session_ended", "http_request"})
    EXPECT_NE(std::find(events.begin(), events.end(), e), events.end()) << "no " << e << " line";
}

TEST(Operations, MetricsPassPromtoolAndTimeEachRoute) {
  Daemon d({});
  for (int i = 0; i < 3; ++i) EXPECT_EQ(http_request(d.url(), "GET", "/v1").status, 200);
  const std::string id = create_session(d.url(), "{}");
  EXPECT_EQ(http_request(d.url(), "GET", "/v1/sessions/" + id).status, 200);
  EXPECT_EQ(http_request(d.url(), "GET", "/v1/sessions/nothing/x/y").status, 404);
  const std::string text = http_request(d.url(), "GET", "/metrics").body;
  auto count = [&](const std::string& route, const std::string& method) {
    const std::string key = "fluoro_http_request_duration_seconds_count{route=\"" + route +
                            "\",method=\"" + method + "\"} ";
    const auto at = text.find(key);
    return at == std::string::npos ? -1.0 : std::stod(text.substr(at + key.size()));
  };
  EXPECT_EQ(count("/v1", "GET"), 3) << text;
  EXPECT_EQ(count("/v1/sessions", "POST"), 1);
  EXPECT_EQ(count("/v1/sessions/{id}", "GET"), 1);
  EXPECT_EQ(count("other", "GET"), 1);
  EXPECT_TRUE(std::regex_search(text, std::regex(R"(\nfluoro_build_info\{version="[0-9.]+",)")));
  // Prometheus's own checker (Debian's prometheus package: scripts/install-deps.sh --test).
  ASSERT_EQ(std::system("command -v promtool > /dev/null"), 0)
      << "promtool is not installed (scripts/install-deps.sh --test installs prometheus)";
  const fs::path dir = scratch("metrics");
  const fs::path file = dir / "metrics.txt", out = dir / "promtool.txt";
  std::ofstream(file) << text;
  const int rc = std::system(
      ("promtool check metrics < " + file.string() + " > " + out.string() + " 2>&1").c_str());
  std::ifstream o(out);
  const std::string said((std::istreambuf_iterator<char>(o)), std::istreambuf_iterator<char>());
  EXPECT_EQ(rc, 0) << "promtool check metrics:\n" << said;
}

// A recording session's first `n` frames read over its WebSocket, then recording turned off
// (the run ends); false when the PATCH is refused.
bool record_frames(const Daemon& d, const std::string& id, int n) {
  {
    boost::asio::io_context ioc;
    auto ws = raw_websocket(ioc, d, id);
    for (int frames = 0; frames < n;) {
      beast::flat_buffer b;
      ws->read(b);
      if (!ws->got_text()) ++frames;
    }
  }
  return http_request(d.url(), "PATCH", "/v1/sessions/" + id, R"({"record": false})").status == 200;
}

// A recorded run through the C++ client: listed, downloaded as a DICOM Part 10 file, and
// refused by name where it does not exist (tests/python/test_runs.py checks the file itself).
TEST(Operations, ARecordedRunIsListedAndDownloadsAsDicom) {
  Daemon d({});
  const std::string id = create_session(
      d.url(), R"({"detector": {"cols": 32, "rows": 24}, "format": "raw16", "record": true})");
  ASSERT_TRUE(record_frames(d, id, 5));
  const json list = get_json(d.url(), "/v1/sessions/" + id + "/runs");
  ASSERT_EQ(list["runs"].size(), 1u) << list;
  const json& run = list["runs"][0];
  EXPECT_EQ(run["run"], 1);
  EXPECT_GE(run["frames"].get<int>(), 5);
  EXPECT_EQ(run["recording"], false);
  EXPECT_EQ(run["dicom"], "/v1/sessions/" + id + "/runs/1");
  EXPECT_EQ(list["recording_budget_bytes"], 512ll * 1024 * 1024);
  const auto file = http_request(d.url(), "GET", "/v1/sessions/" + id + "/runs/1");
  ASSERT_EQ(file.status, 200);
  EXPECT_EQ(file.content_type, "application/dicom");
  EXPECT_EQ(file.header("Content-Disposition"),
            "attachment; filename=\"fluoro-" + id + "-run1.dcm\"");
  ASSERT_GT(file.body.size(), 132u + std::size_t(run["frames"].get<int>()) * 32 * 24 * 2);
  EXPECT_EQ(file.body.substr(128, 4), "DICM");
  EXPECT_EQ(refusal(http_request(d.url(), "GET", "/v1/sessions/" + id + "/runs/2")),
            std::make_pair(404, std::string("run")));
  EXPECT_EQ(http_request(d.url(), "DELETE", "/v1/sessions/" + id + "/runs/1").status, 405);
  EXPECT_EQ(get_json(d.url(), "/v1/sessions/" + id)["record"], false);
  EXPECT_EQ(d.stop(), 0);
}

// Whose name a recorded run carries: the anonymous training patient unless the operator starts
// fluorod with --runs-identity patient, and then the DICOM CT's patient (real files: six slices
// of the abdomen series), the volume saying which.
TEST(Operations, RecordedRunsCarryTheCtsPatientOnlyWhenTheOperatorAllowsIt) {
  const fs::path abdomen = fs::path(data_dir()) / "ct" / "abdomen_ct_pancreatic_ct_cbct_seg_001";
  if (!fs::is_directory(abdomen))
    GTEST_SKIP() << "real CT absent: " << abdomen << " not found (set FLUORO_DATA_DIR); skipped";
  DataRoot data;
  fs::create_directories(data.root / "abdomen");
  std::vector<fs::path> slices;
  for (const auto& e : fs::directory_iterator(abdomen))
    if (e.path().extension() == ".dcm") slices.push_back(e.path());
  std::sort(slices.begin(), slices.end());
  ASSERT_GE(slices.size(), 6u);
  for (std::size_t k = 0; k < 6; ++k)
    fs::copy_file(slices[k], data.root / "abdomen" / slices[k].filename());
  for (const bool allowed : {false, true}) {
    std::vector<std::string> args = {"--data-root", data.root.string()};
    if (allowed) args.insert(args.end(), {"--runs-identity", "patient"});
    Daemon d(args);
    const auto loaded = http_request(d.url(), "POST", "/v1/volumes", R"({"path": "abdomen"})");
    ASSERT_EQ(loaded.status, 201) << loaded.body;
    const json volume = json::parse(loaded.body);
    EXPECT_EQ(volume["runs_identity"], allowed ? "patient" : "anonymous") << volume;
    EXPECT_EQ(get_json(d.url(), "/v1/volumes/phantom")["runs_identity"], "anonymous");
    const std::string id =
        create_session(d.url(), R"({"volume": ")" + volume["id"].get<std::string>() +
                                    R"(", "detector": {"cols": 32, "rows": 24}, "format": )"
                                    R"("raw16", "record": true})");
    ASSERT_TRUE(record_frames(d, id, 3));
    const auto file = http_request(d.url(), "GET", "/v1/sessions/" + id + "/runs/1");
    ASSERT_EQ(file.status, 200);
    // PN and LO values as the file holds them: padded to even length.
    EXPECT_EQ(file.body.find("Pancreas-CT-CB_001") != std::string::npos, allowed);
    EXPECT_EQ(file.body.find("TRAINING^PATIENT") != std::string::npos, !allowed);
    EXPECT_EQ(d.stop(), 0);
  }
  try {
    Daemon wrong({"--runs-identity", "everyone"});
    ADD_FAILURE() << "fluorod started with --runs-identity everyone";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("--runs-identity must be 'anonymous' or 'patient'"),
              std::string::npos)
        << e.what();
  }
}

}  // namespace
}  // namespace fluoro::test
