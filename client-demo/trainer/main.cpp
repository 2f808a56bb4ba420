// fluoro-trainer: what a haptic-trainer integration does with fluorod. A device loop at a high
// control rate (250 Hz by default, like a haptic device) sends the trainee's moves; the trainee
// presses the fluoroscopy pedal, injects contrast, and releases the pedal.
//
// Two scripts:
// - the C-arm (default): the C-arm swings along a scripted path, an injection into a vessel
//   label; prints the delivered frame rate, the pose-to-frame latency, and checks that no frame
//   arrives while the pedal is up.
// - --devices: a 5 F catheter and a 0.035" guidewire go up the aorta from the right iliac
//   artery along the volume's vessel axes (GET /v1/volumes/{id}/vessels, vessel_path.h), the
//   wire leading; the wire is pulled out, and contrast is injected through the catheter. The
//   points go as binary FLDP updates, one device a tick. Prints the frame rate, the
//   device-update-to-frame latency by seq, and the tip pixel error: the server's `tips` event
//   against the trainer's own projection of its tip through the frame header's matrix.
//
//   fluoro-trainer --url http://127.0.0.1:8080 [--devices] [--duration 8] [--control-hz 250]
//                  [--fps 30] [--size 512x512] [--volume phantom] [--path 9,3,2,1]
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <deque>
#include <iostream>
#include <map>
#include <mutex>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "fluoro/protocol/client.h"
#include "fluoro/sim/devices.h"
#include "vessel_path.h"

namespace {

using namespace fluoro::protocol;
using fluoro::trainer::Vec3;
using nlohmann::json;

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, std::size_t(q * double(v.size())))];
}

[[noreturn]] void usage_error(const std::string& what) {
  std::cerr << "fluoro-trainer: " << what
            << "\nusage: fluoro-trainer --url URL [--token T] [--devices] [--duration S] "
               "[--control-hz HZ] [--fps F] [--size WxH] [--volume ID] [--path L1,L2,...]\n";
  std::exit(2);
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

struct Options {
  std::string url = "http://127.0.0.1:8080", volume = "phantom";
  std::string token = token_from_env();  // --token, or $FLUORO_TOKEN
  double duration = 8, control_hz = 250, fps = 30;
  int cols = 512, rows = 512;
  bool devices = false;
  std::vector<int> path = {9, 3, 2, 1};  // right iliac, descending aorta, arch, ascending aorta
};

Options parse(int argc, char** argv) {
  Options o;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--devices") {
      o.devices = true;
      continue;
    }
    if (i + 1 >= argc) usage_error(a + " needs a value");
    const std::string v = argv[++i];
    if (a == "--url")
      o.url = v;
    else if (a == "--token")
      o.token = v;
    else if (a == "--volume")
      o.volume = v;
    else if (a == "--duration")
      o.duration = arg(a, v, 3, 3600);
    else if (a == "--control-hz")
      o.control_hz = arg(a, v, 1, 2000);
    else if (a == "--fps")
      o.fps = arg(a, v, 1, 60);
    else if (a == "--size") {
      if (std::sscanf(v.c_str(), "%dx%d", &o.cols, &o.rows) != 2) usage_error("--size: WxH");
    } else if (a == "--path") {
      o.path.clear();
      std::stringstream in(v);
      for (std::string l; std::getline(in, l, ',');) o.path.push_back(int(arg(a, l, 1, 255)));
      if (o.path.empty()) usage_error("--path: one vessel label at least");
    } else {
      usage_error("unknown or bad option " + a);
    }
  }
  return o;
}

SessionSpec base_spec(const Options& o) {
  SessionSpec spec;
  spec.volume = o.volume;
  spec.fps = o.fps;
  spec.stream = StreamMode::pedal;  // frames only while the pedal is down, as on a C-arm
  spec.pedal = false;
  spec.detector.cols = o.cols;
  spec.detector.rows = o.rows;
  return spec;
}

std::unique_ptr<SessionClient> open_session(const Options& o, const SessionSpec& spec,
                                            SessionClient::Handlers h) {
  SessionClient::Options opt;
  opt.token = o.token;
  return std::make_unique<SessionClient>(o.url, spec, std::move(h), opt);
}

// Sleeps to the next tick of a fixed grid; a loop that fell behind skips the ticks it missed
// rather than sending them in a burst (a burst would run into --max-controls-per-s).
class Ticker {
 public:
  explicit Ticker(double hz)
      : period_(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
            std::chrono::duration<double>(1.0 / hz))),
        next_(std::chrono::steady_clock::now()) {}
  void wait() {
    next_ += period_;
    const auto now = std::chrono::steady_clock::now();
    if (next_ < now) next_ = now;
    std::this_thread::sleep_until(next_);
  }

 private:
  std::chrono::steady_clock::duration period_;
  std::chrono::steady_clock::time_point next_;
};

// ---- The C-arm script ----
int run_carm(const Options& o) {
  std::mutex mutex;
  std::vector<double> arrivals, latencies;
  std::atomic<bool> pedal_down{false};
  std::atomic<double> pedal_released_at{0};
  int frames_after_release = 0, injections_echoed = 0;
  std::vector<std::string> errors;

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
    client = open_session(o, base_spec(o), h);
  } catch (const std::exception& e) {
    std::cerr << "fluoro-trainer: " << e.what() << "\n";
    return 1;
  }
  std::printf("fluoro-trainer: session %s on %s, %dx%d at %.0f fps, device loop %.0f Hz\n",
              client->session_id().c_str(), o.volume.c_str(), o.cols, o.rows, o.fps, o.control_hz);

  // The script: pedal down at 0.5 s, inject at 1.5 s, pedal up 1 s before the end.
  const double t0 = steady_seconds();
  const double press = 0.5, inject = 1.5, release = o.duration - 1.0;
  bool pressed = false, injected = false, released = false;
  std::uint64_t controls = 0;
  double streamed_from = 0, streamed_to = 0;
  Ticker tick(o.control_hz);
  for (;;) {
    const double t = steady_seconds() - t0;
    if (t >= o.duration) break;
    if (!pressed && t >= press) {
      client->send(Pedal{true});
      pedal_down = true;
      pressed = true;
      streamed_from = steady_seconds();
    }
    if (!injected && t >= inject) {
      Injection inj;  // into the descending aorta (label 3), mid-vessel
      inj.label = 3;
      inj.rate_ml_s = 4.0;
      inj.duration_s = 2.0;
      client->send(inj);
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
    tick.wait();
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
              double(controls) / o.duration);
  std::printf(
      "frames received      %zu, %.1f fps delivered while the pedal was down (%.0f requested)\n",
      arrivals.size(), delivered, o.fps);
  std::printf("pose-to-frame        p50 %.1f ms, p99 %.1f ms (%zu samples)\n",
              percentile(latencies, 0.5), percentile(latencies, 0.99), latencies.size());
  std::printf("after pedal release  %d frame(s)\n", frames_after_release);
  std::printf("injection echoed     %s\n", injections_echoed ? "yes" : "no");
  for (const auto& e : errors) std::printf("error                %s\n", e.c_str());
  const bool ok =
      !arrivals.empty() && frames_after_release == 0 && injections_echoed == 1 && errors.empty();
  return ok ? 0 : 1;
}

// ---- The devices script ----

// The chain of vessel axes the path follows, from the server's vessels of the volume.
std::vector<fluoro::trainer::VesselAxis> fetch_chain(const Options& o) {
  const HttpReply r = http_request(o.url, "GET", "/v1/volumes/" + o.volume + "/vessels", "",
                                   "application/json", 30.0, o.token);
  if (r.status != 200)
    throw std::runtime_error("GET /v1/volumes/" + o.volume +
                             "/vessels: " + std::to_string(r.status) + " " + r.body);
  std::map<int, fluoro::trainer::VesselAxis> by_label;
  const json reply = json::parse(r.body);  // kept: a range-for over a temporary's member dangles
  for (const json& v : reply.at("vessels")) {
    fluoro::trainer::VesselAxis a;
    a.label = v.at("label").get<int>();
    const json& c = v.at("centreline");
    a.a = {c[0][0], c[0][1], c[0][2]};
    a.b = {c[1][0], c[1][1], c[1][2]};
    a.radius_mm = v.at("radius_mm").get<double>();
    by_label[a.label] = a;
  }
  std::vector<fluoro::trainer::VesselAxis> chain;
  for (int l : o.path) {
    auto it = by_label.find(l);
    if (it == by_label.end())
      throw std::runtime_error("--path: volume " + o.volume + " has no vessel label " +
                               std::to_string(l));
    chain.push_back(it->second);
  }
  return chain;
}

std::vector<DevicePoint> as_points(const std::vector<Vec3>& v) {
  std::vector<DevicePoint> out;
  out.reserve(v.size());
  for (const Vec3& p : v) out.push_back({p.x, p.y, p.z});
  return out;
}

// A 0.035" (0.89 mm) nitinol guidewire with a 30 mm Pt-W tip coil, and a 5 F (1.67 / 1.07 mm)
// catheter of Pebax with 30 % BaSO4 and two Pt-Ir marker bands near its tip.
Device guidewire(std::vector<DevicePoint> points) {
  Device d;
  d.id = "wire1";
  d.kind = DeviceKind::guidewire;
  d.points = std::move(points);
  d.material = "nitinol";
  d.diameter_mm = 0.89;
  d.tip = DeviceTip{30.0, "pt_w"};
  return d;
}
Device catheter(std::vector<DevicePoint> points) {
  Device d;
  d.id = "cath1";
  d.kind = DeviceKind::catheter;
  d.points = std::move(points);
  d.material = "pebax_baso4_30";
  d.outer_mm = 1.67;
  d.inner_mm = 1.07;
  d.markers = {{1.5, 1.0, "pt_ir"}, {21.5, 1.0, "pt_ir"}};
  return d;
}

// Where the wire's and the catheter's tips are (arc length along the path, mm) at script time
// t. Leapfrogging, as by hand: the wire advances while the catheter is held, until it leads by
// kLead; then the catheter follows over it to kTrail behind its tip; so only one device moves
// at a time (one point update a tick). Then the wire is pulled back into the catheter and out.
struct Script {
  static constexpr double kLead = 60, kTrail = 15, kStartWire = 35, kStartCath = 20;
  double press = 0.5, advance_end = 0, retract_end = 0, inject = 0, release = 0, end = 0;
  double wire_end = 0, cath_end = 0;  // arc lengths at the end of the advance
  double advance_mm_s = 0, retract_mm_s = 0;
  Script(double duration, double path_mm) {
    end = duration;
    advance_end = press + 0.55 * (duration - 1.0);
    retract_end = advance_end + 0.2 * (duration - 1.0);
    inject = retract_end + 0.05;
    release = duration - 0.5;
    wire_end = path_mm - 5.0;
    cath_end = wire_end - kTrail;
    const double travel = (wire_end - kStartWire) + (cath_end - kStartCath);
    advance_mm_s = travel / (advance_end - press);
    retract_mm_s = (wire_end - 5.0) / (retract_end - advance_end);
  }
  // {wire tip, catheter tip}; a wire tip below 0 means the wire is out.
  std::array<double, 2> at(double t) const {
    if (t <= press) return {kStartWire, kStartCath};
    if (t < advance_end) {
      double moved = (t - press) * advance_mm_s;  // total travel of both so far
      double w = kStartWire, c = kStartCath;
      for (;;) {  // alternate: wire to lead kLead, catheter to trail kTrail
        const double wire_step = std::min(c + kLead, wire_end) - w;
        if (moved <= wire_step) return {w + moved, c};
        w += wire_step;
        moved -= wire_step;
        const double cath_step = std::min(w - kTrail, cath_end) - c;
        if (moved <= cath_step) return {w, c + moved};
        c += cath_step;
        moved -= cath_step;
        if (wire_step <= 0 && cath_step <= 0) return {w, c};
      }
    }
    if (t < retract_end) return {wire_end - (t - advance_end) * retract_mm_s, cath_end};
    return {-1, cath_end};
  }
};

int run_devices(const Options& o) {
  fluoro::trainer::VesselPath path;
  try {
    path = fluoro::trainer::vessel_path(fetch_chain(o));
    // The protocol's point rules and the bend rule, checked here for the thickest tube the path
    // carries.
    check_device_points(as_points(path.points), "path");
    fluoro::sim::check_bends(as_points(path.points), fluoro::trainer::kMaxTubeRadiusMm, "path");
  } catch (const std::exception& e) {
    std::cerr << "fluoro-trainer: " << e.what() << "\n";
    return 1;
  }
  const Script script(o.duration, path.length_mm);

  struct Sent {
    double at_s;
    std::string id;  // the device it moved ("" for a whole set)
  };
  std::mutex mutex;
  std::map<std::uint64_t, Sent> pending;  // device updates no frame reflects yet
  // Each device's tips as sent, by seq (an absent tip: the device was removed).
  std::map<std::string, std::map<std::uint64_t, std::optional<Vec3>>> tips_sent;
  std::vector<double> arrivals, every_latency, newest_latency, tip_errors;
  std::atomic<bool> pedal_down{false};
  std::atomic<double> pedal_released_at{0};
  int frames_after_release = 0, injections_echoed = 0, frames_with_devices = 0,
      frames_without_tips = 0, tips_seq_mismatch = 0, tips_unknown = 0;
  std::optional<json> last_tips;  // the event sent just before its frame
  std::vector<std::string> errors;

  SessionClient::Handlers h;
  h.on_event = [&](const Event& e) {
    std::lock_guard lock(mutex);
    if (e.type == "error") errors.push_back(e.field + ": " + e.message);
    if (e.type == "injection") ++injections_echoed;
    if (e.type == "tips") last_tips = json::parse(e.json);
  };
  h.on_frame = [&](const ReceivedFrame& f) {
    std::lock_guard lock(mutex);
    if (!pedal_down && pedal_released_at > 0 && f.received_s > pedal_released_at + 0.25)
      ++frames_after_release;
    arrivals.push_back(f.received_s);
    // Latency by seq: every update this frame is the first to reflect, and the newest of them.
    const auto upto = pending.upper_bound(f.header.last_seq);
    for (auto it = pending.begin(); it != upto; ++it)
      every_latency.push_back((f.received_s - it->second.at_s) * 1e3);
    if (upto != pending.begin())
      newest_latency.push_back((f.received_s - std::prev(upto)->second.at_s) * 1e3);
    pending.erase(pending.begin(), upto);
    // The tips: the server's pixel against this frame's matrix applied to the tip as sent.
    std::optional<json> tips;
    tips.swap(last_tips);  // taken: the next frame needs its own event
    if (!tips || (*tips)["frame"].get<std::uint64_t>() != f.header.frame) {
      ++frames_without_tips;
      return;
    }
    ++frames_with_devices;
    const std::uint64_t seq = (*tips)["seq"].get<std::uint64_t>();
    if (seq != f.header.last_seq) ++tips_seq_mismatch;
    const auto& m = f.header.projection;
    for (const json& t : (*tips)["tips"]) {
      const auto dev = tips_sent.find(t["id"].get<std::string>());
      if (dev == tips_sent.end()) {
        ++tips_unknown;
        continue;
      }
      auto it = dev->second.upper_bound(seq);
      if (it == dev->second.begin() || !std::prev(it)->second) {
        ++tips_unknown;  // reported before it was sent, or after it was removed
        continue;
      }
      const Vec3 p = *std::prev(it)->second;
      const double w = m[8] * p.x + m[9] * p.y + m[10] * p.z + m[11];
      const double x = (m[0] * p.x + m[1] * p.y + m[2] * p.z + m[3]) / w;
      const double y = (m[4] * p.x + m[5] * p.y + m[6] * p.z + m[7]) / w;
      tip_errors.push_back(std::hypot(t["px"][0].get<double>() - x, t["px"][1].get<double>() - y));
    }
  };

  // LAO 30 opens the arch; a 400 mm detector with the table 34 mm to the head centres the path
  // (z -158 ... 90 mm) in the field.
  SessionSpec spec = base_spec(o);
  spec.pose.primary_deg = 30;
  spec.pose.table_mm = std::array<double, 3>{0, 0, 34};
  spec.detector.width_mm = spec.detector.height_mm = 400;
  std::unique_ptr<SessionClient> client;
  try {
    client = open_session(o, spec, h);
  } catch (const std::exception& e) {
    std::cerr << "fluoro-trainer: " << e.what() << "\n";
    return 1;
  }
  std::printf("fluoro-trainer: session %s on %s, %dx%d at %.0f fps, device loop %.0f Hz\n",
              client->session_id().c_str(), o.volume.c_str(), o.cols, o.rows, o.fps, o.control_hz);
  std::printf("path                 labels");
  for (int l : o.path) std::printf(" %d", l);
  std::printf(
      ": %zu points, %.0f mm; advance %.0f mm/s (leapfrog), wire out at %.0f mm/s, inject at "
      "%.1f s\n",
      path.points.size(), path.length_mm, script.advance_mm_s, script.retract_mm_s, script.inject);

  auto device_points = [&](double s0, double s1) {
    return as_points(fluoro::trainer::path_between(path, s0, s1));
  };
  // Every send of a device's points goes through here: the seq's send time (while the pedal is
  // down: no frame reflects an update before) and its tip.
  auto record = [&](std::uint64_t seq, double at, const std::string& id,
                    const std::vector<DevicePoint>* points) {
    std::lock_guard lock(mutex);
    if (pedal_down) pending[seq] = {at, id};
    if (points)
      tips_sent[id][seq] = Vec3{points->back()[0], points->back()[1], points->back()[2]};
    else
      tips_sent[id][seq] = std::nullopt;
  };
  auto send_set = [&](const std::vector<Device>& set) {
    const double at = steady_seconds();
    const std::uint64_t seq = client->send(Devices{set});
    for (const char* id : {"wire1", "cath1"}) {
      const auto d = std::find_if(set.begin(), set.end(), [&](auto& x) { return x.id == id; });
      record(seq, at, id, d == set.end() ? nullptr : &d->points);
    }
  };
  auto start = script.at(0);
  std::array<std::vector<DevicePoint>, 2> now = {device_points(0, start[0]),
                                                 device_points(0, start[1])};
  send_set({catheter(now[1]), guidewire(now[0])});

  const double t0 = steady_seconds();
  bool pressed = false, wire_out = false, injected = false, released = false;
  std::uint64_t updates = 0;
  double streamed_from = 0, streamed_to = 0;
  std::array<double, 2> last = start;
  Ticker tick(o.control_hz);
  for (;;) {
    const double t = steady_seconds() - t0;
    if (t >= o.duration) break;
    if (!pressed && t >= script.press) {
      client->send(Pedal{true});
      pedal_down = pressed = true;
      streamed_from = steady_seconds();
    }
    const auto want = script.at(t);
    if (!wire_out && want[0] < 0) {  // the wire is out: the catheter alone
      send_set({catheter(device_points(0, want[1]))});
      wire_out = true;
      ++updates;
    } else {
      // The device that moved (at most one a tick, leapfrogging) gets an FLDP update.
      for (int k = 0; k < 2; ++k) {
        if (k == 0 && wire_out) continue;
        if (std::abs(want[k] - last[k]) < 1e-6) continue;
        DevicePoints p{k == 0 ? "wire1" : "cath1", device_points(0, std::max(want[k], 5.0))};
        const double at = steady_seconds();
        const std::uint64_t seq = client->send_points(p);
        record(seq, at, p.id, &p.points);
        ++updates;
        break;
      }
    }
    last = want;
    if (!injected && t >= script.inject) {
      Injection inj;
      inj.rate_ml_s = 4.0;
      inj.duration_s = 2.0;
      inj.device = "cath1";
      client->send(inj);
      injected = true;
    }
    if (!released && t >= script.release) {
      client->send(Pedal{false});
      pedal_down = false;
      pedal_released_at = streamed_to = steady_seconds();
      released = true;
    }
    tick.wait();
  }
  client->remove();
  client->close();

  std::lock_guard lock(mutex);
  std::vector<double> streamed;
  for (double a : arrivals)
    if (a >= streamed_from && a <= streamed_to) streamed.push_back(a);
  const double delivered =
      streamed.size() > 1 ? double(streamed.size() - 1) / (streamed.back() - streamed.front()) : 0;
  const double worst_tip =
      tip_errors.empty() ? NAN : *std::max_element(tip_errors.begin(), tip_errors.end());
  std::printf("device updates sent  %llu (%.0f Hz while moving; FLDP, one device a tick)\n",
              (unsigned long long)updates, double(updates) / (script.retract_end - script.press));
  std::printf(
      "frames received      %zu, %.1f fps delivered while the pedal was down (%.0f requested)\n",
      arrivals.size(), delivered, o.fps);
  std::printf(
      "update-to-frame      every update: p50 %.1f ms, p99 %.1f ms (%zu); newest per "
      "frame: p50 %.1f ms, p99 %.1f ms (%zu)\n",
      percentile(every_latency, 0.5), percentile(every_latency, 0.99), every_latency.size(),
      percentile(newest_latency, 0.5), percentile(newest_latency, 0.99), newest_latency.size());
  std::printf(
      "tip pixel error      p50 %.2g px, max %.2g px (%zu tips in %d frames; %d frames "
      "without a tips event, %d seq mismatches, %d unknown tips)\n",
      percentile(tip_errors, 0.5), worst_tip, tip_errors.size(), frames_with_devices,
      frames_without_tips, tips_seq_mismatch, tips_unknown);
  std::printf("after pedal release  %d frame(s)\n", frames_after_release);
  std::printf("injection echoed     %s\n", injections_echoed ? "yes" : "no");
  for (const auto& e : errors) std::printf("error                %s\n", e.c_str());
  const bool ok = !arrivals.empty() && frames_after_release == 0 && injections_echoed == 1 &&
                  errors.empty() && !tip_errors.empty() && worst_tip <= 0.05 &&
                  tips_seq_mismatch == 0 && tips_unknown == 0 && frames_without_tips == 0;
  return ok ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  const Options o = parse(argc, argv);
  return o.devices ? run_devices(o) : run_carm(o);
}
