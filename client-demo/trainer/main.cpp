// fluoro-trainer: what a haptic-trainer integration does with fluorod. A device loop at a high
// control rate (250 Hz by default, like a haptic device) drives the C-arm along a scripted
// path; the trainee presses the fluoroscopy pedal, injects contrast, and releases the pedal.
// It prints the delivered frame rate, the pose-to-frame latency, and checks that no frame
// arrives while the pedal is up.
//
//   fluoro-trainer --url http://127.0.0.1:8080 [--duration 8] [--control-hz 250] [--fps 30]
//                  [--size 512x512] [--volume phantom]
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "fluoro/protocol/client.h"

namespace {

using namespace fluoro::protocol;

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, std::size_t(q * double(v.size())))];
}

double arg(const std::string& flag, const std::string& v, double lo, double hi) {
  char* end = nullptr;
  const double d = std::strtod(v.c_str(), &end);
  if (end == v.c_str() || *end || !std::isfinite(d) || d < lo || d > hi) {
    std::cerr << "fluoro-trainer: " << flag << ": '" << v << "' must be in [" << lo << ", " << hi
              << "]\n";
    std::exit(2);
  }
  return d;
}

}  // namespace

int main(int argc, char** argv) {
  std::string url = "http://127.0.0.1:8080", volume = "phantom";
  std::string token = fluoro::protocol::token_from_env();  // --token, or $FLUORO_TOKEN
  double duration = 8, control_hz = 250, fps = 30;
  int cols = 512, rows = 512;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i], v = argv[i + 1];
    if (a == "--url")
      url = v;
    else if (a == "--token")
      token = v;
    else if (a == "--volume")
      volume = v;
    else if (a == "--duration")
      duration = arg(a, v, 3, 3600);
    else if (a == "--control-hz")
      control_hz = arg(a, v, 1, 2000);
    else if (a == "--fps")
      fps = arg(a, v, 1, 60);
    else if (a == "--size" && std::sscanf(v.c_str(), "%dx%d", &cols, &rows) == 2) {
    } else {
      std::cerr << "fluoro-trainer: unknown or bad option " << a
                << "\nusage: fluoro-trainer --url URL [--token T] [--duration S] [--control-hz HZ] "
                   "[--fps F] [--size WxH] "
                   "[--volume ID]\n";
      return 2;
    }
  }
  if (argc % 2 == 0) {
    std::cerr << "fluoro-trainer: " << argv[argc - 1] << " needs a value\n";
    return 2;
  }

  std::mutex mutex;
  std::vector<double> arrivals, latencies;
  std::atomic<bool> pedal_down{false};
  std::atomic<double> pedal_released_at{0};
  int frames_after_release = 0, injections_echoed = 0;
  std::vector<std::string> errors;

  SessionSpec spec;
  spec.volume = volume;
  spec.fps = fps;
  spec.stream = StreamMode::pedal;  // frames only while the pedal is down, as on a C-arm
  spec.pedal = false;
  spec.detector.cols = cols;
  spec.detector.rows = rows;
  SessionClient::Handlers h;
  h.on_frame = [&](const ReceivedFrame& f) {
    std::lock_guard lock(mutex);
    // Frames rendered before the release may still be on the wire; allow 250 ms for them.
    if (!pedal_down && pedal_released_at > 0 && f.received_s > pedal_released_at + 0.25)
      ++frames_after_release;
    arrivals.push_back(f.received_s);
    if (f.latency_ms) latencies.push_back(*f.latency_ms);
  };
  h.on_event = [&](const Event& e) {
    std::lock_guard lock(mutex);
    if (e.type == "error") errors.push_back(e.field + ": " + e.message);
    if (e.type == "injection") ++injections_echoed;
  };
  std::unique_ptr<SessionClient> client;
  try {
    SessionClient::Options opt;
    opt.token = token;
    client = std::make_unique<SessionClient>(url, spec, h, opt);
  } catch (const std::exception& e) {
    std::cerr << "fluoro-trainer: " << e.what() << "\n";
    return 1;
  }
  std::printf("fluoro-trainer: session %s on %s, %dx%d at %.0f fps, device loop %.0f Hz\n",
              client->session_id().c_str(), volume.c_str(), cols, rows, fps, control_hz);

  // The script: pedal down at 0.5 s, inject at 1.5 s, pedal up 1 s before the end.
  const double t0 = steady_seconds();
  const double press = 0.5, inject = 1.5, release = duration - 1.0;
  bool pressed = false, injected = false, released = false;
  std::uint64_t controls = 0;
  double streamed_from = 0, streamed_to = 0;
  auto next = std::chrono::steady_clock::now();
  const auto period = std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double>(1.0 / control_hz));
  for (;;) {
    const double t = steady_seconds() - t0;
    if (t >= duration) break;
    if (!pressed && t >= press) {
      client->send(Pedal{true});
      pedal_down = true;
      pressed = true;
      streamed_from = steady_seconds();
    }
    if (!injected && t >= inject) {
      client->send(Injection{3, 4.0, 2.0, 300.0, std::nullopt});
      injected = true;
    }
    if (!released && t >= release) {
      client->send(Pedal{false});
      pedal_down = false;
      pedal_released_at = steady_seconds();
      streamed_to = steady_seconds();
      released = true;
    }
    // A catheterisation-like C-arm motion: a slow LAO/RAO swing with a cranial tilt.
    Pose p;
    p.primary_deg = 30.0 * std::sin(2.0 * M_PI * t / 5.0);
    p.secondary_deg = 15.0 * std::sin(2.0 * M_PI * t / 7.0);
    client->send(p);
    ++controls;
    next += period;
    std::this_thread::sleep_until(next);
  }
  client->remove();
  client->close();

  std::lock_guard lock(mutex);
  std::vector<double> streamed;
  for (double a : arrivals)
    if (a >= streamed_from && a <= streamed_to) streamed.push_back(a);
  const double delivered =
      streamed.size() > 1 ? double(streamed.size() - 1) / (streamed.back() - streamed.front()) : 0;
  std::printf("controls sent        %llu (%.0f Hz)\n", (unsigned long long)controls,
              double(controls) / duration);
  std::printf(
      "frames received      %zu, %.1f fps delivered while the pedal was down (%.0f requested)\n",
      arrivals.size(), delivered, fps);
  std::printf("pose-to-frame        p50 %.1f ms, p99 %.1f ms (%zu samples)\n",
              percentile(latencies, 0.5), percentile(latencies, 0.99), latencies.size());
  std::printf("after pedal release  %d frame(s)\n", frames_after_release);
  std::printf("injection echoed     %s\n", injections_echoed ? "yes" : "no");
  for (const auto& e : errors) std::printf("error                %s\n", e.c_str());
  const bool ok =
      !arrivals.empty() && frames_after_release == 0 && injections_echoed == 1 && errors.empty();
  return ok ? 0 : 1;
}
