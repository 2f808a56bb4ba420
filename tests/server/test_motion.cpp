// Patient motion end to end on a real daemon: a session breathes and beats only when asked,
// each of its frames comes with a "motion" event whose signals a trainer can gate on (the R
// waves one RR interval apart), a DSA taken while the patient breathes misregisters and one
// under a breath-hold does not, and bad settings are refused naming the field.
#include "fluoro/renderer/motion.h"
#include "support/daemon.h"

namespace fluoro::test {
namespace {

std::vector<json> motion_events(Collector& c, std::uint64_t from_seq) {
  std::lock_guard lock(c.mutex);
  std::vector<json> out;
  for (const auto& e : c.events)
    if (e.type == "motion" && e.seq && *e.seq >= from_seq) out.push_back(json::parse(e.json));
  return out;
}

// The largest |p - mask| of the frames reflecting seq and later, after the first `skip`.
double largest_dsa(Collector& c, std::uint64_t seq, std::size_t skip = 2) {
  std::lock_guard lock(c.mutex);
  double worst = 0;
  std::size_t seen = 0;
  for (const auto& f : c.frames) {
    if (f.header.last_seq < seq || seen++ < skip) continue;
    for (float v : floats(f.payload)) worst = std::max(worst, double(std::abs(v)));
  }
  return worst;
}

TEST(Motion, ABreathingSessionSignalsItsPhasesAndItsDsaMisregisters) {
  Daemon d({});
  Collector c;
  SessionSpec spec = small_spec(128, 20, protocol::PixelFormat::float32);
  spec.subtraction = protocol::Subtraction::dsa;
  spec.adaptive = false;
  SessionClient s(d.url(), spec, c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 5; }));
  // Off by default: no motion events, a still patient, a DSA of zero.
  EXPECT_TRUE(motion_events(c, 0).empty());
  EXPECT_LT(largest_dsa(c, 0), 1e-6);
  json state = get_json(d.url(), "/v1/sessions/" + s.session_id());
  EXPECT_EQ(state["motion"]["respiration"]["on"], false);
  EXPECT_DOUBLE_EQ(state["motion"]["respiration"]["dome_mm"].get<double>(), -80.0);

  // Breathing every 2 s (15 mm at the dome) and a heart at 120 bpm; the mask stays the one
  // taken at end-expiration, as when a patient breathes during a run.
  protocol::MotionSetting m;
  m.respiration.on = true;
  m.respiration.period_s = 2;
  m.respiration.amplitude_mm = 15;
  m.cardiac.on = true;
  m.cardiac.rate_bpm = 120;
  const std::uint64_t seq = s.send(m);
  ASSERT_TRUE(c.wait(
      [&] {
        return std::count_if(c.frames.begin(), c.frames.end(),
                             [&](const auto& f) { return f.header.last_seq >= seq; }) >= 50;
      },
      30s));
  const std::vector<json> ev = motion_events(c, seq);
  ASSERT_GE(ev.size(), 40u);
  std::vector<std::uint64_t> r_waves;
  double lo = 1, hi = 0;
  for (const json& e : ev) {
    const double phase = e["breathing"]["phase"], signal = e["breathing"]["signal"];
    EXPECT_GE(phase, 0.0);
    EXPECT_LT(phase, 1.0);
    EXPECT_NEAR(signal, breathing_signal(phase * 2, 2, 2), 1e-9);  // the default shape n = 2
    EXPECT_NEAR(e["cardiac"]["signal"].get<double>(),
                cardiac_signal(e["cardiac"]["phase"].get<double>()), 1e-9);
    for (const auto& r : e["cardiac"]["r_waves_us"]) r_waves.push_back(r.get<std::uint64_t>());
    lo = std::min(lo, signal);
    hi = std::max(hi, signal);
  }
  std::printf("%zu motion events: breathing signal %.3f to %.3f, %zu R waves\n", ev.size(), lo, hi,
              r_waves.size());
  EXPECT_LT(lo, 0.1);  // the trace went round
  EXPECT_GT(hi, 0.9);
  ASSERT_GE(r_waves.size(), 4u);
  for (std::size_t k = 1; k < r_waves.size(); ++k)  // one RR interval (0.5 s) apart, to 2 us
    EXPECT_NEAR(double(r_waves[k] - r_waves[k - 1]), 5e5, 2.0);
  // A frame's motion event names the frame and precedes it; its time is the render's.
  {
    std::lock_guard lock(c.mutex);
    std::map<std::uint64_t, std::uint64_t> capture;
    for (const auto& f : c.frames) capture[f.header.frame] = f.header.capture_us;
    std::size_t matched = 0;
    for (const json& e : ev) {
      auto f = capture.find(e["frame"].get<std::uint64_t>());
      if (f == capture.end()) continue;
      ++matched;
      EXPECT_LE(e["t_us"].get<std::uint64_t>(), f->second);  // rendered from t_us to capture
    }
    EXPECT_GT(matched, ev.size() / 2);
  }
  const double breathing_dsa = largest_dsa(c, seq);
  std::printf("DSA while breathing: largest |p - mask| %.3f\n", breathing_dsa);
  EXPECT_GT(breathing_dsa, 0.05);  // the diaphragm and the ribs moved against the mask

  // "Hold your breath", the heart off, a new mask: the subtraction is clean again.
  protocol::MotionSetting hold;
  hold.respiration.hold = true;
  hold.cardiac.on = false;
  s.send(hold);
  const std::uint64_t mask = s.send(protocol::Mask{});
  ASSERT_TRUE(c.wait(
      [&] {
        return std::count_if(c.frames.begin(), c.frames.end(),
                             [&](const auto& f) { return f.header.last_seq >= mask; }) >= 10;
      },
      20s));
  const double held_dsa = largest_dsa(c, mask, 3);
  std::printf("DSA under breath-hold: largest |p - mask| %.2e\n", held_dsa);
  EXPECT_LT(held_dsa, 1e-6);
  const std::vector<json> held = motion_events(c, mask);
  ASSERT_GE(held.size(), 5u);
  for (const json& e : held) {
    EXPECT_EQ(e["breathing"]["hold"], true);
    EXPECT_EQ(e["breathing"]["signal"], held.front()["breathing"]["signal"]);
    EXPECT_FALSE(e.contains("cardiac"));
  }
  state = get_json(d.url(), "/v1/sessions/" + s.session_id());
  EXPECT_EQ(state["motion"]["respiration"]["hold"], true);
  EXPECT_EQ(state["motion"]["cardiac"]["on"], false);
}

TEST(Motion, BadMotionSettingsNameTheFieldAndTheSessionKeepsStreaming) {
  Daemon d({});
  Collector c;
  SessionClient s(d.url(), small_spec(64, 20), c.handlers());
  ASSERT_TRUE(c.wait([&] { return !c.frames.empty(); }));
  const std::vector<std::pair<std::string, std::string>> bad = {
      {R"({"type":"motion","seq":301,"respiration":{"amplitude_mm":31}})",
       "respiration.amplitude_mm"},
      {R"({"type":"motion","seq":302,"respiration":{"period_s":"fast"}})", "respiration.period_s"},
      {R"({"type":"motion","seq":303,"respiration":{"shape":2.5}})", "respiration.shape"},
      {R"({"type":"motion","seq":304,"cardiac":{"centre_mm":[1,2]}})", "cardiac.centre_mm"},
      {R"({"type":"motion","seq":305,"cardiac":{"rate_bpm":1e308}})", "cardiac.rate_bpm"},
      {R"({"type":"motion","seq":306,"breathing":{}})", "breathing"},
      // Each value valid, the heart too small for the beat: the renderer's limit, by name.
      {R"({"type":"motion","seq":307,"cardiac":{"on":true,"amplitude_mm":15,"radius_mm":31}})",
       "motion"},
  };
  for (const auto& [msg, field] : bad) {
    s.send_text(msg);
    const std::uint64_t seq = json::parse(msg)["seq"];
    ASSERT_TRUE(c.wait_event([&](const auto& e) { return e.type == "error" && e.seq == seq; }))
        << msg;
    std::lock_guard lock(c.mutex);
    const auto e = std::find_if(c.events.begin(), c.events.end(),
                                [&](const auto& e) { return e.type == "error" && e.seq == seq; });
    EXPECT_EQ(e->field, field) << msg << ": " << e->message;
  }
  // siddon cannot follow motion: refused either way round, by PATCH too.
  EXPECT_EQ(refusal(http_request(d.url(), "PATCH", "/v1/sessions/" + s.session_id(),
                                 R"({"method":"siddon","motion":{"respiration":{"on":true}}})")),
            (std::pair<int, std::string>{400, "method"}));
  EXPECT_EQ(refusal(http_request(d.url(), "POST", "/v1/sessions",
                                 R"({"motion":{"cardiac":{"on":true,"radius_mm":-4}}})")),
            (std::pair<int, std::string>{400, "motion.cardiac.radius_mm"}));
  const std::size_t n = c.frame_count();
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= n + 5; })) << "the session stopped streaming";
  const json state = get_json(d.url(), "/v1/sessions/" + s.session_id());
  EXPECT_EQ(state["motion"]["cardiac"]["on"], false);
  EXPECT_EQ(state["method"], "raymarch");
}

}  // namespace
}  // namespace fluoro::test
