// A session's record (docs/PROTOCOL.md, "Session records") from a real fluorod: its
// irradiation events add up to the session's own totals and to the modelled dose of each pulse,
// its runs carry their events' dose, its contrast is what was injected, and it is kept after
// the session ends, for its owner and the operators only.
#include "support/daemon.h"
#include "support/devices.h"

namespace fluoro::test {
namespace {

// Waits for the ack of control `seq`.
bool acked(Collector& c, std::uint64_t seq) {
  return c.wait_event([&](const protocol::Event& e) { return e.seq == seq; });
}

// The pedal held `s` long (its ack first), then let go.
void press(SessionClient& session, Collector& c, std::chrono::milliseconds s) {
  ASSERT_TRUE(acked(c, session.send(protocol::Pedal{true})));
  std::this_thread::sleep_for(s);
  ASSERT_TRUE(acked(c, session.send(protocol::Pedal{false})));
}

double sum(const json& list, const char* key) {
  double t = 0;
  for (const json& e : list) t += e.at(key).get<double>();
  return t;
}

TEST(Records, ARecordsEventsRunsAndContrastAddUpToTheSessionsOwn) {
  Daemon d({});
  Collector c;
  c.keep_payloads = false;
  SessionSpec spec = small_spec(32, 20, protocol::PixelFormat::raw16);
  spec.stream = protocol::StreamMode::pedal;
  spec.pedal = false;
  SessionClient s(d.url(), spec, c.handlers());
  const std::string id = s.session_id();
  // Fluoroscopy with a wire in, then a recorded run, then contrast into two vessels.
  ASSERT_TRUE(acked(c, s.send(protocol::Devices{{wire(up_the_aorta(-100, 0))}})));
  press(s, c, 700ms);
  ASSERT_TRUE(acked(c, s.send(protocol::Record{true})));
  press(s, c, 700ms);
  ASSERT_TRUE(acked(c, s.send(protocol::Record{false})));
  ASSERT_TRUE(acked(c, s.send(injection(1, 2.0, 1.0))));  // 2 ml
  ASSERT_TRUE(acked(c, s.send(injection(2, 3.0, 2.0))));  // 6 ml
  std::this_thread::sleep_for(300ms);                     // the last pulses counted

  const json st = get_json(d.url(), "/v1/sessions/" + id);
  const json r = get_json(d.url(), "/v1/sessions/" + id + "/record");
  std::printf("record: %s\n", r.dump().substr(0, 600).c_str());
  EXPECT_EQ(r["id"], id);
  EXPECT_EQ(r["live"], true);
  EXPECT_TRUE(r["ended"].is_null());
  EXPECT_EQ(r["volume"], "phantom");
  // Two presses, two events: fluoroscopy, then the acquisition that made run 1.
  const json& ev = r["events"];
  ASSERT_EQ(ev.size(), 2u) << ev;
  EXPECT_EQ(ev[0]["kind"], "fluoroscopy");
  EXPECT_TRUE(ev[0]["run"].is_null());
  EXPECT_EQ(ev[1]["kind"], "acquisition");
  EXPECT_EQ(ev[1]["run"], 1);
  // The totals are the session's own and the sum of the events; time is a period a pulse.
  EXPECT_EQ(r["pulses"], st["pulses"]);
  EXPECT_DOUBLE_EQ(r["air_kerma_mgy"].get<double>(), st["air_kerma_mgy"].get<double>());
  EXPECT_DOUBLE_EQ(r["fluoro_time_s"].get<double>(), st["fluoro_time_s"].get<double>());
  const double pulses = r["pulses"].get<double>();
  EXPECT_EQ(sum(ev, "pulses"), pulses);
  EXPECT_NEAR(r["fluoro_time_s"].get<double>(), pulses / 20, 1e-9);
  EXPECT_NEAR(sum(ev, "air_kerma_mgy"), r["air_kerma_mgy"].get<double>(), 1e-12 * pulses);
  EXPECT_NEAR(sum(ev, "dap_gy_cm2"), r["dap_gy_cm2"].get<double>(), 1e-12 * pulses);
  EXPECT_EQ(r["fluoroscopy"]["pulses"], ev[0]["pulses"]);
  EXPECT_EQ(r["acquisition"]["pulses"], ev[1]["pulses"]);
  EXPECT_EQ(r["fluoroscopy"]["events"], 1);
  EXPECT_EQ(r["acquisition"]["events"], 1);
  // About 700 ms each at 20 pulses/s (the ack's round trip and a tick either way).
  for (const json& e : ev) {
    EXPECT_NEAR(e["pulses"].get<double>(), 14, 5) << e;
    EXPECT_NEAR(e["time_s"].get<double>(), e["pulses"].get<double>() / 20, 1e-9);
    EXPECT_EQ(e["kvp"], 80.0);
    EXPECT_EQ(e["pulse_rate_hz"], 20.0);
    EXPECT_LT(e["started"].get<std::string>(), e["ended"].get<std::string>());
  }
  // Each pulse's dose as the detector model gives it (80 kVp, 2.5 mm Al + 0.1 mm Cu, 10 mA x
  // 8 ms, SID 1100 mm, SOD 750 mm, a 300 mm square field).
  const TubeSettings tube{80, 2.5, 0.1, 1.0};
  const DoseRate per_pulse = dose_per_frame(Spectrum::tube(tube), tube, Exposure{}, 1100, 750,
                                            (300.0 / 32) * (300.0 / 32), 300.0 * 300.0);
  EXPECT_NEAR(ev[1]["air_kerma_mgy"].get<double>(),
              ev[1]["pulses"].get<double>() * per_pulse.kerma_irp_ugy / 1000, 1e-9);
  // The run carries its event's dose, rendered frames or not.
  ASSERT_EQ(r["runs"].size(), 1u);
  const json& run = r["runs"][0];
  EXPECT_EQ(run["run"], 1);
  EXPECT_EQ(run["pulses"], ev[1]["pulses"]);
  EXPECT_DOUBLE_EQ(run["air_kerma_mgy"].get<double>(), ev[1]["air_kerma_mgy"].get<double>());
  EXPECT_GE(run["frames"].get<int>(), 5);
  EXPECT_LE(run["frames"].get<double>(), run["pulses"].get<double>());
  EXPECT_EQ(run["stored"], true);
  EXPECT_EQ(run["dicom"], "/v1/records/" + id + "/runs/1");
  EXPECT_EQ(r["acquisition"]["runs"], 1);
  // Contrast: 2 ml into label 1 and 6 ml into label 2, at 300 mg iodine a ml.
  const json& k = r["contrast"];
  EXPECT_DOUBLE_EQ(k["ml"].get<double>(), 8.0);
  EXPECT_DOUBLE_EQ(k["iodine_mg"].get<double>(), 2400.0);
  EXPECT_EQ(k["injections"], 2);
  ASSERT_EQ(k["vessels"].size(), 2u);
  EXPECT_EQ(k["vessels"][0]["label"], 1);
  EXPECT_DOUBLE_EQ(k["vessels"][1]["ml"].get<double>(), 6.0);
  ASSERT_EQ(r["devices"].size(), 1u);
  EXPECT_EQ(r["devices"][0]["id"], "wire1");
  EXPECT_EQ(r["devices"][0]["kind"], "guidewire");

  // Ended, it is kept: the same totals, its end and why.
  ASSERT_EQ(http_request(d.url(), "DELETE", "/v1/sessions/" + id).status, 204);
  const json kept = get_json(d.url(), "/v1/records/" + id);
  EXPECT_EQ(kept["live"], false);
  EXPECT_EQ(kept["end_reason"], "deleted");
  EXPECT_GT(kept["ended"].get<std::string>(), kept["started"].get<std::string>());
  EXPECT_EQ(kept["pulses"], r["pulses"]);
  EXPECT_EQ(kept["events"], r["events"]);
  EXPECT_EQ(kept["contrast"], r["contrast"]);
  EXPECT_EQ(get_json(d.url(), "/v1/sessions/" + id + "/record")["pulses"], r["pulses"]);
  const json list = get_json(d.url(), "/v1/records")["records"];
  ASSERT_EQ(list.size(), 1u) << list;
  EXPECT_EQ(list[0]["id"], id);
  EXPECT_EQ(list[0]["live"], false);
  EXPECT_EQ(list[0]["pulses"], r["pulses"]);
  EXPECT_DOUBLE_EQ(list[0]["contrast_ml"].get<double>(), 8.0);
  EXPECT_EQ(list[0]["href"], "/v1/records/" + id);
  EXPECT_EQ(refusal(http_request(d.url(), "GET", "/v1/records/no-such-record")),
            (std::pair<int, std::string>{404, "id"}));
  EXPECT_EQ(http_request(d.url(), "DELETE", "/v1/records/" + id).status, 405);
  EXPECT_EQ(d.stop(), 0);
}

// Records are the trainee's: another trainee cannot see one, or tell it exists, live or ended;
// an operator sees all. A hostile id (bytes that are not UTF-8, a long one) is refused by name.
TEST(Records, OnlyTheOwnerAndTheOperatorsSeeARecord) {
  const fs::path dir = scratch("records-auth");
  Daemon d({"--auth-token-file", token_file(dir).string()});
  const std::string op = "op-0123456789abcdef", alice = "alice-0123456789abcdef",
                    bob = "bob-0123456789abcdef";
  auto as = [&](const std::string& token, const std::string& method, const std::string& target) {
    return http_request(d.url(), method, target, "", "application/json", 10, token);
  };
  auto r =
      http_request(d.url(), "POST", "/v1/sessions",
                   R"({"fps":10,"detector":{"cols":32,"rows":32}})", "application/json", 10, alice);
  ASSERT_EQ(r.status, 201) << r.body;
  const std::string id = json::parse(r.body)["id"];
  using P = std::pair<int, std::string>;
  for (int ended = 0; ended < 2; ++ended) {
    SCOPED_TRACE(ended ? "ended" : "live");
    EXPECT_EQ(as(alice, "GET", "/v1/records/" + id).status, 200);
    EXPECT_EQ(as(alice, "GET", "/v1/sessions/" + id + "/record").status, 200);
    EXPECT_EQ(json::parse(as(op, "GET", "/v1/records/" + id).body)["owner"], "alice");
    EXPECT_EQ(refusal(as(bob, "GET", "/v1/records/" + id)), (P{404, "id"}));
    EXPECT_EQ(refusal(as(bob, "GET", "/v1/sessions/" + id + "/record")), (P{404, "id"}));
    EXPECT_EQ(refusal(as(bob, "GET", "/v1/records/" + id + "/rdsr")), (P{404, "id"}));
    const auto rdsr = as(alice, "GET", "/v1/records/" + id + "/rdsr");
    EXPECT_EQ(rdsr.status, 200);
    EXPECT_EQ(rdsr.content_type, "application/dicom");
    EXPECT_EQ(rdsr.body.substr(128, 4), "DICM");
    EXPECT_EQ(json::parse(as(bob, "GET", "/v1/records").body)["records"].size(), 0u);
    EXPECT_EQ(json::parse(as(alice, "GET", "/v1/records").body)["records"].size(), 1u);
    EXPECT_EQ(json::parse(as(op, "GET", "/v1/records").body)["records"].size(), 1u);
    EXPECT_EQ(refusal(as("", "GET", "/v1/records/" + id)), (P{401, "Authorization"}));
    if (!ended) ASSERT_EQ(as(alice, "DELETE", "/v1/sessions/" + id).status, 204);
  }
  for (const std::string& target : {"/v1/records/%FF%FE" + std::string(3000, 'x'),
                                    "/v1/records/%FF%FE" + std::string(3000, 'x') + "/rdsr",
                                    std::string("/v1/records/..%2F..%2Fetc%2Fpasswd/rdsr")}) {
    const auto bad = as(op, "GET", target);
    EXPECT_EQ(refusal(bad), (P{404, "id"})) << target;
    EXPECT_TRUE(json::accept(bad.body)) << "the refusal is valid JSON (UTF-8)";
  }
  EXPECT_EQ(d.stop(), 0);
}

// With --state-dir the ended sessions' records outlive the process: a session deleted and one
// ended by the shutdown are both there after a restart, whole, and the dose report of one is the
// same file (the same instance) as before.
TEST(Records, AStateDirKeepsTheRecordsAcrossARestart) {
  const fs::path dir = scratch("state") / "state";  // made by fluorod
  std::string deleted, shut;
  json before;
  std::string rdsr;
  {
    Daemon d({"--state-dir", dir.string()});
    Collector c;
    c.keep_payloads = false;
    SessionSpec spec = small_spec(32, 20, protocol::PixelFormat::raw16);
    spec.record = true;
    {
      SessionClient s(d.url(), spec, c.handlers());
      deleted = s.session_id();
      ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 6; }));
      ASSERT_EQ(http_request(d.url(), "DELETE", "/v1/sessions/" + deleted).status, 204);
    }
    before = get_json(d.url(), "/v1/records/" + deleted);
    rdsr = http_request(d.url(), "GET", "/v1/records/" + deleted + "/rdsr").body;
    Collector c2;
    SessionClient s2(d.url(), small_spec(32, 20, protocol::PixelFormat::raw16), c2.handlers());
    shut = s2.session_id();
    ASSERT_TRUE(c2.wait([&] { return c2.frames.size() >= 3; }));
    EXPECT_EQ(d.stop(), 0);  // ends the second session: its record is kept as it ends
  }
  EXPECT_TRUE(fs::exists(dir / "records.sqlite3"));
  Daemon d({"--state-dir", dir.string()});
  const json list = get_json(d.url(), "/v1/records")["records"];
  ASSERT_EQ(list.size(), 2u) << list;
  EXPECT_EQ(list[0]["id"], deleted);
  EXPECT_EQ(list[1]["id"], shut);
  const json after = get_json(d.url(), "/v1/records/" + deleted);
  EXPECT_EQ(after, before);
  EXPECT_GT(after["pulses"].get<int>(), 5);
  EXPECT_EQ(after["runs"].size(), 1u);
  const json ended = get_json(d.url(), "/v1/records/" + shut);
  EXPECT_EQ(ended["end_reason"], "server shutting down");
  EXPECT_GT(ended["pulses"].get<int>(), 2);
  EXPECT_TRUE(http_request(d.url(), "GET", "/v1/records/" + deleted + "/rdsr").body == rdsr)
      << "the same dose report, byte for byte, after the restart";
  EXPECT_EQ(metric(d.url(), "fluoro_record_write_errors_total"), 0);
  EXPECT_EQ(d.stop(), 0);
}

// A state directory that is not what it should be stops fluorod at its start, naming the file
// and what is wrong: not a database, a link to another file, a schema a newer fluorod wrote.
TEST(Records, AHostileStateDirIsRefusedAtTheStartByName) {
  if (std::system("command -v sqlite3 > /dev/null") != 0)
    FAIL() << "sqlite3 is not installed (scripts/install-deps.sh --test)";
  const auto refused = [](const fs::path& dir) -> std::string {
    try {
      Daemon d({"--state-dir", dir.string()});
      d.stop();
      return "";
    } catch (const std::exception& e) {
      return e.what();
    }
  };
  const fs::path base = scratch("state-hostile");
  const fs::path garbage = base / "garbage";
  fs::create_directories(garbage);
  std::ofstream(garbage / "records.sqlite3") << std::string(4096, 'x');
  std::string why = refused(garbage);
  EXPECT_NE(why.find("records.sqlite3: file is not a database"), std::string::npos) << why;

  const fs::path linked = base / "linked";
  fs::create_directories(linked);
  std::ofstream(base / "elsewhere") << "";
  fs::create_symlink(base / "elsewhere", linked / "records.sqlite3");
  why = refused(linked);
  EXPECT_NE(why.find("records.sqlite3"), std::string::npos) << why;
  EXPECT_EQ(fs::file_size(base / "elsewhere"), 0u) << "the link's target is untouched";

  const fs::path newer = base / "newer";
  fs::create_directories(newer);
  ASSERT_EQ(std::system(("sqlite3 " + (newer / "records.sqlite3").string() +
                         " 'PRAGMA user_version = 99' > /dev/null")
                            .c_str()),
            0);
  why = refused(newer);
  EXPECT_NE(why.find("its schema is version 99, newer than this fluorod's 2"), std::string::npos)
      << why;
}

}  // namespace
}  // namespace fluoro::test
