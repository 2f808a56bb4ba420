// Two nodes behind HAProxy (docker/haproxy-config.sh, the config the compose file uses too).
#include "support/daemon.h"

namespace fluoro::test {
namespace {

class Proxy {
 public:
  Proxy(const std::vector<const Daemon*>& nodes, const std::vector<std::string>& ids) {
    const fs::path dir = scratch("haproxy");
    const int port = 20000 + ::getpid() % 20000;
    url_ = "http://127.0.0.1:" + std::to_string(port);
    std::string cmd =
        std::string("bash ") + HAPROXY_CONFIG_SCRIPT + " 127.0.0.1:" + std::to_string(port);
    for (std::size_t k = 0; k < nodes.size(); ++k)
      cmd += " " + ids[k] + "=" + nodes[k]->url().substr(7);
    cmd += " > " + (dir / "haproxy.cfg").string();
    if (std::system(cmd.c_str()) != 0) throw std::runtime_error("haproxy-config.sh failed: " + cmd);
    std::vector<std::string> args = {"haproxy", "-db", "-f", (dir / "haproxy.cfg").string()};
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    if (posix_spawnp(&pid_, "haproxy", nullptr, nullptr, argv.data(), environ) != 0)
      throw std::runtime_error("cannot start haproxy");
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

 private:
  pid_t pid_ = -1;
  std::string url_;
};

bool have_haproxy() { return std::system("command -v haproxy > /dev/null 2>&1") == 0; }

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
  ASSERT_TRUE(on_n1.wait(
      [&] {
        return std::any_of(on_n1.events.begin(), on_n1.events.end(),
                           [](auto& e) { return e.type == "recreated"; });
      },
      15s))
      << "the client on the dead node did not recreate its session";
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

// Hostile input (issue 11, docs/SECURITY.md): each attack gets a definite, well-formed answer and
// the daemon keeps serving.

}  // namespace
}  // namespace fluoro::test
