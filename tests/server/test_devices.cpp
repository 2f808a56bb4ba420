// Devices end to end on a real daemon: a trainer's 250 Hz point updates (binary FLDP) against a
// 30 fps session, the device-to-frame latency by seq, the tips event against the frame's own
// projection matrix, refusals naming the field (JSON and hostile binary), and an injection
// through a catheter filling its lumen before the bolus starts.
#include <algorithm>

#include "support/daemon.h"
#include "support/devices.h"

namespace fluoro::test {
namespace {

using protocol::Device;
using protocol::DeviceKind;
using protocol::DevicePoint;

glm::dvec2 project(const std::array<double, 12>& m, const DevicePoint& x) {
  const double w = m[8] * x[0] + m[9] * x[1] + m[10] * x[2] + m[11];
  return {(m[0] * x[0] + m[1] * x[1] + m[2] * x[2] + m[3]) / w,
          (m[4] * x[0] + m[5] * x[1] + m[6] * x[2] + m[7]) / w};
}

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, std::size_t(q * double(v.size())))];
}

std::vector<json> events_of(Collector& c, const std::string& type) {
  std::lock_guard lock(c.mutex);
  std::vector<json> out;
  for (const auto& e : c.events)
    if (e.type == type) out.push_back(json::parse(e.json));
  return out;
}

// A trainer's session: a catheter up the aorta and a wire in it that advances 0.1 mm every
// 4 ms for `seconds`, each update the wire's whole polyline subdivided `per_segment` times
// (7: about 2,000 points), as FLDP. Prints the frame rate, the device-to-frame latency by seq
// and the render time; checks every tips event against the frame header's projection.
// Returns the frame rate delivered and the median render time (ms).
std::pair<double, double> trainer_run(int per_segment, double seconds) {
  Daemon d({});
  Collector c;
  c.keep_payloads = false;
  SessionSpec spec = small_spec(128, 30, protocol::PixelFormat::float32);
  spec.pose.primary_deg = 20;  // oblique: the tip's pixel depends on all of the matrix
  spec.pose.secondary_deg = 10;
  spec.devices = std::vector<Device>{catheter(up_the_aorta(-120, 40)),
                                     wire(up_the_aorta(-120, 20))};  // in its lumen
  SessionClient s(d.url(), spec, c.handlers());
  EXPECT_TRUE(c.wait([&] { return c.frames.size() >= 3; }));
  std::map<std::uint64_t, DevicePoint> tip_at_seq;  // the wire's tip each update put it at
  const double t0 = protocol::steady_seconds();
  int sent = 0;
  std::size_t points = 0;
  for (int k = 0; protocol::steady_seconds() < t0 + seconds; ++k) {
    protocol::DevicePoints u{"wire1", up_the_aorta(-120, 20 + 0.1 * (k % 200))};
    std::vector<DevicePoint> fine;
    const auto& q = u.points;
    for (std::size_t i = 0; i + 1 < q.size() && fine.size() < 1999; ++i)
      for (int h = 0; h < per_segment && fine.size() < 1999; ++h)
        fine.push_back({q[i][0], q[i][1], q[i][2] + (q[i + 1][2] - q[i][2]) * h / per_segment});
    fine.push_back(q.back());
    u.points = fine;
    points = std::max(points, fine.size());
    DevicePoint tip = u.points.back();
    for (double& v : tip) v = double(float(v));  // as FLDP carries it
    tip_at_seq[s.send_points(u)] = tip;
    ++sent;
    const double wait_s = t0 + 0.004 * (k + 1) - protocol::steady_seconds();
    if (wait_s > 0) std::this_thread::sleep_for(std::chrono::duration<double>(wait_s));
  }
  const double t1 = protocol::steady_seconds();
  std::this_thread::sleep_for(500ms);
  std::lock_guard lock(c.mutex);
  const double fps = fps_of(c.frames, t0, t1);
  std::vector<double> latency, render_ms;
  for (const auto& f : c.frames) {
    if (f.latency_ms && tip_at_seq.count(f.header.last_seq)) latency.push_back(*f.latency_ms);
    if (f.received_s >= t0 && f.received_s <= t1) render_ms.push_back(f.header.render_us / 1e3);
  }
  std::printf(
      "%d point updates (%zu points, FLDP) in %.2f s (%.0f Hz): %.1f fps delivered at 30 "
      "requested; device-to-frame latency over %zu frames: p50 %.1f ms, p99 %.1f ms; render "
      "(anatomy and devices, 128x128) p50 %.1f ms, p99 %.1f ms\n",
      sent, points, t1 - t0, sent / (t1 - t0), fps, latency.size(), percentile(latency, 0.5),
      percentile(latency, 0.99), percentile(render_ms, 0.5), percentile(render_ms, 0.99));
  EXPECT_GT(sent / (t1 - t0), 200.0);  // the client kept its rate
  // Most frames reflect a newer update (bounds in frames delivered, not in a speed: the
  // frame rate is this machine's).
  EXPECT_GT(double(latency.size()), 0.5 * fps * seconds);
  EXPECT_EQ(metric(d.url(), "fluoro_control_errors_total"), 0.0);
  // Every frame's tips event: the frame's seq, and the tip the client projects itself with
  // the frame header's matrix, to 0.05 px.
  std::map<std::uint64_t, const protocol::ReceivedFrame*> by_number;
  for (const auto& f : c.frames) by_number[f.header.frame] = &f;
  std::size_t checked = 0;
  double worst = 0;
  for (const json& e : [&] {
         std::vector<json> out;
         for (const auto& ev : c.events)
           if (ev.type == "tips") out.push_back(json::parse(ev.json));
         return out;
       }()) {
    auto f = by_number.find(e["frame"].get<std::uint64_t>());
    if (f == by_number.end()) continue;  // a frame replaced while unsent goes with its event
    const auto& h = f->second->header;
    EXPECT_EQ(e["seq"].get<std::uint64_t>(), h.last_seq);
    EXPECT_EQ(e["tips"].size(), 2u);
    if (e["tips"].size() != 2) continue;
    EXPECT_EQ(e["tips"][0]["id"], "cath1");
    const auto w = e["tips"][1];
    EXPECT_EQ(w["id"], "wire1");
    auto tip = tip_at_seq.find(h.last_seq);
    if (tip == tip_at_seq.end()) continue;  // the spec's own devices (seq 0)
    const glm::dvec2 want = project(h.projection, tip->second);
    worst = std::max({worst, std::abs(w["px"][0].get<double>() - want.x),
                      std::abs(w["px"][1].get<double>() - want.y)});
    ++checked;
  }
  std::printf("tips events checked against the header's projection: %zu, worst %.2e px\n", checked,
              worst);
  EXPECT_GT(double(checked), 0.5 * fps * seconds);
  EXPECT_LE(worst, 0.05);
  return {fps, percentile(render_ms, 0.5)};
}

TEST(Devices, At250HzTheSessionHoldsItsFrameRateAndTheTipsMatchTheProjection) {
  // A 300-point wire: the device pass is cheap, so 250 Hz updates must leave the session the
  // frame rate its render time allows, up to the 30 asked (within 20 %: not a speed claim; a
  // fixed 20 fps failed on a slower day's llvmpipe, 52 ms a frame, with or without updates).
  const auto [fps, render_ms] = trainer_run(1, 3.0);
  EXPECT_GE(fps, 0.8 * std::min(30.0, 1000.0 / render_ms));
}

TEST(Devices, At250HzA2000PointWireCostsTheSessionOnlyItsRenderTime) {
  // 2,000 points: on llvmpipe the device pass itself (~19 us a segment) bounds the frame rate;
  // the updates must cost none of it beyond that (parse and apply: 3 % of a core).
  const auto [fps, render_ms] = trainer_run(7, 3.0);
  EXPECT_GE(fps, 0.8 * std::min(30.0, 1000.0 / render_ms));
}

// A recreated session has its devices where the last point updates put them (FLDP and JSON
// alike), not where the session's spec first had them.
TEST(Devices, ARecreatedSessionKeepsTheDevicesLastPoints) {
  Daemon d({});
  SessionClient::Options options;
  options.recreate = true;
  Collector c;
  c.keep_payloads = false;
  SessionSpec spec = small_spec(32, 5);
  spec.devices = std::vector<Device>{wire(up_the_aorta(-120, 20))};
  SessionClient client(d.url(), spec, c.handlers(), options);
  protocol::DevicePoints moved{"wire1", up_the_aorta(-120, 35)};
  const std::uint64_t seq = client.send_points(moved);
  ASSERT_TRUE(c.wait_event([&](auto& e) { return e.type == "ack" && e.seq == seq; }))
      << "the point update was not acknowledged";
  const std::string old_id = client.session_id();
  ASSERT_EQ(http_request(d.url(), "DELETE", "/v1/sessions/" + old_id).status, 204);
  ASSERT_TRUE(c.wait_event([](auto& e) { return e.type == "recreated"; }, 15s)) << c.closed;
  const json s = get_json(d.url(), "/v1/sessions/" + client.session_id());
  ASSERT_EQ(s["devices"].size(), 1u) << s.dump();
  const json tip = s["devices"][0]["points"].back();
  EXPECT_NEAR(tip[2].get<double>(), moved.points.back()[2], 1e-3) << s["devices"].dump();
  EXPECT_EQ(s["devices"][0]["points"].size(), moved.points.size());
}

TEST(Devices, BadDevicesAndHostileBinaryAreRefusedByFieldAndTheSessionStreamsOn) {
  Daemon d({});
  Collector c;
  c.keep_payloads = false;
  SessionClient s(d.url(), small_spec(64, 20), c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 3; }));
  EXPECT_TRUE(events_of(c, "tips").empty());  // no devices: no tips, no device code
  const std::uint64_t set = s.send(protocol::Devices{{wire(up_the_aorta(-100, 0))}});
  ASSERT_TRUE(c.wait([&] {
    return !c.frames.empty() && c.frames.back().header.last_seq >= set &&
           std::any_of(c.events.begin(), c.events.end(), [](auto& e) { return e.type == "tips"; });
  }));
  auto error_field = [&](std::uint64_t seq) {
    std::string field = "<no error>";
    c.wait([&] {
      for (const auto& e : c.events)
        if (e.type == "error" && e.seq == seq) {
          field = e.field;
          return true;
        }
      return false;
    });
    return field;
  };
  // JSON: the point rules against this device's radius, an unknown id, a set's limits.
  const protocol::DevicePoints sharp{"wire1",
                                     {{0, 0, 0}, {5, 0, 0}, {5.15, 0.2598, 0}, {5.45, 0.2598, 0}}};
  EXPECT_EQ(error_field(s.send(sharp)), "points[2]");
  EXPECT_EQ(error_field(s.send(protocol::DevicePoints{"wire9", up_the_aorta(0, 10)})), "id");
  s.send_text(
      R"({"type":"devices","seq":900,"devices":[{"id":"c","kind":"catheter","points":[[0,0,0],[0,0,10]],"outer_mm":1.0,"inner_mm":1.0}]})");
  EXPECT_EQ(error_field(900), "devices[0].inner_mm");
  s.send_text(
      R"({"type":"devices","seq":901,"devices":[{"id":"c","kind":"guidewire","points":[[0,0,0],[0,0,10]],"diameter_mm":0.5,"material":"gold"}]})");
  EXPECT_EQ(error_field(901), "devices[0].material");
  // Hostile binary: the seq is read from an FLDP header when there is one.
  auto fldp = [](std::uint64_t seq, const std::string& id, std::vector<DevicePoint> p) {
    const auto b = protocol::encode_device_points(seq, protocol::DevicePoints{id, std::move(p)});
    return std::string(b.begin(), b.end());
  };
  std::string b = fldp(910, "wire1", up_the_aorta(0, 10));
  b[16] = char(b[16] + 1);  // a count that lies
  s.send_binary(b);
  EXPECT_EQ(error_field(910), "count");
  b = fldp(911, "wire1", up_the_aorta(0, 10));
  const float nan = std::numeric_limits<float>::quiet_NaN();
  std::memcpy(b.data() + 28 + 12 * 3 + 4, &nan, 4);
  s.send_binary(b);
  EXPECT_EQ(error_field(911), "points[3]");
  s.send_binary(fldp(912, "wire7", up_the_aorta(0, 10)));
  EXPECT_EQ(error_field(912), "id");
  b = fldp(913, "wire1", up_the_aorta(0, 10));
  b[0] = 'X';
  s.send_binary(b);
  s.send_binary("FLD");  // short: no seq to name
  ASSERT_TRUE(c.wait([&] {
    return std::count_if(c.events.begin(), c.events.end(), [](auto& e) {
             return e.type == "error" && !e.seq && (e.field == "magic" || e.field.empty());
           }) >= 2;
  }));
  // A PATCH names the field the same way; the session's devices are unchanged by all of it.
  const auto r = http_request(
      d.url(), "PATCH", "/v1/sessions/" + s.session_id(),
      R"({"devices":[{"id":"x","kind":"coil","points":[[0,0,0],[0,0,1]],"wire_mm":0.3,"loop_mm":4,"pitch_mm":0.1}]})");
  EXPECT_EQ(refusal(r), std::make_pair(400, std::string("devices[0].pitch_mm")));
  const json state = get_json(d.url(), "/v1/sessions/" + s.session_id());
  ASSERT_EQ(state["devices"].size(), 1u);
  EXPECT_EQ(state["devices"][0]["id"], "wire1");
  EXPECT_EQ(state["devices"][0]["points"].size(), up_the_aorta(-100, 0).size());
  const std::size_t n = c.frame_count();
  EXPECT_TRUE(c.wait([&] { return c.frames.size() >= n + 3; }));
  // A good point update still goes through, text or binary.
  const std::uint64_t ok = s.send_points(protocol::DevicePoints{"wire1", up_the_aorta(-90, 10)});
  EXPECT_TRUE(c.wait([&] { return !c.frames.empty() && c.frames.back().header.last_seq >= ok; }));
}

TEST(Devices, AnInjectionThroughACatheterFillsItsLumenBeforeTheBolusStarts) {
  Daemon d({});
  Collector c;
  SessionSpec spec = small_spec(128, 20, protocol::PixelFormat::float32);
  spec.adaptive = false;
  const auto points = up_the_aorta(-120, 60);  // 180 mm, the tip in the descending aorta
  spec.devices = std::vector<Device>{catheter(points)};
  SessionClient s(d.url(), spec, c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 3; }));
  // The line integral at the pixels of a point 30 mm from each end of the catheter.
  auto at = [&](const protocol::ReceivedFrame& f, const DevicePoint& x) {
    const glm::dvec2 px = project(f.header.projection, x);
    const auto v = floats(f.payload);
    return double(v[std::size_t(std::lround(px.y)) * f.header.width + std::lround(px.x)]);
  };
  const DevicePoint proximal = points[60], distal = points[points.size() - 61];
  double p0, d0;
  {
    std::lock_guard lock(c.mutex);
    p0 = at(c.frames.back(), proximal);
    d0 = at(c.frames.back(), distal);
  }
  // 0.1 ml/s through a 1.07 mm lumen: the front moves at 111 mm/s; 180 mm fill in 1.62 s.
  protocol::Injection in;
  in.rate_ml_s = 0.1;
  in.duration_s = 5;
  in.device = "cath1";
  const std::uint64_t seq = s.send(in);
  ASSERT_TRUE(c.wait_event([&](auto& e) { return e.type == "injection" && e.seq == seq; }));
  const json echo = events_of(c, "injection").back();
  const double area = 3.14159265358979 * 0.535 * 0.535;
  std::printf("injection through cath1: lumen fill %.3f s (180 mm x %.3f mm^2 / 100 mm^3/s)\n",
              echo["lumen_fill_s"].get<double>(), area);
  EXPECT_NEAR(echo["lumen_fill_s"].get<double>(), 180 * area / 100, 2e-3);
  EXPECT_EQ(echo["tip_mm"], json(points.back()));
  // The contrast front passes the proximal point first: a frame with it darkened and the
  // distal one not yet (the front reaches it 1.1 s later), then both.
  double p1 = 0, d1 = 0;
  ASSERT_TRUE(c.wait(
      [&] {
        p1 = at(c.frames.back(), proximal);
        d1 = at(c.frames.back(), distal);
        return p1 > p0 + 0.02;
      },
      10s));
  std::printf("lumen filling: proximal p %.3f -> %.3f, distal %.3f -> %.3f\n", p0, p1, d0, d1);
  EXPECT_NEAR(d1, d0, 0.005);
  double d2 = 0;
  ASSERT_TRUE(c.wait(
      [&] {
        d2 = at(c.frames.back(), distal);
        return d2 > d0 + 0.02;
      },
      10s));
  const json state = get_json(d.url(), "/v1/sessions/" + s.session_id());
  EXPECT_EQ(state["devices"][0]["lumen_contrast_mg_ml"], 300.0);
  std::printf("lumen full: distal p %.3f -> %.3f\n", d0, d2);
}

// DSA and roadmap with a device, against one-shot renders of the same devices (no contrast):
// DSA is the live image less the mask's, so a device that has not moved cancels and one that
// moved shows where it went and where it was; the roadmap equals the live image exactly (the
// device on top, no trail), since it gathers no opacity under a device.
TEST(Devices, DsaShowsAMovedDeviceAndTheRoadmapTheLiveOneOnTop) {
  Daemon d({});
  Collector c;
  SessionSpec spec = small_spec(64, 15, protocol::PixelFormat::float32);
  spec.adaptive = false;
  auto live = [&](const std::vector<DevicePoint>& points) {
    SessionSpec one = spec;
    one.subtraction.reset();  // the native frame: a one-shot render has no mask to subtract
    one.devices = std::vector<Device>{wire(points)};
    const auto r = http_request(d.url(), "POST", "/v1/render", protocol::to_json(one));
    EXPECT_EQ(r.status, 200) << r.body;
    return floats(std::vector<std::uint8_t>(r.body.begin(), r.body.end()));
  };
  const auto a = up_the_aorta(-100, 0), b = up_the_aorta(-80, 20), cc = up_the_aorta(-120, -20),
             dd = up_the_aorta(-110, -10);
  spec.subtraction = protocol::Subtraction::dsa;
  spec.devices = std::vector<Device>{wire(a)};
  SessionClient s(d.url(), spec, c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 3; }));
  auto frame_after = [&](std::uint64_t seq) {
    std::vector<float> v;
    EXPECT_TRUE(c.wait([&] {
      if (c.frames.empty() || c.frames.back().header.last_seq < seq) return false;
      v = floats(c.frames.back().payload);
      return true;
    }));
    return v;
  };
  auto max_abs_diff = [](const std::vector<float>& x, const std::vector<float>& y) {
    double m = 0;
    for (std::size_t k = 0; k < x.size(); ++k) m = std::max(m, double(std::abs(x[k] - y[k])));
    return x.size() == y.size() ? m : 1e9;
  };
  const std::vector<float> zero(64 * 64, 0.0f);
  {
    std::lock_guard lock(c.mutex);
    EXPECT_LT(max_abs_diff(floats(c.frames.back().payload), zero), 1e-6);  // unmoved: cancels
  }
  const auto ref_a = live(a), ref_b = live(b);
  const auto moved = frame_after(s.send_points({"wire1", b}));
  std::vector<float> want(ref_a.size());
  double shown = 0;
  for (std::size_t k = 0; k < want.size(); ++k) {
    want[k] = ref_b[k] - ref_a[k];
    shown = std::max(shown, double(std::abs(want[k])));
  }
  const double dsa_error = max_abs_diff(moved, want);
  std::printf(
      "DSA of a wire moved 20 mm: largest |live - mask| %.3f, off the one-shot renders' "
      "difference by %.2e\n",
      shown, dsa_error);
  EXPECT_GT(shown, 0.05);
  EXPECT_LT(dsa_error, 1e-4);
  // Roadmap from the same mask (the wire at a): moved twice more, no contrast.
  s.send(protocol::SubtractionSetting{protocol::Subtraction::roadmap});
  frame_after(s.send_points({"wire1", cc}));
  const auto road = frame_after(s.send_points({"wire1", dd}));
  const auto ref_d = live(dd);
  const double road_error = max_abs_diff(road, ref_d);
  std::printf("roadmap after moving the wire: off the live one-shot render by %.2e\n", road_error);
  EXPECT_LT(road_error, 1e-4);
}

}  // namespace
}  // namespace fluoro::test
