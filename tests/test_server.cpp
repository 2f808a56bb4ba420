// fluorod end to end: a real daemon process on an ephemeral loopback port, real sockets, the
// protocol library's client, real CT files. Rates are checked with a tolerance over seconds;
// speed is never asserted.
#include <gtest/gtest.h>

#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <sstream>
#include <thread>

#include <boost/asio/connect.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/websocket.hpp>
#include <nlohmann/json.hpp>

#include "fluoro/protocol/client.h"
#include "fluoro/renderer/detector.h"
#include "fluoro/renderer/phantom.h"
#include "fluoro/renderer/spectrum.h"
#include "fluoro/renderer/volume_io.h"

extern char** environ;

namespace fluoro::test {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;
using nlohmann::json;
using protocol::http_request;
using protocol::SessionClient;
using protocol::SessionSpec;

std::string data_dir() {
  const char* d = std::getenv("FLUORO_DATA_DIR");
  return d && *d ? d : FLUORO_DATA_DIR_DEFAULT;
}

fs::path scratch(const std::string& name) {
  fs::path p =
      fs::temp_directory_path() / ("fluoro-test-" + std::to_string(::getpid()) + "-" + name);
  fs::remove_all(p);
  fs::create_directories(p);
  return p;
}

// RSS bounds hold for fluorod itself; under a sanitizer its shadow memory and quarantine count.
bool rss_bounds() {
  const char* v = std::getenv("FLUORO_RSS_BOUNDS");
  const bool on = !v || std::string(v) != "off";
  if (!on) std::printf("(RSS bound not checked: a sanitized daemon)\n");
  return on;
}

// The daemon under test: $FLUOROD (a sanitized build: tests/CMakeLists.txt asan.*, tsan.*), or
// the one built beside this test.
std::string fluorod_path() {
  const char* p = std::getenv("FLUOROD");
  return p && *p ? p : FLUOROD_PATH;
}

// One fluorod process, stopped (SIGTERM) when the object goes.
class Daemon {
 public:
  explicit Daemon(std::vector<std::string> args, const fs::path& dir = scratch("daemon"))
      : dir_(dir) {
    port_file_ = dir_ / "port";
    log_ = dir_ / "fluorod.log";
    std::vector<std::string> all = {fluorod_path(),      "--port",      "0",    "--port-file",
                                    port_file_.string(), "--log-level", "debug"};
    all.insert(all.end(), args.begin(), args.end());
    std::vector<char*> argv;
    for (auto& a : all) argv.push_back(a.data());
    argv.push_back(nullptr);
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_addopen(&fa, 2, log_.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    posix_spawn_file_actions_addopen(&fa, 1, "/dev/null", O_WRONLY, 0);
    if (posix_spawn(&pid_, argv[0], &fa, nullptr, argv.data(), environ) != 0)
      throw std::runtime_error("spawn fluorod");
    posix_spawn_file_actions_destroy(&fa);
    for (int i = 0; i < 300 && !fs::exists(port_file_); ++i) {
      int status;
      if (waitpid(pid_, &status, WNOHANG) == pid_) {
        pid_ = -1;
        throw std::runtime_error("fluorod exited at start:\n" + log());
      }
      std::this_thread::sleep_for(50ms);
    }
    std::ifstream in(port_file_);
    int port = 0;
    in >> port;
    if (port <= 0) throw std::runtime_error("fluorod did not start:\n" + log());
    url_ = "http://127.0.0.1:" + std::to_string(port);
  }
  ~Daemon() {
    if (pid_ > 0) stop();
  }
  const std::string& url() const { return url_; }
  pid_t pid() const { return pid_; }
  std::string log() const {
    std::ifstream in(log_);
    return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  }
  // SIGTERM, then the exit status (-1 when it had to be killed after timeout_s). A sanitized
  // fluorod (scripts/sanitizers.sh) that reported anything fails the test here.
  int stop(double timeout_s = 30) {
    kill(pid_, SIGTERM);
    int code = -1;
    for (int i = 0; i < timeout_s * 50 && pid_ > 0; ++i) {
      int status = 0;
      if (waitpid(pid_, &status, WNOHANG) == pid_) {
        pid_ = -1;
        code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
      } else {
        std::this_thread::sleep_for(20ms);
      }
    }
    if (pid_ > 0) {
      kill(pid_, SIGKILL);
      waitpid(pid_, nullptr, 0);
      pid_ = -1;
    }
    const std::string text = log();
    for (const char* report : {"ERROR: AddressSanitizer", "ERROR: LeakSanitizer",
                               "runtime error:", "WARNING: ThreadSanitizer"})
      if (const auto at = text.find(report); at != std::string::npos)
        ADD_FAILURE() << "fluorod's sanitizer report:\n"
                      << text.substr(at > 2000 ? at - 2000 : 0, 12000);
    return code;
  }
  long rss_kib() const {
    std::ifstream in("/proc/" + std::to_string(pid_) + "/status");
    std::string line;
    while (std::getline(in, line))
      if (line.rfind("VmRSS:", 0) == 0) return std::stol(line.substr(6));
    return -1;
  }

 private:
  fs::path dir_, port_file_, log_;
  pid_t pid_ = -1;
  std::string url_;
};

json get_json(const std::string& url, const std::string& target) {
  auto r = http_request(url, "GET", target);
  EXPECT_EQ(r.status, 200) << target << ": " << r.body;
  return json::parse(r.body);
}

// The refusal's HTTP status and the field it names.
std::pair<int, std::string> refusal(const protocol::HttpReply& r) {
  std::string field;
  try {
    field = json::parse(r.body).at("error").at("field").get<std::string>();
  } catch (const json::exception&) {
    field = "<no error body: " + r.body + ">";
  }
  return {r.status, field};
}

namespace beast = boost::beast;
using RawWebSocket = beast::websocket::stream<beast::tcp_stream>;

// POST /v1/sessions; the new session's id. Throws when the server refuses.
std::string create_session(const std::string& url, const std::string& body) {
  const auto r = http_request(url, "POST", "/v1/sessions", body);
  if (r.status != 201)
    throw std::runtime_error("create session: HTTP " + std::to_string(r.status) + ": " + r.body);
  return json::parse(r.body)["id"];
}

// A TCP connection to the daemon, for clients that misbehave on purpose.
void connect(beast::tcp_stream& s, const Daemon& d) {
  boost::asio::ip::tcp::resolver resolver(s.get_executor());
  s.connect(resolver.resolve("127.0.0.1", d.url().substr(d.url().rfind(':') + 1)));
}

// A bare WebSocket on a session: nothing reads from it unless the test does.
std::unique_ptr<RawWebSocket> raw_websocket(boost::asio::io_context& ioc, const Daemon& d,
                                            const std::string& id) {
  auto ws = std::make_unique<RawWebSocket>(ioc);
  connect(beast::get_lowest_layer(*ws), d);
  ws->handshake("127.0.0.1", "/v1/sessions/" + id + "/ws");
  return ws;
}

double metric(const std::string& url, const std::string& name) {
  const std::string text = http_request(url, "GET", "/metrics").body;
  const auto at = text.find("\n" + name + " ");
  if (at == std::string::npos) return NAN;
  return std::stod(text.substr(at + name.size() + 2));
}

// Frames and events of one session, with waits.
struct Collector {
  std::mutex mutex;
  std::condition_variable cv;
  std::vector<protocol::ReceivedFrame> frames;
  std::vector<protocol::Event> events;
  std::string closed;
  bool keep_payloads = true;

  SessionClient::Handlers handlers() {
    SessionClient::Handlers h;
    h.on_frame = [this](const protocol::ReceivedFrame& f) {
      std::lock_guard lock(mutex);
      frames.push_back(f);
      if (!keep_payloads) frames.back().payload.clear();
      cv.notify_all();
    };
    h.on_event = [this](const protocol::Event& e) {
      std::lock_guard lock(mutex);
      events.push_back(e);
      cv.notify_all();
    };
    h.on_close = [this](const std::string& why) {
      std::lock_guard lock(mutex);
      closed = why.empty() ? "closed" : why;
      cv.notify_all();
    };
    return h;
  }
  template <class P>
  bool wait(P pred, std::chrono::milliseconds timeout = 10s) {
    std::unique_lock lock(mutex);
    return cv.wait_for(lock, timeout, [&] { return pred(); });
  }
  std::size_t frame_count() {
    std::lock_guard lock(mutex);
    return frames.size();
  }
};

SessionSpec small_spec(int pixels, double fps,
                       protocol::PixelFormat f = protocol::PixelFormat::jpeg) {
  SessionSpec s;
  s.detector.cols = s.detector.rows = pixels;
  s.fps = fps;
  s.format = f;
  s.stream = protocol::StreamMode::continuous;
  return s;
}

std::vector<float> floats(const std::vector<std::uint8_t>& b) {
  std::vector<float> v(b.size() / 4);
  std::memcpy(v.data(), b.data(), v.size() * 4);
  return v;
}

double fps_of(const std::vector<protocol::ReceivedFrame>& f, double from_s, double to_s) {
  std::vector<double> t;
  for (const auto& x : f)
    if (x.received_s >= from_s && x.received_s <= to_s) t.push_back(x.received_s);
  return t.size() > 1 ? double(t.size() - 1) / (t.back() - t.front()) : 0.0;
}

// A data root for the daemon: real CT copied in (symlinks out of the root are refused), a
// corrupt DICOM series, a file of garbage and two links that lead outside.
struct DataRoot {
  fs::path root, outside;
  bool have_ct = false;
  DataRoot() {
    const fs::path base = scratch("data");
    root = base / "root";
    outside = base / "outside";
    fs::create_directories(root);
    fs::create_directories(outside);
    const fs::path chest = fs::path(data_dir()) / "ct" / "chest_ct_lidc_idri_0001";
    const fs::path head = fs::path(data_dir()) / "ct" / "head_ct_invesalius_0051";
    have_ct = fs::is_directory(chest) && fs::is_directory(head);
    if (have_ct) {
      fs::copy(chest, root / "chest");
      fs::copy(head, root / "head");
      fs::permissions(root / "chest", fs::perms::owner_all, fs::perm_options::add);
      // A series with one slice cut short: the reader must refuse it, not fill zeros.
      fs::create_directories(root / "corrupt");
      int k = 0;
      for (const auto& e : fs::directory_iterator(chest)) {
        if (e.path().extension() != ".dcm" || k >= 4) continue;
        fs::copy_file(e.path(), root / "corrupt" / e.path().filename());
        if (k++ == 2) {
          fs::permissions(root / "corrupt" / e.path().filename(), fs::perms::owner_all,
                          fs::perm_options::add);
          fs::resize_file(root / "corrupt" / e.path().filename(), fs::file_size(e.path()) / 2);
        }
      }
    }
    std::ofstream(root / "garbage.nii") << std::string(4096, 'x');
    std::ofstream(outside / "secret.nii") << "not for clients";
    fs::create_symlink(outside / "secret.nii", root / "escape.nii");
    fs::create_symlink(outside, root / "escape_dir");
  }
};

// ------------------------------------------------------------------------------------------------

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

TEST(Server, FramesArriveAtTheRequestedRate) {
  Daemon d({});
  for (double fps : {10.0, 25.0}) {
    Collector c;
    c.keep_payloads = false;
    SessionClient s(d.url(), small_spec(96, fps), c.handlers());
    ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 3; }));
    const double t0 = protocol::steady_seconds();
    std::this_thread::sleep_for(3s);
    const double measured = [&] {
      std::lock_guard lock(c.mutex);
      return fps_of(c.frames, t0, t0 + 3.0);
    }();
    std::printf("requested %.0f fps, delivered %.2f fps\n", fps, measured);
    EXPECT_NEAR(measured, fps, 0.12 * fps);
    std::lock_guard lock(c.mutex);
    const auto& f = c.frames.back();
    EXPECT_EQ(f.header.width, 96u);
    EXPECT_EQ(f.header.height, 96u);
    EXPECT_EQ(f.header.format, protocol::PixelFormat::jpeg);
    for (std::size_t k = 1; k < c.frames.size(); ++k)
      EXPECT_GT(c.frames[k].header.frame, c.frames[k - 1].header.frame);
  }
}

TEST(Server, EveryPixelFormatArrivesAsDocumented) {
  Daemon d({});
  Collector c;
  SessionClient s(d.url(), small_spec(48, 20, protocol::PixelFormat::jpeg), c.handlers());
  ASSERT_TRUE(c.wait([&] { return !c.frames.empty(); }));
  using protocol::PixelFormat;
  for (PixelFormat f :
       {PixelFormat::png16, PixelFormat::raw16, PixelFormat::float32, PixelFormat::jpeg}) {
    const std::uint64_t seq = s.send(protocol::Format{f});
    ASSERT_TRUE(
        c.wait([&] { return !c.frames.empty() && c.frames.back().header.last_seq >= seq; }));
    std::lock_guard lock(c.mutex);
    const auto& fr = c.frames.back();
    EXPECT_EQ(fr.header.format, f);
    EXPECT_EQ(fr.header.payload_bytes, fr.payload.size());
    const auto& p = fr.payload;
    switch (f) {
      case PixelFormat::jpeg:
        EXPECT_TRUE(p.size() > 3 && p[0] == 0xFF && p[1] == 0xD8);
        break;
      case PixelFormat::png16:
        EXPECT_TRUE(p.size() > 8 && p[1] == 'P' && p[2] == 'N' && p[3] == 'G');
        break;
      case PixelFormat::raw16:
        EXPECT_EQ(p.size(), 48u * 48 * 2);
        break;
      case PixelFormat::float32: {
        ASSERT_EQ(p.size(), 48u * 48 * 4);
        const auto v = floats(p);
        EXPECT_GT(*std::max_element(v.begin(), v.end()),
                  1.0f);  // through the body: p = integral of mu
        EXPECT_GE(*std::min_element(v.begin(), v.end()), 0.0f);
        break;
      }
    }
  }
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

TEST(Server, APoseChangeIsReflectedWithinTwoFramesAndMatchesAOneShotRender) {
  Daemon d({});
  Collector c;
  SessionSpec spec = small_spec(64, 15, protocol::PixelFormat::float32);
  spec.adaptive = false;  // the same settings as the one-shot render, so images compare exactly
  SessionClient s(d.url(), spec, c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 3; }));
  std::size_t before;
  std::vector<float> old_image;
  {
    std::lock_guard lock(c.mutex);
    before = c.frames.size();
    old_image = floats(c.frames.back().payload);
  }
  protocol::Pose pose;
  pose.primary_deg = 35;
  pose.secondary_deg = -20;
  const std::uint64_t seq = s.send(pose);
  ASSERT_TRUE(c.wait([&] { return !c.frames.empty() && c.frames.back().header.last_seq >= seq; }));
  std::lock_guard lock(c.mutex);
  int stale = 0;
  for (std::size_t k = before; k < c.frames.size(); ++k) stale += c.frames[k].header.last_seq < seq;
  EXPECT_LE(stale, 2) << "frames after the pose change that did not reflect it";
  const auto& f = c.frames.back();
  ASSERT_TRUE(f.latency_ms.has_value());
  std::printf("pose-to-frame latency %.1f ms, %d stale frame(s)\n", *f.latency_ms, stale);

  // The same pose as a one-shot render: the frame holds exactly that image and projection.
  const auto r = http_request(
      d.url(), "POST", "/v1/render",
      R"({"format":"float32","detector":{"cols":64,"rows":64},"pose":{"primary_deg":35,"secondary_deg":-20}})");
  ASSERT_EQ(r.status, 200) << r.body;
  std::vector<std::uint8_t> bytes(r.body.begin(), r.body.end());
  const auto ref = floats(bytes);
  const auto got = floats(f.payload);
  ASSERT_EQ(ref.size(), got.size());
  double max_diff = 0, changed = 0;
  for (std::size_t k = 0; k < ref.size(); ++k) {
    max_diff = std::max(max_diff, double(std::abs(ref[k] - got[k])));
    changed += std::abs(got[k] - old_image[k]);
  }
  EXPECT_LT(max_diff, 1e-6);
  EXPECT_GT(changed / double(ref.size()), 1e-2) << "the image did not change with the pose";
  // The header's projection is the one-shot render's (X-Fluoro-Projection).
  std::stringstream list(r.header("X-Fluoro-Projection"));
  std::string item;
  for (int k = 0; k < 12; ++k) {
    ASSERT_TRUE(std::getline(list, item, ','));
    EXPECT_NEAR(f.header.projection[k], std::stod(item), 1e-9 * (1 + std::abs(std::stod(item))));
  }
  EXPECT_TRUE(std::any_of(c.events.begin(), c.events.end(),
                          [&](auto& e) { return e.type == "ack" && e.seq == seq; }));
}

TEST(Server, TwoSessionsOnOneRealDicomVolumeUploadItOnce) {
  DataRoot data;
  if (!data.have_ct)
    GTEST_SKIP() << "real CT not found under " << data_dir() << "/ct (set FLUORO_DATA_DIR)";
  Daemon d({"--data-root", data.root.string()});
  const double bytes0 = get_json(d.url(), "/healthz")["gpu_bytes"];
  auto r = http_request(d.url(), "POST", "/v1/volumes", R"({"path":"chest"})");
  ASSERT_EQ(r.status, 201) << r.body;
  const json v = json::parse(r.body);
  EXPECT_EQ(v["dims"][0], 512);
  EXPECT_EQ(v["dims"][1], 512);
  EXPECT_EQ(v["state"], "ready");
  const double bytes1 = get_json(d.url(), "/healthz")["gpu_bytes"];
  EXPECT_NEAR(bytes1 - bytes0, v["gpu_bytes"].get<double>(), 1.0);
  EXPECT_GT(v["gpu_bytes"].get<double>(), 512.0 * 512 * 2 * 100);

  Collector c1, c2;
  c1.keep_payloads = c2.keep_payloads = false;
  SessionSpec spec = small_spec(64, 10);
  spec.volume = v["id"].get<std::string>();
  SessionClient s1(d.url(), spec, c1.handlers());
  SessionClient s2(d.url(), spec, c2.handlers());
  ASSERT_TRUE(c1.wait([&] { return c1.frames.size() >= 2; }));
  ASSERT_TRUE(c2.wait([&] { return c2.frames.size() >= 2; }));
  EXPECT_EQ(get_json(d.url(), "/healthz")["gpu_bytes"].get<double>(), bytes1)
      << "the second session re-uploaded";
  EXPECT_EQ(get_json(d.url(), "/v1/volumes/" + spec.volume.value())["sessions"], 2);
  // The same path again: the volume already held, not a second copy.
  r = http_request(d.url(), "POST", "/v1/volumes", R"({"path":"chest/"})");
  EXPECT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(json::parse(r.body)["id"], v["id"]);
  // In use: refused; unused: deleted and its GPU bytes freed.
  EXPECT_EQ(refusal(http_request(d.url(), "DELETE", "/v1/volumes/" + spec.volume.value())).first,
            409);
  s1.remove();
  s2.remove();
  EXPECT_EQ(http_request(d.url(), "DELETE", "/v1/volumes/" + spec.volume.value()).status, 204);
  EXPECT_EQ(get_json(d.url(), "/healthz")["gpu_bytes"].get<double>(), bytes0);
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
  const std::uint64_t good = s.send(protocol::Injection{3, 4, 2, 300, std::nullopt});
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

TEST(Server, PedalGatesTheStream) {
  Daemon d({});
  Collector c;
  c.keep_payloads = false;
  SessionSpec spec = small_spec(64, 20);
  spec.stream = protocol::StreamMode::pedal;
  spec.pedal = false;
  SessionClient s(d.url(), spec, c.handlers());
  std::this_thread::sleep_for(600ms);
  EXPECT_EQ(c.frame_count(), 0u) << "frames while the pedal is up";
  s.send(protocol::Pedal{true});
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 10; }));
  const std::uint64_t off = s.send(protocol::Pedal{false});
  ASSERT_TRUE(c.wait([&] {
    for (const auto& e : c.events)
      if (e.seq == off) return true;
    return false;
  }));
  std::this_thread::sleep_for(300ms);  // frames rendered before the release may still arrive
  const std::size_t n = c.frame_count();
  std::this_thread::sleep_for(800ms);
  EXPECT_EQ(c.frame_count(), n) << "frames after the pedal was released";
  const json st = get_json(d.url(), "/v1/sessions/" + s.session_id());
  EXPECT_GT(st["fluoro_time_s"].get<double>(), 0.3);
  // The dose readout: one modelled pulse per frame (80 kVp, 10 mA x 8 ms; renderer/detector.h).
  const DoseRate per_frame = dose_per_frame(Spectrum::tube({80, 2.5, 0.1, 1.0}), 80, Exposure{},
                                            1100, 750, (300.0 / 64) * (300.0 / 64), 300.0 * 300.0);
  const double frames = st["frames_rendered"].get<double>();
  std::printf("%.0f frames under the pedal: reference air kerma %.3f mGy, DAP %.4f Gy cm^2\n",
              frames, st["air_kerma_mgy"].get<double>(), st["dap_gy_cm2"].get<double>());
  EXPECT_NEAR(st["air_kerma_mgy"].get<double>(), frames * per_frame.kerma_irp_ugy / 1000,
              1e-9 * frames);
  EXPECT_NEAR(st["dap_gy_cm2"].get<double>(), frames * per_frame.dap_ugy_cm2 / 1e6, 1e-9 * frames);
  EXPECT_GT(st["air_kerma_mgy"].get<double>(), 0.0);
}

TEST(Server, AClientThatStopsReadingCostsOnlyItsOwnFrames) {
  Daemon d({});
  // A session streaming 1 MiB frames to a client that never reads them.
  const std::string id = create_session(
      d.url(), R"({"format":"float32","fps":30,"detector":{"cols":512,"rows":512}})");
  boost::asio::io_context ioc;
  const auto stalled = raw_websocket(ioc, d, id);

  Collector c;
  c.keep_payloads = false;
  SessionClient s(d.url(), small_spec(64, 20), c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 2; }));
  const long rss0 = d.rss_kib();
  const double t0 = protocol::steady_seconds();
  std::this_thread::sleep_for(4s);
  const double t1 = protocol::steady_seconds();
  const long rss1 = d.rss_kib();
  const json st = get_json(d.url(), "/v1/sessions/" + id);
  std::printf("stalled client: %lld frames dropped of %lld rendered; server RSS %+ld KiB\n",
              st["frames_dropped"].get<long long>(), st["frames_rendered"].get<long long>(),
              rss1 - rss0);
  EXPECT_GT(st["frames_dropped"].get<double>(), 10.0);
  EXPECT_GT(metric(d.url(), "fluoro_frames_dropped_total"), 10.0);
  if (rss_bounds())
    EXPECT_LT(rss1 - rss0, 64 * 1024) << "server memory grew with the unread frames";
  std::lock_guard lock(c.mutex);
  const double fps = fps_of(c.frames, t0, t1);
  std::printf("the other session: %.1f fps (20 requested)\n", fps);
  EXPECT_NEAR(fps, 20.0, 3.0);
}

TEST(Server, AnAbruptDisconnectMidFrameLeavesNoSessionBehind) {
  Daemon d({"--session-idle-s", "1.5"});
  const std::string id =
      create_session(d.url(), R"({"format":"float32","detector":{"cols":256,"rows":256}})");
  {
    boost::asio::io_context ioc;
    const auto ws = raw_websocket(ioc, d, id);
    // Read a little of the first frame (256 KiB) off the raw socket, then reset the connection.
    auto& sock = beast::get_lowest_layer(*ws).socket();
    std::array<char, 4096> part{};
    std::size_t got = 0;
    while (got < 20000) got += sock.read_some(boost::asio::buffer(part));
    linger lg{1, 0};  // RST, not FIN
    ::setsockopt(sock.native_handle(), SOL_SOCKET, SO_LINGER, &lg, sizeof lg);
    sock.close();
  }
  bool dropped_connection = false;
  for (int i = 0; i < 50 && !dropped_connection; ++i) {
    std::this_thread::sleep_for(50ms);
    dropped_connection = get_json(d.url(), "/v1/sessions/" + id)["connections"] == 0;
  }
  EXPECT_TRUE(dropped_connection);
  // With no connection the session ends after --session-idle-s.
  int status = 200;
  for (int i = 0; i < 60 && status == 200; ++i) {
    std::this_thread::sleep_for(100ms);
    status = http_request(d.url(), "GET", "/v1/sessions/" + id).status;
  }
  EXPECT_EQ(status, 404);
  EXPECT_EQ(metric(d.url(), "fluoro_sessions"), 0);
  EXPECT_EQ(metric(d.url(), "fluoro_connections"), 0);
}

TEST(Server, OverTheGpuBudgetUnusedVolumesAreEvictedAndALoadThatCannotFitIsRefused) {
  DataRoot data;
  if (!data.have_ct)
    GTEST_SKIP() << "real CT not found under " << data_dir() << "/ct (set FLUORO_DATA_DIR)";
  // Phantom 3.7 MiB + head 13.5 MiB fit 20 MiB; one more phantom-sized volume does not.
  Daemon d({"--data-root", data.root.string(), "--gpu-budget-mb", "20", "--max-upload-mb", "16"});
  auto r = http_request(d.url(), "POST", "/v1/volumes", R"({"path":"head/head_ct_0051.mhd"})");
  ASSERT_EQ(r.status, 201) << r.body;
  const std::string head = json::parse(r.body)["id"];
  const fs::path nii = scratch("upload") / "phantom.nii";
  Volume ph = Phantom::thorax().voxelize(Phantom::grid({128, 128, 118}, glm::dvec3(0.0)));
  write_volume(ph, nii.string());
  std::ifstream in(nii, std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  r = http_request(d.url(), "POST", "/v1/volumes/upload?filename=phantom.nii&name=uploaded", bytes,
                   "application/octet-stream");
  ASSERT_EQ(r.status, 201) << r.body;
  const json up = json::parse(r.body);
  EXPECT_EQ(up["dims"][2], 118);
  EXPECT_EQ(http_request(d.url(), "GET", "/v1/volumes/" + head).status, 404)
      << "the unused head was not evicted";
  EXPECT_EQ(metric(d.url(), "fluoro_volumes_evicted_total"), 1);
  const auto gone = http_request(d.url(), "POST", "/v1/sessions", R"({"volume":")" + head + "\"}");
  EXPECT_EQ(refusal(gone), (std::pair<int, std::string>{404, "volume"}));
  EXPECT_NE(gone.body.find("evicted"), std::string::npos) << gone.body;
  // With the upload in use nothing can be evicted: the head no longer fits.
  SessionSpec spec = small_spec(64, 10);
  spec.volume = up["id"].get<std::string>();
  Collector c;
  SessionClient s(d.url(), spec, c.handlers());
  r = http_request(d.url(), "POST", "/v1/volumes", R"({"path":"head/head_ct_0051.mhd"})");
  EXPECT_EQ(r.status, 507) << r.body;
  EXPECT_NE(r.body.find("budget"), std::string::npos) << r.body;
  EXPECT_TRUE(c.wait([&] { return c.frames.size() >= 3; }))
      << "the session stalled after the refusal";
  EXPECT_LE(get_json(d.url(), "/healthz")["gpu_bytes"].get<double>(), 20.0 * (1 << 20));
}

TEST(Server, ALabelVolumeOnTheCtGridNamesItsVessels) {
  DataRoot data;
  if (!data.have_ct)
    GTEST_SKIP() << "real CT not found under " << data_dir() << "/ct (set FLUORO_DATA_DIR)";
  // Labels 5 and 12 on the head CT's own grid, and a label volume on another grid.
  const Volume head = load_volume((data.root / "head" / "head_ct_0051.mhd").string());
  Volume labels = head;
  std::fill(labels.hu.begin(), labels.hu.end(), std::int16_t(0));
  for (std::size_t k = 0; k < labels.hu.size(); k += 997) labels.hu[k] = (k / 997) % 2 ? 5 : 12;
  write_volume(labels, (data.root / "head_labels.nii").string());
  Volume other = Phantom::thorax().voxelize(Phantom::grid({32, 32, 32}, glm::dvec3(0.0)));
  std::fill(other.hu.begin(), other.hu.end(), std::int16_t(1));
  write_volume(other, (data.root / "phantom_labels.nii").string());
  Daemon d({"--data-root", data.root.string()});

  auto r = http_request(d.url(), "POST", "/v1/volumes",
                        R"({"path":"head/head_ct_0051.mhd","labels":"head_labels.nii"})");
  ASSERT_EQ(r.status, 201) << r.body;
  const json v = json::parse(r.body);
  EXPECT_EQ(v["labels"], json::array({5, 12}));
  const auto wrong =
      http_request(d.url(), "POST", "/v1/volumes",
                   R"({"path":"head/head_ct_0051.mhd","labels":"phantom_labels.nii"})");
  EXPECT_EQ(refusal(wrong), (std::pair<int, std::string>{422, "labels"}));
  EXPECT_NE(wrong.body.find("does not match the CT"), std::string::npos) << wrong.body;
  EXPECT_EQ(
      refusal(http_request(d.url(), "POST", "/v1/volumes",
                           R"({"path":"head/head_ct_0051.mhd","labels":"../outside/secret.nii"})")),
      (std::pair<int, std::string>{403, "labels"}));

  // An injection may name the label map's vessels, and only those.
  Collector c;
  c.keep_payloads = false;
  SessionSpec spec = small_spec(64, 10);
  spec.volume = v["id"].get<std::string>();
  SessionClient s(d.url(), spec, c.handlers());
  const std::uint64_t good = s.send(protocol::Injection{12, 3, 2, 300, std::nullopt});
  const std::uint64_t bad = s.send(protocol::Injection{3, 3, 2, 300, std::nullopt});
  ASSERT_TRUE(c.wait([&] {
    int seen = 0;
    for (const auto& e : c.events) seen += e.seq == good || e.seq == bad;
    return seen >= 2;
  }));
  std::lock_guard lock(c.mutex);
  EXPECT_TRUE(std::any_of(c.events.begin(), c.events.end(),
                          [&](auto& e) { return e.seq == good && e.type == "ack"; }));
  for (const auto& e : c.events) {
    if (e.seq == good) {
      EXPECT_NE(e.type, "error") << e.message;
    }
    if (e.seq == bad) {
      EXPECT_EQ(e.type, "error");
      EXPECT_EQ(e.field, "label");
      EXPECT_NE(e.message.find("labels: 5, 12"), std::string::npos) << e.message;
    }
  }
}

TEST(Server, ALoadDoesNotStallTheFramesOfOtherSessions) {
  DataRoot data;
  if (!data.have_ct)
    GTEST_SKIP() << "real CT not found under " << data_dir() << "/ct (set FLUORO_DATA_DIR)";
  Daemon d({"--data-root", data.root.string()});
  Collector c;
  c.keep_payloads = false;
  SessionClient s(d.url(), small_spec(64, 20), c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 3; }));
  const double t0 = protocol::steady_seconds();
  const auto r = http_request(d.url(), "POST", "/v1/volumes", R"({"path":"chest"})");
  const double t1 = protocol::steady_seconds();
  ASSERT_EQ(r.status, 201) << r.body;
  std::lock_guard lock(c.mutex);
  double worst = 0;
  for (std::size_t k = 1; k < c.frames.size(); ++k)
    if (c.frames[k].received_s > t0 && c.frames[k].received_s < t1 + 0.2)
      worst = std::max(worst, c.frames[k].received_s - c.frames[k - 1].received_s);
  std::printf("68 MB DICOM loaded in %.2f s; longest frame gap meanwhile %.0f ms (50 ms period)\n",
              t1 - t0, worst * 1e3);
  // The read runs off the render thread and the upload in 4 MiB steps between frames; what is
  // left is the texture allocation, one GL call that llvmpipe spends ~2.8 ms per MiB on (about
  // 190 ms here: it zero-fills fresh pages). Frames go on around it.
  EXPECT_LT(worst, 0.5);
  EXPECT_GT(fps_of(c.frames, t0, t1), 14.0);
}

TEST(Server, SigtermTellsTheSessionsAndExitsCleanly) {
  Daemon d({});
  Collector c;
  c.keep_payloads = false;
  SessionClient s(d.url(), small_spec(64, 20), c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 2; }));
  EXPECT_EQ(d.stop(), 0);
  ASSERT_TRUE(c.wait([&] { return !c.closed.empty(); }, 3s));
  std::lock_guard lock(c.mutex);
  EXPECT_TRUE(std::any_of(c.events.begin(), c.events.end(), [](auto& e) {
    return e.type == "closing" && e.message.find("shutting down") != std::string::npos;
  }));
}

TEST(Server, MjpegStreamServesJpegParts) {
  Daemon d({});
  const std::string id =
      create_session(d.url(), R"({"fps":20,"detector":{"cols":128,"rows":128}})");
  boost::asio::io_context ioc;
  beast::tcp_stream stream(ioc);
  connect(stream, d);
  const std::string req = "GET /v1/sessions/" + id + "/mjpeg HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n";
  boost::asio::write(stream, boost::asio::buffer(req));
  std::string got;
  std::array<char, 65536> buf{};
  const auto until = std::chrono::steady_clock::now() + 2s;
  while (std::chrono::steady_clock::now() < until) {
    stream.expires_after(1s);
    beast::error_code ec;
    const std::size_t n = stream.read_some(boost::asio::buffer(buf), ec);
    if (ec) break;
    got.append(buf.data(), n);
  }
  EXPECT_EQ(got.rfind("HTTP/1.1 200 OK", 0), 0u);
  EXPECT_NE(got.find("multipart/x-mixed-replace; boundary=fluoroframe"), std::string::npos);
  std::size_t parts = 0, at = 0;
  while ((at = got.find("--fluoroframe\r\nContent-Type: image/jpeg", at)) != std::string::npos) {
    ++parts;
    ++at;
  }
  std::printf("%zu MJPEG parts in 2 s at 20 fps\n", parts);
  EXPECT_GE(parts, 30u);
  EXPECT_NE(got.find("\xFF\xD8\xFF"), std::string::npos);  // JPEG start of image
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

TEST(Clients, LoadTestHarnessEightSessions) {
  Daemon d({});
  const fs::path out = scratch("loadtest") / "report.json";
  const std::string cmd = std::string(LOADTEST_PATH) + " --url " + d.url() +
                          " --sessions 8 --fps 10 --duration 5 --size 128x128 --json " +
                          out.string();
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
  std::ifstream in(out);
  const json r = json::parse(in);
  ASSERT_EQ(r["per_session"].size(), 8u);
  for (const auto& s : r["per_session"]) {
    EXPECT_GT(s["frames"].get<double>(), 10.0) << s.dump();
    EXPECT_TRUE(s["errors"].empty()) << s.dump();
    EXPECT_GT(s["fps"].get<double>(), 3.0) << s.dump();
    EXPECT_LE(s["fps"].get<double>(), 11.0) << s.dump();
    EXPECT_GT(s["latency_ms_p50"].get<double>(), 0.0) << s.dump();
    EXPECT_GT(s["bytes_per_s"].get<double>(), 0.0) << s.dump();
  }
  EXPECT_TRUE(r["summary"]["ok"].get<bool>());
  EXPECT_EQ(metric(d.url(), "fluoro_sessions"), 0) << "the harness left sessions behind";
}

TEST(Clients, TrainerDemoRunsItsScript) {
  Daemon d({});
  const std::string cmd =
      std::string(TRAINER_PATH) + " --url " + d.url() + " --duration 4 --size 128x128";
  EXPECT_EQ(std::system(cmd.c_str()), 0) << cmd;
}

// ------------------------------------------------------------------------------------------------
// Two nodes behind HAProxy (docker/haproxy-config.sh, the config the compose file uses too).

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

// Pixels a set of LPS points project to through a frame's 3x4 matrix, each marked with its
// 3x3 neighbourhood (the trilinear reach of a voxel's mask).
std::vector<char> projected(const std::array<double, 12>& m, const std::vector<glm::dvec3>& points,
                            int cols, int rows) {
  std::vector<char> hit(std::size_t(cols) * rows, 0);
  for (const auto& x : points) {
    const double u = m[0] * x.x + m[1] * x.y + m[2] * x.z + m[3],
                 v = m[4] * x.x + m[5] * x.y + m[6] * x.z + m[7],
                 w = m[8] * x.x + m[9] * x.y + m[10] * x.z + m[11];
    const int i = int(std::lround(u / w)), j = int(std::lround(v / w));
    for (int dj = -2; dj <= 2; ++dj)
      for (int di = -2; di <= 2; ++di)
        if (i + di >= 0 && j + dj >= 0 && i + di < cols && j + dj < rows)
          hit[std::size_t(j + dj) * cols + i + di] = 1;
  }
  return hit;
}

TEST(Realism, DsaIsZeroWithoutContrastAndShowsOnlyTheVesselsWithIt) {
  Daemon d({});
  Collector c;
  SessionSpec spec = small_spec(128, 20, protocol::PixelFormat::float32);
  spec.subtraction = protocol::Subtraction::dsa;
  spec.adaptive = false;
  SessionClient s(d.url(), spec, c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 5; }));
  double before = 0;
  {
    std::lock_guard lock(c.mutex);
    for (float v : floats(c.frames.back().payload)) before = std::max(before, double(std::abs(v)));
  }
  std::printf("DSA before contrast: largest |p - mask| %.2e\n", before);
  EXPECT_LT(before, 1e-6);

  const std::size_t mark = c.frame_count();
  s.send(protocol::Injection{3, 4, 2, 300, std::nullopt});  // the descending aorta
  // The vessel voxels of the phantom the daemon builds (its default grid).
  const VolumeGrid grid = Phantom::grid({128, 128, 118}, glm::dvec3(0.0));
  const auto labels = Phantom::thorax().voxelize_labels(grid);
  std::vector<glm::dvec3> vessel_points;
  for (int k = 0; k < grid.dims.z; ++k)
    for (int j = 0; j < grid.dims.y; ++j)
      for (int i = 0; i < grid.dims.x; ++i)
        if (labels[(std::size_t(k) * grid.dims.y + j) * grid.dims.x + i])
          vessel_points.push_back(grid.index_to_lps({i, j, k}));
  double peak = 0;
  std::size_t outside = 0, lit = 0;
  ASSERT_TRUE(c.wait(
      [&] {
        if (c.frames.size() <= mark) return false;
        const auto& f = c.frames.back();
        const auto v = floats(f.payload);
        const auto in = projected(f.header.projection, vessel_points, int(f.header.width),
                                  int(f.header.height));
        double top = 0;
        std::size_t out = 0, on = 0;
        for (std::size_t k = 0; k < v.size(); ++k) {
          top = std::max(top, double(v[k]));
          if (v[k] > 0.01) (in[k] ? on : out)++;
        }
        peak = top;
        outside = out;
        lit = on;
        return top > 0.25;
      },
      15s))
      << "the bolus never opacified the aorta (peak DSA " << peak << ")";
  std::printf(
      "DSA with contrast: peak %.3f, %zu pixels opacified on the projected vessels, %zu off them\n",
      peak, lit, outside);
  EXPECT_GT(lit, 100u);
  EXPECT_EQ(outside, 0u);
  const json state = get_json(d.url(), "/v1/sessions/" + s.session_id());
  EXPECT_EQ(state["active_boluses"], 1);
  EXPECT_EQ(state["injections"][0]["rendered"], true);
}

TEST(Realism, DsaTakesItsMaskFromAFullQualityFrameAfterTheCArmMoves) {
  // Large enough frames that AdaptiveQuality renders cheaper ones while the C-arm moves.
  Daemon d({});
  Collector c;
  SessionSpec spec = small_spec(256, 30, protocol::PixelFormat::float32);
  spec.subtraction = protocol::Subtraction::dsa;
  SessionClient s(d.url(), spec, c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 3; }));
  std::uint64_t last = 0;
  for (int k = 1; k <= 10; ++k) {
    protocol::Pose p;
    p.primary_deg = 3.0 * k;
    last = s.send(p);
    std::this_thread::sleep_for(40ms);
  }
  // At rest again: a few frames later the mask is a full-quality frame at the new pose.
  ASSERT_TRUE(c.wait(
      [&] {
        return std::count_if(c.frames.begin(), c.frames.end(),
                             [&](const auto& f) { return f.header.last_seq >= last; }) >= 6;
      },
      20s));
  double worst = 0;
  {
    std::lock_guard lock(c.mutex);
    for (float v : floats(c.frames.back().payload)) worst = std::max(worst, double(std::abs(v)));
  }
  std::printf("DSA at rest after moving (adaptive quality on): largest |p - mask| %.2e\n", worst);
  EXPECT_LT(worst, 1e-6);
}

TEST(Realism, NoisyDsaWithoutContrastIsZeroWithinTheNoise) {
  Daemon d({});
  Collector c;
  SessionSpec spec = small_spec(128, 20, protocol::PixelFormat::float32);
  spec.subtraction = protocol::Subtraction::dsa;
  spec.effects.noise = true;
  spec.beam.ma = 2;  // a low dose: visible noise
  SessionClient s(d.url(), spec, c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 6; }));
  std::lock_guard lock(c.mutex);
  const auto a = floats(c.frames[c.frames.size() - 1].payload),
             b = floats(c.frames[c.frames.size() - 2].payload);
  // Over the middle of the field (inside the body): mean ~ 0, spread from the noise alone.
  double sum = 0, sq = 0, diff = 0;
  int n = 0;
  for (int j = 32; j < 96; ++j)
    for (int i = 32; i < 96; ++i) {
      const double v = a[std::size_t(j) * 128 + i];
      sum += v;
      sq += v * v;
      diff += std::abs(v - b[std::size_t(j) * 128 + i]);
      ++n;
    }
  const double mean = sum / n, sd = std::sqrt(sq / n - mean * mean);
  std::printf("noisy DSA without contrast: mean %.4f, sd %.4f over %d pixels\n", mean, sd, n);
  EXPECT_LT(std::abs(mean), 4 * sd / std::sqrt(double(n)) + 0.01);
  EXPECT_GT(sd, 0.01) << "noise is on: frames must differ from the mask";
  EXPECT_GT(diff / n, 0.01) << "consecutive noisy frames differ";
}

TEST(Realism, BadBeamEffectAndInjectionSettingsNameTheFieldAndTheSessionKeepsStreaming) {
  Daemon d({});
  Collector c;
  SessionClient s(d.url(), small_spec(64, 20), c.handlers());
  ASSERT_TRUE(c.wait([&] { return !c.frames.empty(); }));
  const std::vector<std::pair<std::string, std::string>> bad = {
      {R"({"type":"inject","seq":201,"tip_mm":[-150,0,0],"rate_ml_s":4,"duration_s":2})", "tip_mm"},
      {R"({"type":"inject","seq":202,"tip_mm":[9000,0,0],"rate_ml_s":4,"duration_s":2})",
       "tip_mm[0]"},
      {R"({"type":"inject","seq":203,"label":3,"tip_mm":[-30,30,-158],"rate_ml_s":4,"duration_s":2})",
       "tip_mm"},
      {R"({"type":"inject","seq":204,"label":3,"rate_ml_s":80,"duration_s":2})", "rate_ml_s"},
      {R"({"type":"inject","seq":205,"label":3,"rate_ml_s":4,"duration_s":2,"concentration_mg_ml":900})",
       "concentration_mg_ml"},
      {R"({"type":"inject","seq":206,"label":77,"rate_ml_s":4,"duration_s":2})", "label"},
      {R"({"type":"beam","seq":207,"kvp":200})", "kvp"},
      {R"({"type":"beam","seq":208,"kvp":30})", "kvp"},
      {R"({"type":"effects","seq":209,"collimation":[0.6,0,0,0]})", "collimation[0]"},
      {R"({"type":"subtraction","seq":210,"mode":"sideways"})", "mode"},
  };
  for (const auto& [msg, field] : bad) {
    s.send_text(msg);
    const std::uint64_t seq = json::parse(msg)["seq"];
    ASSERT_TRUE(c.wait([&] {
      return std::any_of(c.events.begin(), c.events.end(),
                         [&](const auto& e) { return e.type == "error" && e.seq == seq; });
    })) << msg;
    std::lock_guard lock(c.mutex);
    const auto e = std::find_if(c.events.begin(), c.events.end(),
                                [&](const auto& e) { return e.type == "error" && e.seq == seq; });
    EXPECT_EQ(e->field, field) << msg << ": " << e->message;
  }
  // PATCH names the nested field; the polychromatic beam needs raymarch.
  EXPECT_EQ(refusal(http_request(d.url(), "PATCH", "/v1/sessions/" + s.session_id(),
                                 R"({"beam":{"kvp":151}})")),
            (std::pair<int, std::string>{400, "beam.kvp"}));
  EXPECT_EQ(refusal(http_request(d.url(), "PATCH", "/v1/sessions/" + s.session_id(),
                                 R"({"method":"slices","beam":{"polychromatic":true}})")),
            (std::pair<int, std::string>{400, "beam.polychromatic"}));
  const std::size_t n = c.frame_count();
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= n + 5; })) << "the session stopped streaming";
  const json state = get_json(d.url(), "/v1/sessions/" + s.session_id());
  EXPECT_EQ(state["beam"]["kvp"], 80.0);
  EXPECT_EQ(state["injections"].size(), 0u);
}

TEST(Realism, AutomaticBrightnessHoldsTheSignalAsTheCArmTurns) {
  Daemon d({});
  Collector c;
  c.keep_payloads = false;
  SessionSpec spec = small_spec(96, 25);
  spec.beam.abc = true;
  spec.adaptive = false;
  SessionClient s(d.url(), spec, c.handlers());
  auto settle = [&](double primary) {
    protocol::Pose p;
    p.primary_deg = primary;
    s.send(p);
    std::this_thread::sleep_for(2500ms);
    return get_json(d.url(), "/v1/sessions/" + s.session_id())["beam"];
  };
  const json ap = settle(0), lateral = settle(90);
  std::printf("ABC: AP %.0f kVp %.1f mA (signal/target %.3f); lateral %.0f kVp %.1f mA (%.3f)\n",
              ap["kvp"].get<double>(), ap["ma"].get<double>(), ap["abc_signal_ratio"].get<double>(),
              lateral["kvp"].get<double>(), lateral["ma"].get<double>(),
              lateral["abc_signal_ratio"].get<double>());
  EXPECT_NEAR(ap["abc_signal_ratio"].get<double>(), 1.0, 0.1);
  EXPECT_NEAR(lateral["abc_signal_ratio"].get<double>(), 1.0, 0.1);
  // The phantom's lateral view crosses both lungs and is thinner in water than its AP view
  // (spine and heart in the measuring field): the tube output (~ kVp^2 mA) follows.
  auto output = [](const json& b) {
    return b["kvp"].get<double>() * b["kvp"].get<double>() * b["ma"].get<double>();
  };
  EXPECT_GT(std::abs(std::log(output(lateral) / output(ap))), 0.2)
      << "the ABC did not react to the anatomy";
}

TEST(Realism, VesselsGrownFromASeedInAnUploadedContrastCtFillWhenInjected) {
  // A contrast-enhanced CT of the phantom (+300 HU in the lumen), uploaded.
  const VolumeGrid grid = Phantom::grid({128, 128, 118}, glm::dvec3(0.0));
  Volume ct = Phantom::thorax().voxelize(grid);
  const auto labels = Phantom::thorax().voxelize_labels(grid);
  for (std::size_t k = 0; k < ct.hu.size(); ++k)
    if (labels[k]) ct.hu[k] = std::int16_t(ct.hu[k] + 300);
  const fs::path nii = scratch("cta") / "cta.nii";
  write_volume(ct, nii.string());
  std::ifstream in(nii, std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  Daemon d({"--max-upload-mb", "32"});
  auto r = http_request(d.url(), "POST", "/v1/volumes/upload?filename=cta.nii&name=cta", bytes,
                        "application/octet-stream");
  ASSERT_EQ(r.status, 201) << r.body;
  const std::string id = json::parse(r.body)["id"];
  const std::string route = "/v1/volumes/" + id + "/vessels";
  EXPECT_EQ(refusal(http_request(d.url(), "POST", route,
                                 R"({"seed_mm":[0,0,0],"hu_min":250,"hu_max":450})")),
            (std::pair<int, std::string>{400, "seed_mm"}))
      << "the heart's centre is no vessel";
  EXPECT_EQ(refusal(http_request(d.url(), "POST", route,
                                 R"({"seed_mm":[20,45,80],"hu_min":450,"hu_max":250})")),
            (std::pair<int, std::string>{400, "hu_max"}));
  EXPECT_EQ(refusal(http_request(d.url(), "POST", route,
                                 R"({"seed_mm":[20,45],"hu_min":250,"hu_max":450})")),
            (std::pair<int, std::string>{400, "seed_mm"}));
  r = http_request(d.url(), "POST", route, R"({"seed_mm":[20,45,80],"hu_min":250,"hu_max":450})");
  ASSERT_EQ(r.status, 201) << r.body;
  EXPECT_EQ(json::parse(r.body)["labels"], json::array({1}));
  EXPECT_EQ(refusal(http_request(d.url(), "POST", route,
                                 R"({"seed_mm":[20,45,80],"hu_min":250,"hu_max":450})")),
            (std::pair<int, std::string>{409, "id"}));

  Collector c;
  SessionSpec spec = small_spec(96, 20, protocol::PixelFormat::float32);
  spec.volume = id;
  spec.subtraction = protocol::Subtraction::dsa;
  SessionClient s(d.url(), spec, c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 3; }));
  s.send(protocol::Injection{0, 4, 2, 300, std::array<double, 3>{20, 45, 60}});
  double peak = 0;
  EXPECT_TRUE(c.wait(
      [&] {
        for (float v : floats(c.frames.back().payload)) peak = std::max(peak, double(v));
        return peak > 0.1;
      },
      15s))
      << "the grown vessels never filled (peak DSA " << peak << ")";
  std::printf("grown vessels, injected at the descending aorta: peak DSA %.3f\n", peak);
}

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

// A recreated session starts from every setting its client sent, beam, effects and subtraction
// included, not only the pose, detector, pedal, rate and format (issue 12).
TEST(Clients, ARecreatedSessionKeepsTheBeamEffectsAndSubtractionItWasSent) {
  Daemon d({});
  SessionClient::Options options;
  options.recreate = true;
  Collector c;
  c.keep_payloads = false;
  SessionClient client(d.url(), small_spec(64, 10), c.handlers(), options);
  protocol::BeamSetting beam;
  beam.kvp = 70;
  protocol::Effects effects;
  effects.noise = true;
  client.send(beam);
  client.send(effects);
  const std::uint64_t last = client.send(protocol::SubtractionSetting{protocol::Subtraction::dsa});
  ASSERT_TRUE(c.wait([&] {
    return std::any_of(c.events.begin(), c.events.end(),
                       [&](auto& e) { return e.type == "ack" && e.seq == last; });
  })) << "the controls were not acknowledged";
  const std::string old_id = client.session_id();
  ASSERT_EQ(http_request(d.url(), "DELETE", "/v1/sessions/" + old_id).status, 204);
  ASSERT_TRUE(c.wait(
      [&] {
        return std::any_of(c.events.begin(), c.events.end(),
                           [](auto& e) { return e.type == "recreated"; });
      },
      15s))
      << "the client did not recreate its deleted session: " << c.closed;
  ASSERT_NE(client.session_id(), old_id);
  const json s = get_json(d.url(), "/v1/sessions/" + client.session_id());
  EXPECT_EQ(s["beam"]["kvp"], 70.0) << s.dump();
  EXPECT_EQ(s["effects"]["noise"], true) << s.dump();
  EXPECT_EQ(s["subtraction"], "dsa") << s.dump();
  EXPECT_EQ(s["detector"]["cols"], 64) << s.dump();
}

// ------------------------------------------------------------------------------------------------
// Hostile input (issue 11, docs/SECURITY.md): each attack gets a definite, well-formed answer and
// the daemon keeps serving.

// Bytes written as they are on a fresh connection; the whole answer, until the server closes
// or `timeout` passes.
std::string raw_http(const Daemon& d, const std::string& bytes,
                     std::chrono::milliseconds timeout = 5000ms) {
  boost::asio::io_context ioc;
  beast::tcp_stream s(ioc);
  connect(s, d);
  boost::asio::write(s.socket(), boost::asio::buffer(bytes));
  std::string got;
  std::array<char, 65536> buf{};
  const auto until = std::chrono::steady_clock::now() + timeout;
  std::function<void()> read = [&] {
    s.async_read_some(boost::asio::buffer(buf), [&](beast::error_code ec, std::size_t n) {
      got.append(buf.data(), n);
      if (!ec && std::chrono::steady_clock::now() < until) read();
    });
  };
  read();
  ioc.run_for(timeout);
  return got;
}

int status_of(const std::string& response) {
  return response.rfind("HTTP/1.", 0) == 0 && response.size() > 12 ? std::atoi(response.c_str() + 9)
                                                                   : 0;
}

std::string body_of(const std::string& response) {
  const auto at = response.find("\r\n\r\n");
  return at == std::string::npos ? "" : response.substr(at + 4);
}

bool valid_utf8(const std::string& s) { return protocol::printable(s, s.size() + 1) == s; }

std::string post_raw(const std::string& target, const std::string& body,
                     const std::string& extra = "", const std::string& host = "127.0.0.1") {
  return "POST " + target + " HTTP/1.1\r\nHost: " + host + "\r\nConnection: close\r\n" + extra +
         "Content-Type: application/json\r\nContent-Length: " + std::to_string(body.size()) +
         "\r\n\r\n" + body;
}

bool alive(const Daemon& d) {
  return ::kill(d.pid(), 0) == 0 && http_request(d.url(), "GET", "/healthz").status == 200;
}

TEST(Hostile, InvalidUtf8AnywhereGetsAWellFormedErrorAndTheDaemonServesOn) {
  Daemon d({});
  struct Case {
    std::string name, request;
    int status;
  };
  const std::vector<Case> cases = {
      {"a byte >= 0x80 in a JSON body (the issue's 9 bytes)",
       post_raw("/v1/sessions", "{\"fps\":\xe9}"), 400},
      {"invalid UTF-8 in a key", post_raw("/v1/sessions", "{\"\xff\xfe\":1}"), 400},
      {"a lone continuation byte in a string", post_raw("/v1/volumes", "{\"path\":\"\x80\"}"), 400},
      {"raw bytes in the request target",
       "GET /v1/\xff\xfe\xfd HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n", 404},
      {"raw bytes in a session id",
       "GET /v1/sessions/\xc3\x28 HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n", 404},
      {"an upload's filename", post_raw("/v1/volumes/upload?filename=%FF%FE.txt&name=%C3%28", "x"),
       400},
      {"a WebSocket target",
       "GET /v1/sessions/\xff/ws HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: Upgrade\r\nUpgrade: "
       "websocket\r\n"
       "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
       404},
      {"a method with raw bytes",
       "P\xffST /v1/sessions HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n", 0},
  };
  for (const auto& c : cases) {
    const std::string r = raw_http(d, c.request);
    if (c.status) {
      EXPECT_EQ(status_of(r), c.status) << c.name << ": " << protocol::printable(r, 300);
      const std::string body = body_of(r);
      EXPECT_TRUE(valid_utf8(body)) << c.name;
      EXPECT_NO_THROW((void)json::parse(body).at("error").at("message"))
          << c.name << ": " << protocol::printable(body);
    }
    ASSERT_TRUE(alive(d)) << "the daemon died on " << c.name << ":\n" << d.log();
  }
  // The WebSocket: a control with a byte >= 0x80 after a valid text prefix, and a binary one.
  const std::string id = create_session(d.url(), R"({"fps":5,"detector":{"cols":32,"rows":32}})");
  boost::asio::io_context ioc;
  const auto ws = raw_websocket(ioc, d, id);
  ws->binary(true);
  ws->write(boost::asio::buffer(std::string("{\"type\":\"pose\",\"seq\":\xe9}")));
  ws->text(true);
  ws->write(boost::asio::buffer(std::string(R"({"type":"pose","seq":7,"x)") + "\xc3\xa9" + "\"}"));
  int errors = 0;
  for (int k = 0; k < 40 && errors < 2; ++k) {
    beast::flat_buffer b;
    ws->read(b);
    if (!ws->got_text()) continue;
    const std::string ev = beast::buffers_to_string(b.data());
    EXPECT_TRUE(valid_utf8(ev));
    if (json::parse(ev)["type"] == "error") ++errors;
  }
  EXPECT_EQ(errors, 2);
  EXPECT_TRUE(alive(d));
  EXPECT_EQ(d.log().find("terminate"), std::string::npos);
}

TEST(Hostile, BodiesAndJobsOverTheirLimitsAreRefusedByName) {
  Daemon d({});
  using P = std::pair<int, std::string>;
  // JSON routes take 64 KiB; only the upload route takes --max-upload-mb.
  EXPECT_EQ(refusal(http_request(d.url(), "POST", "/v1/sessions",
                                 "{\"pad\":\"" + std::string(100 << 10, 'x') + "\"}")),
            (P{413, "body"}));
  // A job over the cost budget: 4096^2 rays through siddon's voxel crossings.
  EXPECT_EQ(refusal(http_request(d.url(), "POST", "/v1/render",
                                 R"({"method":"siddon","detector":{"cols":4096,"rows":4096}})")),
            (P{400, "detector"}));
  EXPECT_EQ(refusal(http_request(d.url(), "POST", "/v1/sessions",
                                 R"({"method":"siddon","detector":{"cols":4096,"rows":4096}})")),
            (P{400, "detector"}));
  // A header over 16 KiB.
  const std::string big =
      "GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Pad: " + std::string(20 << 10, 'a') +
      "\r\n\r\n";
  EXPECT_EQ(status_of(raw_http(d, big)), 400);
  // Session ids are 128 random bits.
  const std::string id = create_session(d.url(), "{}");
  EXPECT_EQ(id.size(), 33u) << id;
  EXPECT_EQ(id.find_first_not_of("0123456789abcdef", 1), std::string::npos) << id;
  EXPECT_TRUE(alive(d));
}

// A MetaImage header whose voxels live in `data` (LOCAL: inline, then `inline_bytes` bytes).
std::string mha(const std::string& data, const std::string& dims = "8 8 8",
                std::size_t inline_bytes = 0) {
  return "ObjectType = Image\nNDims = 3\nDimSize = " + dims +
         "\nElementType = MET_SHORT\nElementDataFile = " + data + "\n" +
         std::string(inline_bytes, '\0');
}

TEST(Hostile, VolumeFilesCannotReachOutsideTheRootBlockTheLoaderOrBeCutShort) {
  DataRoot data;
  std::ofstream(data.outside / "voxels.raw", std::ios::binary) << std::string(1024, '\x01');
  std::ofstream(data.root / "points_out.mhd") << mha("../outside/voxels.raw");
  std::ofstream(data.root / "absolute_out.mhd") << mha("/etc/passwd");
  ASSERT_EQ(::mkfifo((data.root / "fifo.nii").c_str(), 0600), 0);
  ASSERT_EQ(::mkfifo((data.root / "fifo.raw").c_str(), 0600), 0);
  std::ofstream(data.root / "fifo_data.mhd") << mha("fifo.raw");
  std::ofstream(data.root / "bomb.mha", std::ios::binary) << mha("LOCAL", "4096 4096 4096", 64);
  // A real volume, whole and cut at 40 % (plain and gzip).
  const VolumeGrid grid = Phantom::grid({32, 32, 30}, glm::dvec3(0.0));
  const Volume ph = Phantom::thorax().voxelize(grid);
  for (const char* name : {"good.nii", "cut.nii", "cut.nii.gz"})
    write_volume(ph, (data.root / name).string());
  for (const char* name : {"cut.nii", "cut.nii.gz"})
    fs::resize_file(data.root / name, fs::file_size(data.root / name) * 4 / 10);
  Daemon d({"--data-root", data.root.string(), "--max-upload-mb", "4"});
  using P = std::pair<int, std::string>;
  std::vector<std::string> bodies;
  auto load = [&](const std::string& path) {
    const auto r = http_request(d.url(), "POST", "/v1/volumes", json{{"path", path}}.dump(),
                                "application/json", 10);
    bodies.push_back(r.body);
    return refusal(r);
  };
  EXPECT_EQ(load("points_out.mhd"), (P{403, "path"}));
  EXPECT_EQ(load("absolute_out.mhd"), (P{403, "path"}));
  EXPECT_EQ(load("fifo.nii"), (P{403, "path"}));  // never opened: it would block the loader
  EXPECT_EQ(load("fifo_data.mhd"), (P{403, "path"}));
  EXPECT_EQ(load("bomb.mha"), (P{422, "path"}));  // 68 G voxels declared: refused before reading
  EXPECT_NE(bodies.back().find("--max-voxels"), std::string::npos) << bodies.back();
  EXPECT_EQ(load("cut.nii"), (P{422, "path"}));
  EXPECT_NE(bodies.back().find("truncated"), std::string::npos) << bodies.back();
  EXPECT_EQ(load("cut.nii.gz"), (P{422, "path"}));
  EXPECT_NE(bodies.back().find("truncated"), std::string::npos) << bodies.back();
  EXPECT_EQ(load("garbage.nii"), (P{422, "path"}));
  // Uploads carry their voxels inline: a header naming any file is refused.
  auto upload = [&](const std::string& name, const std::string& bytes) {
    const auto r = http_request(d.url(), "POST", "/v1/volumes/upload?filename=" + name, bytes,
                                "application/octet-stream", 10);
    bodies.push_back(r.body);
    return refusal(r);
  };
  EXPECT_EQ(upload("environ.mha", mha("/proc/self/environ")), (P{422, "body"}));
  EXPECT_EQ(upload("zero.mha", mha("/dev/zero")), (P{422, "body"}));
  EXPECT_EQ(upload("passwd.nrrd",
                   "NRRD0004\ntype: short\ndimension: 3\nsizes: 8 8 8\nencoding: raw\nendian: "
                   "little\ndata file: /etc/passwd\n"),
            (P{422, "body"}));
  EXPECT_NE(bodies.back().find("inline"), std::string::npos) << bodies.back();
  // MetaIO spun for good on a negative NDims (the fuzzer's find): refused before it reads.
  EXPECT_EQ(upload("spin.mha",
                   "ObjectType = Image\nNDims = -1\nDimSize = 4 4 4\nElementType = "
                   "MET_SHORT\nElementDataFile = LOCAL\n"),
            (P{422, "body"}));
  std::ifstream cut(data.root / "cut.nii", std::ios::binary);
  EXPECT_EQ(upload("cut.nii", std::string((std::istreambuf_iterator<char>(cut)),
                                          std::istreambuf_iterator<char>())),
            (P{422, "body"}));
  // A folder of two series: the answer asks for one but names no UID (a study's identity).
  const fs::path chest = fs::path(data_dir()) / "ct" / "chest_ct_lidc_idri_0001";
  const fs::path abdomen = fs::path(data_dir()) / "ct" / "abdomen_ct_pancreatic_ct_cbct_seg_001";
  if (fs::is_directory(chest) && fs::is_directory(abdomen)) {
    fs::create_directories(data.root / "mixed");
    for (const fs::path& dir : {chest, abdomen}) {
      int k = 0;
      for (const auto& e : fs::recursive_directory_iterator(dir))
        if (e.path().extension() == ".dcm" && k++ < 2)
          fs::copy_file(e.path(), data.root / "mixed" /
                                      (dir.filename().string() + e.path().filename().string()));
    }
    EXPECT_EQ(load("mixed"), (P{422, "path"}));
    EXPECT_NE(bodies.back().find("fluoro info FOLDER lists them"), std::string::npos)
        << bodies.back();
    EXPECT_EQ(bodies.back().find("1.3.6.1"), std::string::npos)
        << "a DICOM UID in: " << bodies.back();
  } else {
    std::printf("real CT absent: the two-series case was not run\n");
  }
  // Nothing refused stayed loaded, and no answer named the server's folders.
  EXPECT_EQ(get_json(d.url(), "/v1/volumes")["volumes"].size(), 1u);
  for (const auto& b : bodies) {
    EXPECT_EQ(b.find(data.root.string()), std::string::npos) << b;
    EXPECT_EQ(b.find("/tmp/"), std::string::npos) << b;
  }
  EXPECT_EQ(refusal(http_request(d.url(), "POST", "/v1/volumes", R"({"path":"good.nii"})")).first,
            201);
  EXPECT_TRUE(alive(d));
}

TEST(Hostile, RacingDeletesAndAttachesEndWithADefiniteAnswer) {
  Daemon d({});
  for (int k = 0; k < 8; ++k) {
    const std::string id =
        create_session(d.url(), R"({"fps":10,"detector":{"cols":32,"rows":32}})");
    int a = 0, b = 0;
    std::thread t([&] {
      a = http_request(d.url(), "DELETE", "/v1/sessions/" + id, "", "application/json", 5).status;
    });
    b = http_request(d.url(), "DELETE", "/v1/sessions/" + id, "", "application/json", 5).status;
    t.join();
    EXPECT_EQ(std::min(a, b), 204) << "round " << k;
    EXPECT_EQ(std::max(a, b), 404) << "round " << k;
  }
  // A WebSocket attaching while its session ends: refused (404), or told "closing" and closed.
  int refused = 0, closed = 0;
  for (int k = 0; k < 8; ++k) {
    const std::string id =
        create_session(d.url(), R"({"fps":10,"detector":{"cols":32,"rows":32}})");
    std::thread t(
        [&] { http_request(d.url(), "DELETE", "/v1/sessions/" + id, "", "application/json", 5); });
    boost::asio::io_context ioc;
    RawWebSocket ws(ioc);
    bool done = false;
    try {
      connect(beast::get_lowest_layer(ws), d);
      ws.handshake("127.0.0.1", "/v1/sessions/" + id + "/ws");
    } catch (const std::exception&) {
      ++refused;
      done = true;
    }
    if (!done) {
      beast::flat_buffer buf;
      std::function<void()> read = [&] {
        ws.async_read(buf, [&](beast::error_code ec, std::size_t) {
          if (ec) {
            done = true;
            return;
          }
          buf.consume(buf.size());
          read();
        });
      };
      read();
      ioc.run_for(5s);
      closed += done;
    }
    t.join();
    EXPECT_TRUE(done) << "round " << k << ": the WebSocket neither refused nor closed";
  }
  std::printf("attach during delete: %d refused, %d closed\n", refused, closed);
  EXPECT_TRUE(alive(d));
}

fs::path token_file(const fs::path& dir) {
  const fs::path f = dir / "tokens.json";
  std::ofstream(f) << R"({"tokens": [
    {"name": "instructor", "token": "op-0123456789abcdef", "role": "operator"},
    {"name": "alice", "token": "alice-0123456789abcdef", "role": "trainee"},
    {"name": "bob", "token": "bob-0123456789abcdef", "role": "trainee"}]})";
  return f;
}

TEST(Hostile, TokensDecideWhoMayDoWhatAndTraineesSeeOnlyTheirOwnSessions) {
  const fs::path dir = scratch("auth");
  Daemon d({"--auth-token-file", token_file(dir).string(), "--data-root", dir.string()});
  const std::string op = "op-0123456789abcdef", alice = "alice-0123456789abcdef",
                    bob = "bob-0123456789abcdef";
  auto as = [&](const std::string& token, const std::string& method, const std::string& target,
                const std::string& body = "") {
    return http_request(d.url(), method, target, body, "application/json", 10, token);
  };
  using P = std::pair<int, std::string>;
  EXPECT_EQ(http_request(d.url(), "GET", "/healthz").status, 200);  // probes need no token
  EXPECT_EQ(refusal(as("", "GET", "/v1/sessions")), (P{401, "Authorization"}));
  EXPECT_EQ(refusal(as("not-a-token-0123456789", "POST", "/v1/sessions", "{}")),
            (P{401, "Authorization"}));
  EXPECT_EQ(as("", "GET", "/v1/sessions").header("WWW-Authenticate"), "Bearer");
  auto r = as(alice, "POST", "/v1/sessions", R"({"fps":10,"detector":{"cols":32,"rows":32}})");
  ASSERT_EQ(r.status, 201) << r.body;
  const std::string id = json::parse(r.body)["id"];
  EXPECT_EQ(as(alice, "GET", "/v1/sessions/" + id).status, 200);
  EXPECT_EQ(refusal(as(bob, "GET", "/v1/sessions/" + id)),
            (P{404, "id"}));  // not even its existence
  EXPECT_EQ(refusal(as(bob, "PATCH", "/v1/sessions/" + id, R"({"fps":5})")), (P{404, "id"}));
  EXPECT_EQ(refusal(as(bob, "DELETE", "/v1/sessions/" + id)), (P{404, "id"}));
  EXPECT_EQ(json::parse(as(bob, "GET", "/v1/sessions").body)["sessions"].size(), 0u);
  EXPECT_EQ(json::parse(as(alice, "GET", "/v1/sessions").body)["sessions"].size(), 1u);
  EXPECT_EQ(as(op, "GET", "/v1/sessions/" + id).status, 200);  // the operator sees every session
  EXPECT_EQ(refusal(as(alice, "POST", "/v1/volumes", R"({"path":"x.nii"})")).first, 403);
  EXPECT_EQ(refusal(as(alice, "DELETE", "/v1/volumes/phantom")).first, 403);
  EXPECT_EQ(refusal(as(op, "POST", "/v1/volumes", R"({"path":"no-such.nii"})")).first,
            404);  // allowed, then not found
  EXPECT_EQ(as(alice, "GET", "/metrics").status, 403);
  EXPECT_EQ(as(op, "GET", "/metrics").status, 200);
  // Streams: the token in the header (the C++ client) or the query (browsers), and only the
  // owner's.
  Collector c;
  c.keep_payloads = false;
  SessionClient::Options o;
  o.token = alice;
  SessionClient mine(d.url(), small_spec(32, 10), c.handlers(), o);
  EXPECT_TRUE(c.wait([&] { return c.frames.size() >= 2; }));
  auto handshake = [&](const std::string& target) {
    return status_of(raw_http(
        d,
        "GET " + target +
            " HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: Upgrade\r\nUpgrade: websocket\r\n"
            "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
        1000ms));
  };
  EXPECT_EQ(handshake("/v1/sessions/" + id + "/ws?token=" + alice), 101);
  EXPECT_EQ(handshake("/v1/sessions/" + id + "/ws?token=" + bob), 404);
  EXPECT_EQ(handshake("/v1/sessions/" + id + "/ws"), 401);
  EXPECT_EQ(status_of(raw_http(d,
                               "GET /v1/sessions/" + id + "/mjpeg?token=" + bob +
                                   " HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n",
                               1000ms)),
            404);
  EXPECT_EQ(status_of(raw_http(d,
                               "GET /v1/sessions/" + id + "/mjpeg?token=" + alice +
                                   " HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n",
                               1000ms)),
            200);
}

TEST(Hostile, OtherPagesAndOtherHostNamesCannotDriveTheServer) {
  Daemon d({});
  const std::string host = "127.0.0.1:" + d.url().substr(d.url().rfind(':') + 1),
                    self = "http://" + host;
  const std::string body = R"({"fps":5,"detector":{"cols":32,"rows":32}})";
  auto with = [&](const std::string& headers) {
    return status_of(raw_http(d, post_raw("/v1/sessions", body, headers, host)));
  };
  EXPECT_EQ(with("Origin: http://evil.example\r\n"), 403);  // a cross-site form POST or fetch
  EXPECT_EQ(with("Origin: null\r\n"), 403);                 // a sandboxed frame
  EXPECT_EQ(with("Origin: " + self + "\r\n"), 201);         // the page fluorod serves
  EXPECT_EQ(with(""), 201);                                 // curl, the C++ client
  // DNS rebinding: another name that resolves to this machine.
  EXPECT_EQ(
      status_of(raw_http(
          d, "GET /v1/sessions HTTP/1.1\r\nHost: evil.example:80\r\nConnection: close\r\n\r\n")),
      403);
  const std::string id = create_session(d.url(), body);
  const std::string upgrade = "GET /v1/sessions/" + id + "/ws HTTP/1.1\r\nHost: " + host +
                              "\r\nConnection: Upgrade\r\n"
                              "Upgrade: websocket\r\nSec-WebSocket-Version: "
                              "13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n";
  EXPECT_EQ(status_of(raw_http(d, upgrade + "Origin: http://evil.example\r\n\r\n", 1000ms)),
            403);  // new WebSocket() elsewhere
  EXPECT_EQ(status_of(raw_http(d, upgrade + "Origin: " + self + "\r\n\r\n", 1000ms)), 101);
}

int open_fds(pid_t pid) {
  int n = 0;
  for ([[maybe_unused]] const auto& e :
       fs::directory_iterator("/proc/" + std::to_string(pid) + "/fd"))
    ++n;
  return n;
}

TEST(Hostile, TlsServesHttpsAndWssOnOnePortToCurlAndTheCppClient) {
  const fs::path dir = scratch("tls");
  const std::string cert = (dir / "cert.pem").string(), key = (dir / "key.pem").string();
  const std::string make =
      "openssl req -x509 -newkey rsa:2048 -nodes -days 1 -subj /CN=127.0.0.1 "
      "-addext subjectAltName=IP:127.0.0.1 -keyout " +
      key + " -out " + cert + " 2> /dev/null";
  ASSERT_EQ(std::system(make.c_str()), 0) << "openssl could not make a test certificate";
  Daemon d({"--tls-cert", cert, "--tls-key", key});
  const std::string https = "https://" + d.url().substr(7);
  // curl: trusts the test's certificate when told to, refuses it otherwise.
  const std::string curl = "curl -sS --max-time 10 --cacert " + cert + " " + https + "/healthz";
  std::FILE* out = ::popen(curl.c_str(), "r");
  std::string got;
  for (char b[512]; std::fgets(b, sizeof b, out);) got += b;
  EXPECT_EQ(::pclose(out), 0);
  EXPECT_NE(got.find("\"status\":\"ok\""), std::string::npos) << got;
  EXPECT_NE(std::system(("curl -s --max-time 10 " + https + "/healthz > /dev/null").c_str()), 0)
      << "an unknown CA was trusted";
  // Plain HTTP on the TLS port gets no answer: nothing travels in clear.
  EXPECT_THROW(http_request(d.url(), "GET", "/healthz", "", "application/json", 3),
               std::runtime_error);
  // The C++ client: REST and the session's WebSocket over TLS.
  ::setenv("FLUORO_CA_FILE", cert.c_str(), 1);
  EXPECT_EQ(http_request(https, "GET", "/healthz").status, 200);
  {
    Collector c;
    c.keep_payloads = false;
    SessionClient s(https, small_spec(32, 10), c.handlers());
    EXPECT_TRUE(c.wait([&] { return c.frames.size() >= 3; })) << "no frames over WSS";
    protocol::Pose pose;
    pose.primary_deg = 20.0;
    const std::uint64_t seq = s.send(pose);
    EXPECT_TRUE(c.wait([&] {
      return std::any_of(c.events.begin(), c.events.end(),
                         [&](auto& e) { return e.type == "ack" && e.seq == seq; });
    }));
    s.remove();
  }
  ::unsetenv("FLUORO_CA_FILE");
  EXPECT_THROW(http_request(https, "GET", "/healthz"), std::runtime_error)
      << "the client trusted an unknown CA";
  EXPECT_TRUE(::kill(d.pid(), 0) == 0);
}

TEST(Hostile, HostileClientsDoNotStarveAGoodSession) {
  Daemon d(
      {"--header-timeout-s", "1", "--max-connections-per-ip", "1200", "--max-connections", "1300"});
  Collector good;
  good.keep_payloads = false;
  SessionClient s(d.url(), small_spec(64, 20), good.handlers());
  ASSERT_TRUE(good.wait([&] { return good.frames.size() >= 3; }));
  std::this_thread::sleep_for(500ms);
  const long rss0 = d.rss_kib();
  const int fd0 = open_fds(d.pid());
  const double t0 = protocol::steady_seconds();
  boost::asio::io_context ioc;

  // Slowloris: 50 connections that never finish their header are cut off after 1 s.
  std::vector<std::unique_ptr<beast::tcp_stream>> slow;
  for (int k = 0; k < 50; ++k) {
    slow.push_back(std::make_unique<beast::tcp_stream>(ioc));
    connect(*slow.back(), d);
    boost::asio::write(
        slow.back()->socket(),
        boost::asio::buffer(std::string("GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-A: ")));
  }
  // 1000 WebSockets on one session: --max-session-connections (8) take frames, the rest are
  // told "busy" and closed.
  const std::string victim =
      create_session(d.url(), R"({"fps":10,"detector":{"cols":32,"rows":32}})");
  std::vector<std::unique_ptr<RawWebSocket>> crowd;
  int upgraded = 0;
  for (int k = 0; k < 1000; ++k) {
    auto ws = std::make_unique<RawWebSocket>(ioc);
    beast::error_code ec;
    beast::get_lowest_layer(*ws).connect(
        boost::asio::ip::tcp::endpoint(
            boost::asio::ip::make_address("127.0.0.1"),
            std::uint16_t(std::stoi(d.url().substr(d.url().rfind(':') + 1)))),
        ec);
    if (!ec) ws->handshake("127.0.0.1", "/v1/sessions/" + victim + "/ws", ec);
    upgraded += !ec;
    crowd.push_back(std::move(ws));
  }
  const int connections = get_json(d.url(), "/v1/sessions/" + victim)["connections"];
  // A flood of injections on one session: bounded work, bounded echoes.
  Collector flood;
  flood.keep_payloads = false;
  SessionClient f(d.url(), small_spec(32, 5), flood.handlers());
  for (int k = 0; k < 1000; ++k) f.send(protocol::Injection{3, 4, 2, 300, std::nullopt});
  // An unread WebSocket fed with messages whose errors echo 60 KB each, then half-closed.
  const std::string deaf = create_session(d.url(), R"({"fps":5,"detector":{"cols":32,"rows":32}})");
  auto unread = raw_websocket(ioc, d, deaf);
  const std::string echo = R"({"type":"pose","seq":1,"x":")" + std::string(60000, 'a');
  for (int k = 0; k < 300; ++k) unread->write(boost::asio::buffer(echo));
  beast::get_lowest_layer(*unread).socket().shutdown(boost::asio::ip::tcp::socket::shutdown_send);
  std::this_thread::sleep_for(1500ms);
  const double t1 = protocol::steady_seconds();

  int cut_off = 0;
  for (auto& c : slow) {
    std::array<char, 256> b{};
    beast::error_code ec;
    c->socket().non_blocking(true);
    c->socket().read_some(boost::asio::buffer(b), ec);
    cut_off += ec == boost::asio::error::eof || ec == boost::asio::error::connection_reset ||
               (!ec && b[9] == '4');
  }
  const long rss1 = d.rss_kib();
  const json fl = get_json(d.url(), "/v1/sessions/" + f.session_id());
  double fps;
  {
    std::lock_guard lock(good.mutex);
    fps = fps_of(good.frames, t0, t1);
  }
  std::printf(
      "hostile clients over %.1f s: slowloris %d/50 cut off; %d of 1000 WebSockets upgraded, %d "
      "kept by the "
      "session; flood: %zu injections kept; good session %.1f fps (20 requested); RSS %+ld KiB; "
      "fds %d -> ",
      t1 - t0, cut_off, upgraded, connections, fl["injections"].size(), fps, rss1 - rss0, fd0);
  EXPECT_EQ(cut_off, 50);
  EXPECT_LE(connections, 8);
  EXPECT_LE(fl["injections"].size(), 64u);
  EXPECT_GE(fps, 0.9 * 20);
  EXPECT_TRUE(alive(d));
  if (rss_bounds()) EXPECT_LT(rss1 - rss0, 256 * 1024) << "KiB";
  slow.clear();
  crowd.clear();
  unread.reset();
  f.close();
  int fd1 = 0;
  for (int k = 0; k < 50; ++k) {
    std::this_thread::sleep_for(100ms);
    if ((fd1 = open_fds(d.pid())) <= fd0 + 1) break;
  }
  std::printf("%d\n", fd1);
  EXPECT_LE(fd1, fd0 + 1) << "file descriptors were left open";
}

}  // namespace
}  // namespace fluoro::test
