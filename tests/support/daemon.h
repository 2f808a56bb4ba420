// What the daemon tests share: a real fluorod process on an ephemeral loopback port, the
// requests and sockets they talk to it with, and the data folders they load from. Header-only
// (inline): each tests/server/test_*.cpp file of the test_server executable includes it.
#pragma once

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

// An injection into `label` (the other fields at their defaults: 300 mg/ml at the label's entry).
inline protocol::Injection injection(int label, double rate_ml_s, double duration_s) {
  protocol::Injection i;
  i.label = label;
  i.rate_ml_s = rate_ml_s;
  i.duration_s = duration_s;
  return i;
}

namespace fs = std::filesystem;
using namespace std::chrono_literals;
using nlohmann::json;
using protocol::http_request;
using protocol::SessionClient;
using protocol::SessionSpec;

inline std::string data_dir() {
  const char* d = std::getenv("FLUORO_DATA_DIR");
  return d && *d ? d : FLUORO_DATA_DIR_DEFAULT;
}

inline fs::path scratch(const std::string& name) {
  fs::path p =
      fs::temp_directory_path() / ("fluoro-test-" + std::to_string(::getpid()) + "-" + name);
  fs::remove_all(p);
  fs::create_directories(p);
  return p;
}

// RSS bounds hold for fluorod itself; under a sanitizer its shadow memory and quarantine count.
inline bool rss_bounds() {
  const char* v = std::getenv("FLUORO_RSS_BOUNDS");
  const bool on = !v || std::string(v) != "off";
  if (!on) std::printf("(RSS bound not checked: a sanitized daemon)\n");
  return on;
}

// The daemon under test: $FLUOROD (a sanitized build: tests/CMakeLists.txt asan.*, tsan.*), or
// the one built beside this test.
inline std::string fluorod_path() {
  const char* p = std::getenv("FLUOROD");
  return p && *p ? p : FLUOROD_PATH;
}

// One fluorod process, stopped (SIGTERM) when the object goes. `launcher`: a command that execs
// fluorod in its place (its arguments last), e.g. unshare(1) to give it a mount of its own.
// Starts args (args[0] looked up on PATH), its stderr to `log` and stdout to /dev/null (both
// the test's own when `log` is empty). Throws std::runtime_error naming it when it cannot.
inline pid_t spawn(std::vector<std::string> args, const fs::path& log = {}) {
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  if (!log.empty()) {
    posix_spawn_file_actions_addopen(&fa, 2, log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    posix_spawn_file_actions_addopen(&fa, 1, "/dev/null", O_WRONLY, 0);
  }
  pid_t pid = -1;
  const int failed = posix_spawnp(&pid, argv[0], &fa, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&fa);
  if (failed != 0) throw std::runtime_error("cannot start " + args[0]);
  return pid;
}

class Daemon {
 public:
  explicit Daemon(std::vector<std::string> args, const fs::path& dir = scratch("daemon"),
                  std::vector<std::string> launcher = {})
      : dir_(dir) {
    port_file_ = dir_ / "port";
    log_ = dir_ / "fluorod.log";
    std::vector<std::string> all = {fluorod_path(),      "--port",      "0",    "--port-file",
                                    port_file_.string(), "--log-level", "debug"};
    all.insert(all.end(), args.begin(), args.end());
    all.insert(all.begin(), launcher.begin(), launcher.end());
    pid_ = spawn(all, log_);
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

// A --auth-token-file in dir: an operator ("instructor", op-...) and two trainees (alice, bob).
inline fs::path token_file(const fs::path& dir) {
  const fs::path f = dir / "tokens.json";
  std::ofstream(f) << R"({"tokens": [
    {"name": "instructor", "token": "op-0123456789abcdef", "role": "operator"},
    {"name": "alice", "token": "alice-0123456789abcdef", "role": "trainee"},
    {"name": "bob", "token": "bob-0123456789abcdef", "role": "trainee"}]})";
  return f;
}

// Polls pred every 50 ms until it holds (true) or timeout passes (false).
template <class P>
bool until(P pred, std::chrono::milliseconds timeout = 20s) {
  for (auto end = std::chrono::steady_clock::now() + timeout;
       std::chrono::steady_clock::now() < end; std::this_thread::sleep_for(50ms))
    if (pred()) return true;
  return false;
}

inline json get_json(const std::string& url, const std::string& target) {
  auto r = http_request(url, "GET", target);
  EXPECT_EQ(r.status, 200) << target << ": " << r.body;
  return json::parse(r.body);
}

// The refusal's HTTP status and the field it names.
inline std::pair<int, std::string> refusal(const protocol::HttpReply& r) {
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
inline std::string create_session(const std::string& url, const std::string& body) {
  const auto r = http_request(url, "POST", "/v1/sessions", body);
  if (r.status != 201)
    throw std::runtime_error("create session: HTTP " + std::to_string(r.status) + ": " + r.body);
  return json::parse(r.body)["id"];
}

// A TCP connection to the daemon, for clients that misbehave on purpose.
inline void connect(beast::tcp_stream& s, const Daemon& d) {
  boost::asio::ip::tcp::resolver resolver(s.get_executor());
  s.connect(resolver.resolve("127.0.0.1", d.url().substr(d.url().rfind(':') + 1)));
}

// A bare WebSocket on a session: nothing reads from it unless the test does.
inline std::unique_ptr<RawWebSocket> raw_websocket(boost::asio::io_context& ioc, const Daemon& d,
                                                   const std::string& id) {
  auto ws = std::make_unique<RawWebSocket>(ioc);
  connect(beast::get_lowest_layer(*ws), d);
  ws->handshake("127.0.0.1", "/v1/sessions/" + id + "/ws");
  return ws;
}

inline double metric(const std::string& url, const std::string& name) {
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
  // Waits for an event that pred accepts (among all received so far).
  template <class P>
  bool wait_event(P pred, std::chrono::milliseconds timeout = 10s) {
    return wait([&] { return std::any_of(events.begin(), events.end(), pred); }, timeout);
  }
  std::size_t frame_count() {
    std::lock_guard lock(mutex);
    return frames.size();
  }
};

inline SessionSpec small_spec(int pixels, double fps,
                              protocol::PixelFormat f = protocol::PixelFormat::jpeg) {
  SessionSpec s;
  s.detector.cols = s.detector.rows = pixels;
  s.fps = fps;
  s.format = f;
  s.stream = protocol::StreamMode::continuous;
  return s;
}

inline std::vector<float> floats(const std::vector<std::uint8_t>& b) {
  std::vector<float> v(b.size() / 4);
  std::memcpy(v.data(), b.data(), v.size() * 4);
  return v;
}

inline double fps_of(const std::vector<protocol::ReceivedFrame>& f, double from_s, double to_s) {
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

}  // namespace fluoro::test
