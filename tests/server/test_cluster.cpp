// Two nodes behind HAProxy (docker/haproxy-config.sh, the config the compose file uses too).
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>

#include <ctime>
#include <map>
#include <set>

#include "support/daemon.h"
#include "support/postgres.h"

namespace fluoro::test {
namespace {

class Proxy {
 public:
  // `send_proxy`: a PROXY v2 header on each connection to a node (haproxy-config.sh --send-proxy).
  Proxy(const std::vector<const Daemon*>& nodes, const std::vector<std::string>& ids,
        bool send_proxy = false) {
    const fs::path dir = scratch("haproxy");
    port_ = 20000 + ::getpid() % 20000;
    const int port = port_;
    url_ = "http://127.0.0.1:" + std::to_string(port);
    std::string cmd = std::string("bash ") + HAPROXY_CONFIG_SCRIPT +
                      (send_proxy ? " --send-proxy" : "") + " 127.0.0.1:" + std::to_string(port);
    for (std::size_t k = 0; k < nodes.size(); ++k)
      cmd += " " + ids[k] + "=" + nodes[k]->url().substr(7);
    cmd += " > " + (dir / "haproxy.cfg").string();
    if (std::system(cmd.c_str()) != 0) throw std::runtime_error("haproxy-config.sh failed: " + cmd);
    pid_ = spawn({"haproxy", "-db", "-f", (dir / "haproxy.cfg").string()});
    // Up once both nodes answer through it.
    for (int i = 0; i < 100; ++i) {
      std::this_thread::sleep_for(100ms);
      try {
        if (http_request(url_, "GET", "/healthz", "", "", 1.0).status == 200) return;
      } catch (const std::exception&) {
      }
    }
    throw std::runtime_error("haproxy did not come up");
  }
  ~Proxy() {
    kill(pid_, SIGTERM);
    waitpid(pid_, nullptr, 0);
  }
  const std::string& url() const { return url_; }
  int port() const { return port_; }

 private:
  pid_t pid_ = -1;
  int port_ = 0;
  std::string url_;
};

bool have_haproxy() { return std::system("command -v haproxy > /dev/null 2>&1") == 0; }

// Waits (15 s at most) for the client's "recreated" event: its session was made again.
bool recreated(Collector& c) {
  return c.wait(
      [&] {
        return std::any_of(c.events.begin(), c.events.end(),
                           [](auto& e) { return e.type == "recreated"; });
      },
      15s);
}

std::string node_of(const std::string& session_id) {
  return session_id.substr(0, session_id.find('-'));
}

// ---- Contrast and realism -------------------------------------------------------------------

TEST(Cluster, SessionsSpreadOverTwoNodesAndSurviveTheLossOfOne) {
  if (!have_haproxy())
    GTEST_SKIP() << "haproxy is not installed (scripts/install-deps.sh --test installs it)";
  Daemon n1({"--node-id", "n1"}, scratch("n1"));
  Daemon n2({"--node-id", "n2"}, scratch("n2"));
  Proxy proxy({&n1, &n2}, {"n1", "n2"});

  // The load-test harness through HAProxy: sessions on both nodes, every one with frames.
  const fs::path out = scratch("cluster-loadtest") / "report.json";
  const std::string cmd = std::string(LOADTEST_PATH) + " --url " + proxy.url() +
                          " --sessions 6 --fps 10 --duration 3 --size 96x96 --json " + out.string();
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
  std::ifstream in(out);
  const json r = json::parse(in);
  std::map<std::string, int> per_node;
  for (const auto& s : r["per_session"]) {
    EXPECT_GT(s["frames"].get<double>(), 10.0) << s.dump();
    per_node[node_of(s["id"])]++;
  }
  std::printf("sessions per node: n1 %d, n2 %d\n", per_node["n1"], per_node["n2"]);
  EXPECT_GE(per_node["n1"], 2);
  EXPECT_GE(per_node["n2"], 2);

  // One client on each node; node 1 dies. Its client recreates the session on node 2, the
  // other client's frames go on untouched.
  SessionClient::Options recreate;
  recreate.recreate = true;
  Collector a, b;
  a.keep_payloads = b.keep_payloads = false;
  auto ca =
      std::make_unique<SessionClient>(proxy.url(), small_spec(64, 20), a.handlers(), recreate);
  auto cb =
      std::make_unique<SessionClient>(proxy.url(), small_spec(64, 20), b.handlers(), recreate);
  ASSERT_NE(node_of(ca->session_id()), node_of(cb->session_id()))
      << "leastconn put both on one node";
  Collector& on_n1 = node_of(ca->session_id()) == "n1" ? a : b;
  Collector& on_n2 = &on_n1 == &a ? b : a;
  SessionClient& lost = &on_n1 == &a ? *ca : *cb;
  protocol::Pose pose;
  pose.primary_deg = 25;
  lost.send(pose);
  ASSERT_TRUE(on_n1.wait([&] { return on_n1.frames.size() >= 5; }));
  ASSERT_TRUE(on_n2.wait([&] { return on_n2.frames.size() >= 5; }));
  kill(n1.pid(), SIGKILL);
  const double t_kill = protocol::steady_seconds();
  ASSERT_TRUE(recreated(on_n1)) << "the client on the dead node did not recreate its session";
  const double t_back = protocol::steady_seconds();
  EXPECT_EQ(node_of(lost.session_id()), "n2");
  const std::size_t n = on_n1.frame_count();
  EXPECT_TRUE(on_n1.wait([&] { return on_n1.frames.size() >= n + 5; }))
      << "no frames after recreating";
  const json restored = get_json(proxy.url(), "/v1/sessions/" + lost.session_id());
  EXPECT_EQ(restored["pose"]["primary_deg"], 25.0) << "the recreated session lost its pose";
  std::printf("node 1 killed: its session was back on n2 after %.2f s\n", t_back - t_kill);
  std::lock_guard lock(on_n2.mutex);
  double worst = 0;
  for (std::size_t k = 1; k < on_n2.frames.size(); ++k)
    if (on_n2.frames[k].received_s > t_kill)
      worst = std::max(worst, on_n2.frames[k].received_s - on_n2.frames[k - 1].received_s);
  std::printf("the session on node 2: longest frame gap after the kill %.0f ms (50 ms period)\n",
              worst * 1e3);
  EXPECT_LT(worst, 0.5);
  EXPECT_TRUE(std::none_of(on_n2.events.begin(), on_n2.events.end(),
                           [](auto& e) { return e.type == "recreated"; }));
}

// A TCP connection from `source` (an address of 127/8: each a client of its own) to port on
// loopback, `request` written and the answer's head read. The socket stays open while it lives.
struct Held {
  int fd = -1;
  int status = 0;  // the answer's, 0 when none came
  std::string head;
  Held(const std::string& source, int port, const std::string& request) {
    fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_in from{}, to{};
    from.sin_family = to.sin_family = AF_INET;
    inet_pton(AF_INET, source.c_str(), &from.sin_addr);
    inet_pton(AF_INET, "127.0.0.1", &to.sin_addr);
    to.sin_port = htons(std::uint16_t(port));
    timeval t{5, 0};
    setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &t, sizeof t);
    if (::bind(fd, reinterpret_cast<sockaddr*>(&from), sizeof from) != 0 ||
        ::connect(fd, reinterpret_cast<sockaddr*>(&to), sizeof to) != 0 ||
        ::send(fd, request.data(), request.size(), MSG_NOSIGNAL) != ssize_t(request.size()))
      return;
    char buf[4096];
    while (head.find("\r\n\r\n") == std::string::npos && head.size() < 8192) {
      const ssize_t n = ::recv(fd, buf, sizeof buf, 0);
      if (n <= 0) break;
      head.append(buf, std::size_t(n));
    }
    if (head.rfind("HTTP/1.", 0) == 0 && head.size() > 12) status = std::atoi(head.c_str() + 9);
  }
  ~Held() { ::close(fd); }
  Held(const Held&) = delete;
  Held& operator=(const Held&) = delete;
};

std::string get(const std::string& target) {
  return "GET " + target + " HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n";
}

// Behind HAProxy with its PROXY v2 header (--send-proxy; the node --trusted-proxy 127.0.0.1),
// every client counts as itself: 10 clients (10 addresses of 127/8) with 8 MJPEG viewers each,
// 80 through the one proxy, are all answered under a per-address cap of 10, where the proxy's
// one address would have had 10. The cap still holds each client: its 11th connection gets 503.
// HAProxy's health checks (LOCAL) count against no cap: with the proxy host's own address at its
// cap, the node stays up behind it. And the node's log names the real clients.
TEST(Cluster, EightyViewersThroughHaproxyCountAsTheirOwnClients) {
  if (!have_haproxy())
    GTEST_SKIP() << "haproxy is not installed (scripts/install-deps.sh --test installs it)";
  Daemon node({"--node-id", "n1", "--trusted-proxy", "127.0.0.1", "--max-connections-per-ip", "10"},
              scratch("proxied"));
  Proxy proxy({&node}, {"n1"}, true);
  std::vector<std::string> ids;
  for (int k = 0; k < 10; ++k)
    ids.push_back(
        create_session(proxy.url(), R"({"detector": {"cols": 32, "rows": 32}, "fps": 5})"));
  std::vector<std::unique_ptr<Held>> viewers;
  for (int k = 0; k < 10; ++k)
    for (int v = 0; v < 8; ++v)
      viewers.push_back(std::make_unique<Held>("127.0.1." + std::to_string(k + 1), proxy.port(),
                                               get("/v1/sessions/" + ids[k] + "/mjpeg")));
  int answered = 0;
  for (const auto& h : viewers) answered += h->status == 200;
  EXPECT_EQ(answered, 80) << viewers.back()->head;
  EXPECT_EQ(get_json(proxy.url(), "/v1/sessions/" + ids[0])["connections"], 8);
  EXPECT_NE(node.log().find("remote=127.0.1.7:"), std::string::npos)
      << "the log names the client, not the proxy";
  // One client's 11th stream is over its own cap (two more sessions: 8 viewers a session).
  const std::string a =
      create_session(proxy.url(), R"({"detector": {"cols": 32, "rows": 32}, "fps": 5})");
  const std::string b =
      create_session(proxy.url(), R"({"detector": {"cols": 32, "rows": 32}, "fps": 5})");
  std::vector<std::unique_ptr<Held>> one;
  for (int k = 0; k < 11; ++k)
    one.push_back(std::make_unique<Held>("127.0.2.1", proxy.port(),
                                         get("/v1/sessions/" + (k % 2 ? a : b) + "/mjpeg")));
  int ok = 0, busy = 0;
  for (const auto& h : one) {
    ok += h->status == 200;
    busy += h->status == 503;
  }
  EXPECT_EQ(ok, 10);
  EXPECT_EQ(busy, 1);
  EXPECT_NE(one.back()->head.find("too many connections"), std::string::npos) << one.back()->head;
  // The proxy host's own connections fill its address's cap; HAProxy's checks still pass (the
  // node would be marked down after 2 failed checks, 1 s).
  std::vector<std::unique_ptr<Held>> own;
  for (int k = 0; k < 10; ++k)
    own.push_back(
        std::make_unique<Held>("127.0.0.1", std::stoi(node.url().substr(17)), get("/healthz")));
  EXPECT_EQ(Held("127.0.0.1", std::stoi(node.url().substr(17)), get("/healthz")).status, 503);
  std::this_thread::sleep_for(2s);
  for (int k = 0; k < 5; ++k) {
    EXPECT_EQ(Held("127.0.3.1", proxy.port(), get("/healthz")).status, 200)
        << "HAProxy took the node out: its checks were refused";
    std::this_thread::sleep_for(200ms);
  }
  own.clear();
  EXPECT_EQ(node.stop(), 0);
}

// A PROXY v2 header: 16 fixed bytes (version/command, family, length) and the address block.
std::string proxy_v2(std::uint8_t ver_cmd, const std::string& source, std::uint16_t port,
                     std::size_t claimed = 12) {
  std::string h("\r\n\r\n\0\r\nQUIT\n", 12);
  h += char(ver_cmd);
  h += char(0x11);  // TCP over IPv4
  h += char(claimed >> 8);
  h += char(claimed & 0xFF);
  in_addr a{};
  inet_pton(AF_INET, source.c_str(), &a);
  h.append(reinterpret_cast<const char*>(&a), 4);
  inet_pton(AF_INET, "127.0.0.1", &a);
  h.append(reinterpret_cast<const char*>(&a), 4);
  h += char(port >> 8);
  h += char(port & 0xFF);
  h += std::string("\x1f\x90", 2);
  return h;
}

// Hostile PROXY headers from a trusted address close their own connection, logged by name; a
// good one names the client in the log; from an address not trusted the same bytes are no header
// (not HTTP: closed), so nobody else can claim to be another client. The node serves on.
TEST(Cluster, AHostileProxyHeaderClosesOnlyItsConnection) {
  Daemon node({"--trusted-proxy", "127.0.0.1"}, scratch("proxy-hostile"));
  const int port = std::stoi(node.url().substr(17));
  const Held good("127.0.0.1", port, proxy_v2(0x21, "198.51.100.9", 40000) + get("/healthz"));
  EXPECT_EQ(good.status, 200) << good.head;
  EXPECT_EQ(Held("127.0.0.1", port, get("/healthz")).status, 200) << "no header: the proxy's own";
  EXPECT_EQ(Held("127.0.0.1", port, proxy_v2(0x11, "198.51.100.9", 1) + get("/healthz")).status, 0);
  EXPECT_EQ(Held("127.0.0.1", port, proxy_v2(0x21, "198.51.100.9", 1, 4000)).status, 0);
  const auto t0 = std::chrono::steady_clock::now();
  EXPECT_EQ(Held("127.0.0.1", port, proxy_v2(0x21, "198.51.100.9", 1, 100)).status, 0)
      << "a header that lies about its length waits, then closes";
  const double waited =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_GT(waited, 4.0);
  EXPECT_LT(waited, 5.0 + 1.0);
  // Not from a trusted proxy: the header is bytes that are not HTTP, the connection closed.
  const Held untrusted("127.0.0.9", port, proxy_v2(0x21, "198.51.100.7", 1) + get("/healthz"));
  EXPECT_EQ(untrusted.status, 0) << untrusted.head;
  EXPECT_EQ(get_json(node.url(), "/healthz")["status"], "ok");
  const std::string log = node.log();
  EXPECT_NE(log.find("remote=198.51.100.9:40000"), std::string::npos) << log;
  EXPECT_EQ(log.find("198.51.100.7"), std::string::npos) << "an untrusted header is never read";
  EXPECT_NE(log.find("PROXY protocol version 1 (only 2 is taken)"), std::string::npos);
  EXPECT_NE(log.find("a PROXY header of 4000 bytes (at most 1024)"), std::string::npos);
  EXPECT_NE(log.find("no PROXY header within 5 s"), std::string::npos);
  EXPECT_EQ(node.stop(), 0);
  try {
    Daemon wrong({"--trusted-proxy", "haproxy.local"}, scratch("proxy-name"));
    ADD_FAILURE() << "fluorod started with a proxy's name";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("trusted-proxy: 'haproxy.local' is not an IP address"),
              std::string::npos)
        << e.what();
  }
}

// Hostile input (issue 11, docs/SECURITY.md): each attack gets a definite, well-formed answer and
// the daemon keeps serving.

// The server's ISO 8601 UTC form ("2026-12-24T18:00:00.123Z"), which sorts as time does.
std::string iso_of(std::chrono::system_clock::time_point t) {
  const std::time_t secs = std::chrono::system_clock::to_time_t(t);
  std::tm tm{};
  gmtime_r(&secs, &tm);
  char buf[48];
  const std::size_t n = std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%S", &tm);
  const auto ms =
      std::chrono::duration_cast<std::chrono::milliseconds>(t.time_since_epoch()).count() % 1000;
  std::snprintf(buf + n, sizeof buf - n, ".%03dZ", int(ms));
  return buf;
}

// A node lost mid-run, nothing lost (issue 31): two nodes behind HAProxy share PostgreSQL; the
// session's node is killed (SIGKILL) while it records its second run. Its client recreates the
// session on the other node, which continues the same record: the dose and fluoroscopy time
// of the lost part are within one checkpoint (a second of pulses) of the last truth read before
// the kill, the finished run is there once, no run number twice, and the record ends on the
// node that continued it with the same id.
TEST(Cluster, ANodeKilledMidRunLosesNoRecord) {
  if (!have_haproxy())
    GTEST_SKIP() << "haproxy is not installed (scripts/install-deps.sh --test installs it)";
  if (!have_postgres()) FAIL() << "postgresql is not installed (scripts/install-deps.sh --test)";
  Postgres pg(scratch("pg-cluster"), 60000 + ::getpid() % 5000);
  const std::map<std::string, fs::path> states = {{"n1", scratch("n1-state")},
                                                  {"n2", scratch("n2-state")}};
  Daemon n1({"--node-id", "n1", "--database", pg.url(), "--state-dir", states.at("n1")},
            scratch("n1"));
  Daemon n2({"--node-id", "n2", "--database", pg.url(), "--state-dir", states.at("n2")},
            scratch("n2"));
  Proxy proxy({&n1, &n2}, {"n1", "n2"});
  SessionClient::Options recreate;
  recreate.recreate = true;
  Collector c;
  c.keep_payloads = false;
  SessionSpec spec = small_spec(32, 20, protocol::PixelFormat::raw16);
  spec.stream = protocol::StreamMode::pedal;
  spec.pedal = false;
  SessionClient s(proxy.url(), spec, c.handlers(), recreate);
  const std::string record_id = s.session_id();
  const std::string lost_node = node_of(record_id);
  Daemon& doomed = lost_node == "n1" ? n1 : n2;
  const auto acked = [&](std::uint64_t seq) {
    return c.wait_event([&](const protocol::Event& e) { return e.seq == seq; });
  };
  // Fluoroscopy, run 1 (finished), then run 2, killed half-way.
  ASSERT_TRUE(acked(s.send(protocol::Pedal{true})));
  std::this_thread::sleep_for(600ms);
  ASSERT_TRUE(acked(s.send(protocol::Pedal{false})));
  ASSERT_TRUE(acked(s.send(protocol::Record{true})));
  ASSERT_TRUE(acked(s.send(protocol::Pedal{true})));
  std::this_thread::sleep_for(600ms);
  ASSERT_TRUE(acked(s.send(protocol::Pedal{false})));
  ASSERT_TRUE(acked(s.send(protocol::Pedal{true})));  // run 2
  // Run 1 ended: its file within two seconds, while run 2 records.
  const fs::path& state = states.at(lost_node);  // scratch() would empty it
  ASSERT_TRUE(until([&] { return fs::exists(state / "runs" / record_id / "1.dcm"); }, 5s));
  json truth;
  for (int i = 0; i < 8; ++i) {  // 1.6 s of run 2: a checkpoint or more has it
    truth = get_json(doomed.url(), "/v1/sessions/" + record_id + "/record");
    std::this_thread::sleep_for(200ms);
  }
  const auto wall_kill = std::chrono::system_clock::now();
  kill(doomed.pid(), SIGKILL);
  ASSERT_TRUE(recreated(c)) << "the client did not recreate its session";
  ASSERT_NE(node_of(s.session_id()), lost_node);
  const std::size_t frames = c.frame_count();
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= frames + 10; })) << "no frames after";
  ASSERT_TRUE(acked(s.send(protocol::Pedal{false})));
  std::this_thread::sleep_for(200ms);
  Daemon& survivor = lost_node == "n1" ? n2 : n1;
  const json r = get_json(survivor.url(), "/v1/sessions/" + s.session_id() + "/record");
  std::printf("truth before the kill: %d pulses, %.4f mGy; continued: %s\n",
              truth["pulses"].get<int>(), truth["air_kerma_mgy"].get<double>(),
              r.dump().substr(0, 400).c_str());
  EXPECT_EQ(r["id"], record_id) << "the same record";
  EXPECT_EQ(r["session"], s.session_id());
  EXPECT_EQ(r["continued_from"], lost_node);
  EXPECT_EQ(r["started"], truth["started"]);
  EXPECT_EQ(r["dicom"]["study_uid"], truth["dicom"]["study_uid"]);
  // The lost part: the events that began before the kill.
  const std::string kill_iso = iso_of(wall_kill);
  double lost_pulses = 0, lost_kerma = 0, lost_time = 0;
  for (const json& e : r["events"])
    if (e["started"].get<std::string>() < kill_iso) {
      lost_pulses += e["pulses"].get<double>();
      lost_kerma += e["air_kerma_mgy"].get<double>();
      lost_time += e["time_s"].get<double>();
    }
  const double truth_pulses = truth["pulses"].get<double>();
  // Within one checkpoint (a second: 20 pulses) of the truth, which was read up to 200 ms (4
  // pulses) before the kill.
  EXPECT_GE(lost_pulses, truth_pulses - 20 - 1) << r["events"];
  EXPECT_LE(lost_pulses, truth_pulses + 4 + 1) << r["events"];
  const double per_pulse = truth["air_kerma_mgy"].get<double>() / truth_pulses;
  EXPECT_NEAR(lost_kerma, lost_pulses * per_pulse, 1e-6 * lost_pulses);
  EXPECT_NEAR(lost_time, lost_pulses / 20, 1e-9);
  // The totals go on from the lost part's: every pulse counted once.
  double all = 0;
  for (const json& e : r["events"]) all += e["pulses"].get<double>();
  EXPECT_EQ(all, r["pulses"].get<double>());
  EXPECT_GT(r["pulses"].get<double>(), lost_pulses) << "no pulses counted after the recreation";
  // Run 1 finished before the kill: there once; run 2 (cut by the kill) after it; the new
  // node's runs numbered on. No number twice.
  std::set<int> numbers;
  for (const json& run : r["runs"]) EXPECT_TRUE(numbers.insert(run["run"].get<int>()).second);
  ASSERT_GE(r["runs"].size(), 2u) << r["runs"];
  EXPECT_EQ(r["runs"][0]["run"], 1);
  EXPECT_EQ(r["runs"][0]["frames"], truth["runs"][0]["frames"]);
  EXPECT_EQ(r["runs"][0]["recorded_on"], lost_node);
  EXPECT_EQ(r["runs"][1]["run"], 2);
  // Ended on the survivor: the same record id, through the proxy (its prefix names the dead
  // node, so HAProxy balances it to the live one).
  s.close();
  ASSERT_EQ(
      http_request(proxy.url(), "DELETE", "/v1/sessions/" + s.session_id(), "", "", 10.0).status,
      204);
  const json ended = get_json(proxy.url(), "/v1/records/" + record_id);
  EXPECT_EQ(ended["live"], false);
  EXPECT_GE(ended["pulses"].get<int>(), r["pulses"].get<int>());
  EXPECT_EQ(pg.sql("SELECT count(*), bool_or(live) FROM records WHERE id = '" + record_id + "'"),
            "1|f");
  // Run 1's file stayed on the lost node's disk: the survivor says where; the lost node,
  // started again on its --state-dir, serves it with the frames the record counts.
  const auto elsewhere =
      http_request(survivor.url(), "GET", "/v1/records/" + record_id + "/runs/1", "", "", 10.0);
  EXPECT_EQ(refusal(elsewhere), std::make_pair(404, std::string("run")));
  EXPECT_NE(elsewhere.body.find("recorded on node '" + lost_node + "'"), std::string::npos)
      << elsewhere.body;
  Daemon again({"--node-id", lost_node, "--database", pg.url(), "--state-dir", state.string()},
               scratch(lost_node + "-again"));
  const auto run1 =
      http_request(again.url(), "GET", "/v1/records/" + record_id + "/runs/1", "", "", 10.0);
  ASSERT_EQ(run1.status, 200) << run1.body;
  const int frames1 = truth["runs"][0]["frames"];
  EXPECT_EQ(run1.body.substr(128, 4), "DICM");
  EXPECT_GT(run1.body.size(), std::size_t(frames1) * 32 * 32 * 2) << "run 1's frames";
  const json there = get_json(again.url(), "/v1/records/" + record_id);
  EXPECT_EQ(there["runs"][0]["stored"], true);
  EXPECT_EQ(there["runs"][1]["stored"], false) << "run 2, cut by the kill";
}

}  // namespace
}  // namespace fluoro::test
