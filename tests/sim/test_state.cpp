// The simulation's pure rules (sim/state.h): a spec merged on top of a state, a control
// message applied, the cost check; and the physiology's phases. No daemon, no GL.
#include <gtest/gtest.h>

#include "fluoro/renderer/phantom.h"
#include "fluoro/sim/physiology.h"
#include "fluoro/sim/state.h"
#include "support/refusal.h"

namespace fluoro::sim {
namespace {

using test::refusal;

protocol::Control control(std::uint64_t seq, protocol::Body b) { return {seq, std::move(b)}; }

constexpr glm::ivec3 kDims{128, 128, 118};

TEST(SessionState, MergeTakesPresentFieldsAndKeepsAbsentOnes) {
  SessionState base;
  base.pose.primary_deg = 10;
  base.tube.ma = 7;
  protocol::SessionSpec spec;
  spec.pose.secondary_deg = -20;
  spec.detector.cols = 64;
  spec.beam.kvp = 70;
  spec.effects.noise = true;
  spec.effects.collimation = std::array<double, 4>{0.1, 0.2, 0.3, 0.4};
  spec.subtraction = protocol::Subtraction::roadmap;
  spec.fps = 12;
  const SessionState s = merged(base, spec);
  EXPECT_EQ(s.pose.primary_deg, 10);  // absent: kept
  EXPECT_EQ(s.pose.secondary_deg, -20);
  EXPECT_EQ(s.detector.cols, 64);
  EXPECT_EQ(s.detector.rows, 512);
  EXPECT_EQ(s.tube.kvp, 70);
  EXPECT_EQ(s.tube.ma, 7);
  EXPECT_TRUE(s.effects.noise);
  EXPECT_DOUBLE_EQ(s.effects.collimation.top, 0.3);
  EXPECT_EQ(s.subtraction, protocol::Subtraction::roadmap);
  EXPECT_EQ(s.fps, 12);
  EXPECT_EQ(s.method, Method::raymarch);
}

TEST(SessionState, MergeRefusesAnInvalidResultNamingTheField) {
  const SessionState base;
  protocol::SessionSpec sod;
  sod.pose.sod_mm = base.pose.sid_mm + 10;  // each field valid, the pair not
  EXPECT_EQ(refusal([&] { merged(base, sod); }).field(), "pose");

  protocol::SessionSpec big;
  big.detector.cols = 5000;
  big.detector.rows = 5000;
  const InvalidSetting e = refusal([&] { merged(base, big); });
  EXPECT_EQ(e.field(), "detector");

  protocol::SessionSpec method;
  method.method = "magic";
  EXPECT_EQ(refusal([&] { merged(base, method); }).field(), "method");

  protocol::SessionSpec poly;
  poly.method = "slices";
  poly.beam.polychromatic = true;
  const InvalidSetting p = refusal([&] { merged(base, poly); });
  EXPECT_EQ(p.field(), "beam.polychromatic");
  EXPECT_NE(std::string(p.what()).find("raymarch"), std::string::npos) << p.what();
}

TEST(SessionState, ControlsChangeOnlyWhatTheyName) {
  const SessionState s;
  protocol::Pose pose;
  pose.primary_deg = 30;
  Applied a = apply(s, control(5, pose), kDims, {});
  EXPECT_EQ(a.state.pose.primary_deg, 30);
  EXPECT_EQ(a.state.pose.secondary_deg, s.pose.secondary_deg);
  EXPECT_EQ(a.state.last_seq, 5u);
  EXPECT_FALSE(a.retime || a.mask || a.injection);

  a = apply(s, control(6, protocol::FrameRate{15}), kDims, {});
  EXPECT_EQ(a.state.fps, 15);
  EXPECT_TRUE(a.retime);
  a = apply(s, control(7, protocol::FrameRate{s.fps}), kDims, {});
  EXPECT_FALSE(a.retime);  // the same rate: the grid goes on

  a = apply(s, control(8, protocol::Pedal{true}), kDims, {});
  EXPECT_TRUE(a.state.pedal);
  a = apply(s, control(9, protocol::Format{protocol::PixelFormat::float32}), kDims, {});
  EXPECT_EQ(a.state.display.format, protocol::PixelFormat::float32);
  a = apply(s, control(10, protocol::SubtractionSetting{protocol::Subtraction::dsa}), kDims, {});
  EXPECT_EQ(a.state.subtraction, protocol::Subtraction::dsa);

  protocol::BeamSetting beam;
  beam.kvp = 90;
  beam.abc = true;
  a = apply(s, control(11, beam), kDims, {});
  EXPECT_EQ(a.state.tube.kvp, 90);
  EXPECT_TRUE(a.state.tube.abc);
  EXPECT_EQ(a.state.tube.ma, s.tube.ma);

  protocol::Effects fx;
  fx.blur_px = 1.5;
  a = apply(s, control(12, fx), kDims, {});
  EXPECT_EQ(a.state.effects.blur_px, 1.5);
  EXPECT_FALSE(a.state.effects.noise);
}

TEST(SessionState, ActionsLeaveTheSettingsAlone) {
  SessionState s;
  s.pose.primary_deg = 12;
  Applied a = apply(s, control(3, protocol::Mask{}), kDims, {});
  EXPECT_TRUE(a.mask);
  EXPECT_EQ(a.state.pose.primary_deg, 12);
  EXPECT_EQ(a.state.last_seq, 3u);

  protocol::Injection in;
  in.label = 2;
  in.rate_ml_s = 4;
  in.duration_s = 2;
  a = apply(s, control(4, in), kDims, {});
  ASSERT_TRUE(a.injection);
  EXPECT_EQ(a.injection->label, 2);

  s.method = Method::siddon;  // contrast renders with raymarch only
  const InvalidSetting e = refusal([&] { apply(s, control(5, in), kDims, {}); });
  EXPECT_EQ(e.field(), "method");
  EXPECT_NE(std::string(e.what()).find("siddon"), std::string::npos) << e.what();
}

TEST(SessionState, CostIsRaysTimesSamplesAgainstTheMethodsLimit) {
  SessionState s;
  s.detector.cols = s.detector.rows = 4096;  // 16.8 M rays
  const glm::ivec3 big{512, 512, 512};       // ~887 voxels across: ~1.7 k samples at 0.5
  const InvalidSetting e = refusal([&] { check_cost(s, big, {}); });
  EXPECT_EQ(e.field(), "detector");
  EXPECT_NE(std::string(e.what()).find("--max-job-samples"), std::string::npos) << e.what();
  EXPECT_NO_THROW(check_cost(s, big, {1e12, 3e8, 8}));

  s.method = Method::siddon;  // the CPU limit, and its own flag in the message
  s.detector.cols = s.detector.rows = 1024;
  const InvalidSetting cpu = refusal([&] { check_cost(s, big, {}); });
  EXPECT_NE(std::string(cpu.what()).find("--max-cpu-job-samples"), std::string::npos);
  s.detector.cols = s.detector.rows = 256;  // 65 k rays x 1536 crossings = 1e8
  EXPECT_NO_THROW(check_cost(s, big, {}));
  s.method = Method::seed;  // a slice a voxel: 1024^2 x 887 = 9.3e8, under the GPU's limit
  s.detector.cols = s.detector.rows = 1024;
  EXPECT_NO_THROW(check_cost(s, big, {}));
  s.detector.cols = s.detector.rows = 4096;
  EXPECT_EQ(refusal([&] { check_cost(s, big, {}); }).field(), "detector");

  // A control that raises the cost over the limit is refused whole.
  SessionState ok;
  protocol::DetectorSetting d;
  d.cols = d.rows = 4096;
  EXPECT_EQ(refusal([&] { apply(ok, control(1, d), big, {}); }).field(), "detector");
}

TEST(SessionState, PedalModeDecidesStreamingAndFluoroTime) {
  SessionState s;
  EXPECT_TRUE(s.streaming());  // continuous: the beam is on
  s.stream = protocol::StreamMode::pedal;
  EXPECT_FALSE(s.streaming());
  s.pedal = true;
  EXPECT_TRUE(s.streaming());
}

struct Anatomy {  // a volume entry's motion anatomy (VolumeEntry's two fields)
  std::optional<RespiratoryAnatomy> lungs;
  std::optional<CardiacAnatomy> heart;
};
const Anatomy kPhantom{Phantom::thorax().respiratory_anatomy(),
                       Phantom::thorax().cardiac_anatomy()};

TEST(SessionState, MotionNeedsItsAnatomyAndAMethodThatFollowsIt) {
  protocol::SessionSpec breathe;
  breathe.motion.respiration.on = true;
  // A CT that does not say where its diaphragm is: refused, naming what to give.
  EXPECT_EQ(refusal([&] { merged(SessionState{}, breathe); }).field(),
            "motion.respiration.dome_mm");
  protocol::SessionSpec given = breathe;
  given.motion.respiration.dome_mm = -80;
  given.motion.respiration.spine_mm = 60;
  EXPECT_TRUE(merged(SessionState{}, given).breathing.on);
  protocol::SessionSpec beat;
  beat.motion.cardiac.on = true;
  EXPECT_EQ(refusal([&] { merged(SessionState{}, beat); }).field(), "motion.cardiac.centre_mm");
  // The phantom knows both.
  SessionState phantom;
  with_anatomy(phantom, kPhantom);
  const SessionState both = merged(merged(phantom, breathe), beat);
  EXPECT_TRUE(both.breathing.on && both.heart.on);
  EXPECT_DOUBLE_EQ(*both.breathing.dome_mm, -80.0);
  EXPECT_TRUE(both.motion(1, 1).active());
  EXPECT_FALSE(both.motion(0, 0).active());  // end-expiration, end-diastole: the CT itself
  // siddon cannot follow it, either way round.
  protocol::SessionSpec siddon;
  siddon.method = "siddon";
  EXPECT_EQ(refusal([&] { merged(both, siddon); }).field(), "method");
  EXPECT_EQ(refusal([&] { merged(merged(phantom, siddon), breathe); }).field(), "method");
  // A beat the heart cannot take (the tissue around it would fold).
  protocol::SessionSpec big = beat;
  big.motion.cardiac.amplitude_mm = 15;
  big.motion.cardiac.radius_mm = 31;
  EXPECT_EQ(refusal([&] { merged(phantom, big); }).field(), "motion");
  // The motion control patches only what it names.
  protocol::MotionSetting hold;
  hold.respiration.hold = true;
  const Applied a = apply(both, control(7, hold), kDims, SessionLimits{});
  EXPECT_TRUE(a.state.breathing.hold);
  EXPECT_TRUE(a.state.heart.on);
  EXPECT_EQ(a.state.breathing.period_s, both.breathing.period_s);
}

TEST(SessionState, PhysiologyIntegratesItsPhasesAndCountsTheRWaves) {
  SessionState s;
  with_anatomy(s, kPhantom);
  s.breathing.on = s.heart.on = true;
  s.breathing.period_s = 4;
  s.heart.rate_bpm = 120;  // an R wave every 0.5 s
  Physiology p;
  std::vector<double> r_waves;
  double last_signal = 0;
  for (int k = 1; k <= 40; ++k) {  // 20 fps for 2 s
    const auto f = p.at(s, 0.05 * k);
    r_waves.insert(r_waves.end(), f.r_waves_s.begin(), f.r_waves_s.end());
    EXPECT_NEAR(*f.breathing_signal, breathing_signal(0.05 * k, 4, 2), 1e-12);
    EXPECT_DOUBLE_EQ(f.motion.inhale, *f.breathing_signal);
    last_signal = *f.breathing_signal;
  }
  ASSERT_EQ(r_waves.size(), 4u);
  for (std::size_t k = 0; k < 4; ++k) EXPECT_NEAR(r_waves[k], 0.5 * double(k + 1), 1e-9);
  // A breath-hold stops the trace where it is; the heart goes on.
  s.breathing.hold = true;
  for (int k = 41; k <= 60; ++k) {
    const auto f = p.at(s, 0.05 * k);
    EXPECT_DOUBLE_EQ(*f.breathing_signal, last_signal);
  }
  // Released at a new period: the phase goes on from where it stopped, no jump.
  s.breathing.hold = false;
  s.breathing.period_s = 2;
  const auto f = p.at(s, 3.05);
  EXPECT_NEAR(*f.breathing_phase, 0.5 + 0.05 / 2, 1e-9);
  // After a long pause (the pedal up for an hour) only the last second's R waves.
  s.heart.rate_bpm = 200;
  const auto late = p.at(s, 3600.0);
  EXPECT_LE(late.r_waves_s.size(), 4u);
  EXPECT_GE(late.r_waves_s.size(), 3u);
  for (double t : late.r_waves_s) EXPECT_GE(t, 3599.0 - 1e-9);
  // Both off: no motion and no signals.
  s.breathing.on = s.heart.on = false;
  const auto none = p.at(s, 3.1);
  EXPECT_FALSE(none.motion.active());
  EXPECT_FALSE(none.breathing_phase || none.cardiac_phase);
}

}  // namespace
}  // namespace fluoro::sim
