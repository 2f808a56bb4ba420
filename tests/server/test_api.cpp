// fluorod's REST and control errors, its settings and its static files, end to end.
#include "support/daemon.h"

namespace fluoro::test {
namespace {

TEST(Server, StartsWithThePhantomAndAnswersHealthAndMetrics) {
  Daemon d({});
  const json h = get_json(d.url(), "/healthz");
  EXPECT_EQ(h["status"], "ok");
  EXPECT_GT(h["gpu_bytes"].get<double>(), 3e6);
  const json v = get_json(d.url(), "/v1/volumes");
  ASSERT_EQ(v["volumes"].size(), 1u);
  EXPECT_EQ(v["volumes"][0]["id"], "phantom");
  EXPECT_EQ(v["volumes"][0]["labels"].size(), 10u);
  EXPECT_EQ(metric(d.url(), "fluoro_sessions"), 0);
  EXPECT_EQ(metric(d.url(), "fluoro_volumes"), 1);
  EXPECT_NE(http_request(d.url(), "GET", "/metrics")
                .body.find("fluoro_render_seconds_bucket{le=\"+Inf\"}"),
            std::string::npos);
}

TEST(Server, TakesItsSettingsFromAConfigFileAndFlagsWin) {
  const fs::path dir = scratch("config");
  std::ofstream(dir / "fluorod.json") << R"({"max_sessions": 1, "fps": 12, "log_level": "warn"})";
  Daemon d({"--config", (dir / "fluorod.json").string(), "--log-level", "info"});
  const auto r = http_request(d.url(), "POST", "/v1/sessions", "{}");
  ASSERT_EQ(r.status, 201);
  EXPECT_EQ(json::parse(r.body)["fps"], 12.0);
  EXPECT_EQ(refusal(http_request(d.url(), "POST", "/v1/sessions", "{}")).first, 503);
  EXPECT_EQ(get_json(d.url(), "/healthz")["max_sessions"], 1);
}

TEST(Server, BadRequestsGetTheirDocumentedErrorsAndTheDaemonKeepsServing) {
  DataRoot data;
  Daemon d({"--data-root", data.root.string(), "--max-sessions", "3", "--max-upload-mb", "1"});
  Collector live;
  live.keep_payloads = false;
  SessionClient watcher(d.url(), small_spec(64, 20), live.handlers());
  ASSERT_TRUE(live.wait([&] { return live.frames.size() >= 2; }));
  const double t0 = protocol::steady_seconds();

  auto post = [&](const std::string& target, const std::string& body) {
    return refusal(http_request(d.url(), "POST", target, body));
  };
  using P = std::pair<int, std::string>;
  EXPECT_EQ(post("/v1/sessions", "{\"pose\": {"), (P{400, ""}));               // malformed
  EXPECT_EQ(post("/v1/sessions", R"({"colour":"red"})"), (P{400, "colour"}));  // unknown field
  EXPECT_EQ(post("/v1/sessions", R"({"pose":{"primary_deg":NaN}})"),
            (P{400, ""}));  // NaN is not JSON
  EXPECT_EQ(post("/v1/sessions", R"({"pose":{"primary_deg":1e999}})"), (P{400, ""}));  // overflows
  EXPECT_EQ(post("/v1/sessions", R"({"pose":{"primary_deg":"left"}})"),
            (P{400, "pose.primary_deg"}));
  EXPECT_EQ(post("/v1/sessions", R"({"pose":{"primary_deg":200}})"), (P{400, "pose.primary_deg"}));
  EXPECT_EQ(post("/v1/sessions", R"({"pose":{"sid_mm":600}})"),
            (P{400, "pose"}));  // SOD 750 >= SID
  EXPECT_EQ(post("/v1/sessions", R"({"fps":0})"), (P{400, "fps"}));
  EXPECT_EQ(post("/v1/sessions", R"({"method":"magic"})"), (P{400, "method"}));
  EXPECT_EQ(post("/v1/sessions", R"({"volume":"v99"})"), (P{404, "volume"}));
  EXPECT_EQ(post("/v1/volumes", R"({"path":"../outside/secret.nii"})"), (P{403, "path"}));
  EXPECT_EQ(post("/v1/volumes", R"({"path":"/etc/passwd"})"), (P{403, "path"}));
  EXPECT_EQ(post("/v1/volumes", R"({"path":"escape.nii"})"), (P{403, "path"}));  // symlink out
  EXPECT_EQ(post("/v1/volumes", R"({"path":"escape_dir/secret.nii"})"), (P{403, "path"}));
  EXPECT_EQ(post("/v1/volumes", R"({"path":"no-such.nii"})"), (P{404, "path"}));
  EXPECT_EQ(post("/v1/volumes", R"({"path":"garbage.nii"})"), (P{422, "path"}));
  EXPECT_EQ(post("/v1/volumes", R"({"path":7})"), (P{400, "path"}));
  if (data.have_ct) {
    const auto r = http_request(d.url(), "POST", "/v1/volumes", R"({"path":"corrupt"})");
    EXPECT_EQ(refusal(r), (P{422, "path"}));
    EXPECT_NE(r.body.find("truncated"), std::string::npos) << r.body;
  } else {
    std::printf("real CT absent: the corrupt-DICOM case was not run\n");
  }
  EXPECT_EQ(post("/v1/volumes/upload?filename=big.nii", std::string(2 << 20, 'x')),
            (P{413, "body"}));
  EXPECT_EQ(post("/v1/volumes/upload?filename=notes.txt", "hello"), (P{400, "filename"}));
  EXPECT_EQ(refusal(http_request(d.url(), "GET", "/v1/sessions/s999")), (P{404, "id"}));
  EXPECT_EQ(refusal(http_request(d.url(), "PUT", "/v1/sessions")).first, 405);
  EXPECT_EQ(refusal(http_request(d.url(), "GET", "/v2/anything")).first, 404);
  // Too many sessions: the watcher holds one of three.
  std::vector<std::string> made;
  for (int k = 0; k < 2; ++k) {
    const auto r = http_request(d.url(), "POST", "/v1/sessions", "{}");
    ASSERT_EQ(r.status, 201);
    made.push_back(json::parse(r.body)["id"]);
  }
  EXPECT_EQ(post("/v1/sessions", "{}"), (P{503, ""}));
  for (const auto& id : made)
    EXPECT_EQ(http_request(d.url(), "DELETE", "/v1/sessions/" + id).status, 204);
  EXPECT_EQ(http_request(d.url(), "POST", "/v1/sessions", "{}").status, 201);

  // Through all of it the watcher's frames kept coming at its rate.
  const double t1 = protocol::steady_seconds();
  std::this_thread::sleep_for(500ms);
  std::lock_guard lock(live.mutex);
  EXPECT_TRUE(live.closed.empty()) << live.closed;
  const double fps = fps_of(live.frames, t0, t1 + 0.5);
  std::printf("watcher delivered %.1f fps (20 requested) during %.1f s of bad requests\n", fps,
              t1 - t0);
  EXPECT_GT(fps, 15.0);
  EXPECT_EQ(get_json(d.url(), "/healthz")["status"], "ok");
}

TEST(Server, BadControlMessagesGetAnErrorAndTheConnectionStaysUp) {
  Daemon d({});
  Collector c;
  c.keep_payloads = false;
  SessionClient s(d.url(), small_spec(64, 20), c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 2; }));
  struct Case {
    std::string text, field;
  };
  const std::vector<Case> cases = {
      {"{\"type\":\"pose\",\"seq\":", ""},
      {R"({"type":"warp","seq":101})", "type"},
      {R"({"type":"pose","seq":102,"primary":10})", "primary"},
      {R"({"type":"pose","seq":103,"primary_deg":NaN})", ""},
      {R"({"type":"pose","seq":104,"primary_deg":-181})", "primary_deg"},
      {R"({"type":"pose","seq":105,"sid_mm":500})", "pose"},  // merged with SOD 750: refused whole
      {R"({"type":"pedal","seq":106,"on":"yes"})", "on"},
      {R"({"type":"inject","seq":107,"label":42,"rate_ml_s":3,"duration_s":2})", "label"},
      {R"({"type":"inject","seq":108,"label":3,"rate_ml_s":-1,"duration_s":2})", "rate_ml_s"},
      {R"({"type":"frame_rate","seq":109,"fps":120})", "fps"},
      {R"({"type":"pose","seq":110,"pad":")" + std::string(70000, 'x') + "\"}", ""},  // over 64 KiB
  };
  for (const auto& k : cases) s.send_text(k.text);
  const std::uint64_t good = s.send(injection(3, 4, 2));
  ASSERT_TRUE(c.wait([&] {
    int errors = 0;
    for (const auto& e : c.events) errors += e.type == "error";
    return errors >= int(cases.size()) &&
           std::any_of(c.events.begin(), c.events.end(),
                       [&](auto& e) { return e.type == "ack" && e.seq == good; }) &&
           std::any_of(c.events.begin(), c.events.end(),
                       [](auto& e) { return e.type == "injection"; });
  })) << "not every bad message was answered";
  std::size_t n;
  {
    std::lock_guard lock(c.mutex);
    std::vector<std::string> fields;
    for (const auto& e : c.events)
      if (e.type == "error") fields.push_back(e.field);
    ASSERT_EQ(fields.size(), cases.size());
    for (std::size_t k = 0; k < cases.size(); ++k)
      EXPECT_EQ(fields[k], cases[k].field) << cases[k].text.substr(0, 60);
    EXPECT_TRUE(std::any_of(c.events.begin(), c.events.end(), [](auto& e) {
      return e.type == "injection";
    })) << "the accepted injection was not echoed";
    EXPECT_TRUE(c.closed.empty());
    n = c.frames.size();
  }
  EXPECT_TRUE(c.wait([&] { return c.frames.size() >= n + 5; }))
      << "frames stopped after bad messages";
  const json state = get_json(d.url(), "/v1/sessions/" + s.session_id());
  EXPECT_EQ(state["injections"].size(), 1u);
  EXPECT_GE(metric(d.url(), "fluoro_control_errors_total"), double(cases.size()));
}

TEST(Server, ServesTheWebPageFromItsWebRoot) {
  Daemon d({"--web-root", FLUORO_WEB_ROOT});
  const auto r = http_request(d.url(), "GET", "/");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.content_type, "text/html; charset=utf-8");
  EXPECT_NE(r.body.find("app.js"), std::string::npos);
  const auto js = http_request(d.url(), "GET", "/app.js");
  EXPECT_EQ(js.content_type, "text/javascript; charset=utf-8");
  EXPECT_NE(js.body.find("/v1/sessions"), std::string::npos);
  EXPECT_EQ(http_request(d.url(), "GET", "/../CMakeLists.txt").status,
            404);  // nothing outside the root
  EXPECT_EQ(http_request(d.url(), "GET", "/no-such.js").status, 404);
}

}  // namespace
}  // namespace fluoro::test
