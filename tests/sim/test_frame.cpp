// The frame function (sim/frame.h) on the phantom: its steps in order are render_frame's, the
// detector chain leaves a frame without effects untouched to the bit, and the noise of frame n
// is the same wherever it is drawn when the spec has a seed. The three callers (a session,
// POST /v1/render, fluoro render) agreeing end to end: tests/server/test_one_frame.cpp.
#include <cmath>

#include <gtest/gtest.h>

#include "fluoro/renderer/compare.h"
#include "fluoro/sim/exposure.h"
#include "fluoro/sim/frame.h"
#include "support/renderer.h"

namespace fluoro::sim {
namespace {

SessionState small(int px) {
  SessionState s;
  s.detector = Detector{300, 300, px, px};
  s.pose.primary_deg = 20;
  return s;
}

double rel_rms(const Image& a, const Image& b) {
  double d = 0, n = 0;
  for (std::size_t k = 0; k < a.px.size(); ++k) {
    d += (double(a.px[k]) - b.px[k]) * (double(a.px[k]) - b.px[k]);
    n += double(b.px[k]) * b.px[k];
  }
  return std::sqrt(d / n);
}

TEST(Frame, TheStepsInOrderAreTheFrameAndNoEffectsLeaveItAsRendered) {
  test::PhantomScene scene({64, 64, 60});
  Renderer& r = test::renderer();
  const glm::dvec3 centre = scene.v->grid.box_centre_lps();
  SessionState s = small(48);
  Frame f = render_frame(r, scene.id, s, centre, {});
  const Image rendered = f.render.line_integral;
  // By hand: plan, render, expose, develop.
  FramePlan plan = plan_frame(s, centre, Physiology{}.at(s, 0), s.device_scene, {}, 0);
  EXPECT_TRUE(plan.projection == f.plan.projection);
  const RenderResult again = r.render(scene.id, plan.projection, plan.settings);
  ASSERT_EQ(again.line_integral.px, rendered.px);
  const Developed plain = develop(std::move(f), s, 1);
  EXPECT_EQ(plain.image.px, rendered.px) << "no effects: the renderer's image, untouched";
  EXPECT_EQ(plain.window_lo, 0.0);
  // With blur, scatter and shutters the image changes, deterministically, and the shutters
  // give the display window of the open field.
  s.effects.blur_px = 1.5;
  s.effects.scatter = true;
  s.effects.collimation = Collimation{0.1, 0.05, 0.12, 0};
  const Exposed e = expose(s, pulse_dose(s), rendered);
  EXPECT_GT(e.scatter.spr, 0.1);
  EXPECT_GT(e.scatter.water_mm, 50.0);
  EXPECT_EQ(e.transmission, 1.0) << "the ABC is off: nothing measures the transmission";
  const Developed a = develop(rendered, s, e, 1), b = develop(rendered, s, e, 7);
  EXPECT_EQ(a.image.px, b.image.px) << "no noise: the frame number changes nothing";
  EXPECT_GT(rel_rms(a.image, rendered), 0.05);
  EXPECT_LT(a.window_lo, a.window_hi);
}

TEST(Frame, ASeedMakesFrameNsNoiseTheSameWhereverItIsDrawn) {
  const Image p(32, 32, 2.0);
  SessionState s = small(32);
  s.effects.noise = true;
  const Exposed e = expose(s, pulse_dose(s), p);
  // Unseeded: frame n's noise depends on n alone (as before there was a seed).
  EXPECT_EQ(develop(p, s, e, 3).image.px, develop(p, s, e, 3).image.px);
  EXPECT_NE(develop(p, s, e, 3).image.px, develop(p, s, e, 4).image.px);
  // Seeded: the same (seed, n) draws the same noise; another seed or another n does not.
  s.effects.noise_seed = 42;
  const Developed a = develop(p, s, e, 3);
  EXPECT_EQ(a.image.px, develop(p, s, e, 3).image.px);
  EXPECT_NE(a.image.px, develop(p, s, e, 4).image.px);
  SessionState other = s;
  other.effects.noise_seed = 43;
  EXPECT_NE(a.image.px, develop(p, other, e, 3).image.px);
  SessionState unseeded = s;
  unseeded.effects.noise_seed.reset();
  EXPECT_NE(a.image.px, develop(p, unseeded, e, 3).image.px);
  // Noise it is: the mean holds, each pixel scatters by about 1 / sqrt(N) in the log domain.
  double mean = 0;
  for (float v : a.image.px) mean += v;
  mean /= double(a.image.px.size());
  EXPECT_NEAR(mean, 2.0, 0.05);
}

// A one-shot frame at a breathing phase: the motion of frame N at (N - 1) / fps, the same as
// the physiology integrated from 0 to that time.
TEST(Frame, AFramesMotionIsItsPhaseAtItsTime) {
  SessionState s = small(16);
  const Phantom ph = Phantom::thorax();
  s.breathing.on = true;
  s.breathing.dome_mm = ph.respiratory_anatomy().dome_mm;
  s.breathing.spine_mm = ph.respiratory_anatomy().spine_mm;
  const auto at0 = Physiology{}.at(s, 0);
  ASSERT_TRUE(at0.breathing_phase);
  EXPECT_EQ(*at0.breathing_phase, 0.0);
  const auto at1 = Physiology{}.at(s, 1.0);
  EXPECT_NEAR(*at1.breathing_phase, 1.0 / s.breathing.period_s, 1e-12);
  const FramePlan p = plan_frame(s, glm::dvec3(0), at1, nullptr, {}, 1.0);
  EXPECT_TRUE(p.settings.motion.active());
  EXPECT_NEAR(p.settings.motion.inhale, *at1.breathing_signal, 1e-12);
}

// Recursive temporal filtering (effects.temporal_filter): a flat field's noise falls to
// sqrt((1 - w) / (1 + w)) of its sigma once settled, its mean stays, and a step reaches
// 1 - w^k of its height after k frames.
double mean_of(const Image& img) {
  double s = 0;
  for (double v : img.px) s += v;
  return s / double(img.px.size());
}
double sigma_of(const Image& img) {
  const double m = mean_of(img);
  double ss = 0;
  for (double v : img.px) ss += (v - m) * (v - m);
  return std::sqrt(ss / double(img.px.size() - 1));
}

TEST(TemporalFilter, NoiseFallsAsTheWeightSaysAndTheMeanStays) {
  SessionState s = small(96);
  s.effects.noise = true;
  s.effects.noise_seed = 7;
  Exposed e;
  e.pulse.photons_per_pixel = 2000;  // 271 photons behind p = 2: sigma of p about 0.061
  const Image flat(96, 96, 2.0);
  const Image raw = develop(flat, s, e, 40).image;
  const double sigma0 = sigma_of(raw);
  EXPECT_NEAR(sigma0, 1 / std::sqrt(2000 * std::exp(-2.0)), 0.004);
  for (double w : {0.5, 0.75, 0.9}) {
    SCOPED_TRACE(w);
    s.effects.temporal_filter = w;
    TemporalFilter history;
    Image last;
    for (std::uint64_t n = 1; n <= 80; ++n) last = develop(flat, s, e, n, &history).image;
    // After 80 frames the transient's share (w^160) is gone even at w = 0.9.
    EXPECT_NEAR(sigma_of(last) / sigma0, std::sqrt((1 - w) / (1 + w)), 0.04);
    EXPECT_NEAR(mean_of(last), mean_of(raw), 0.002);
  }
}

TEST(TemporalFilter, AStepSettlesAsOneMinusWToTheKAndOrderAndSizeAreKept) {
  SessionState s = small(16);
  s.effects.temporal_filter = 0.6;
  const Exposed e;
  TemporalFilter history;
  for (std::uint64_t n = 1; n <= 3; ++n)
    EXPECT_DOUBLE_EQ(develop(Image(16, 16, 1.0), s, e, n, &history).image.px[5], 1.0);
  for (int k = 1; k <= 6; ++k) {  // p steps from 1 to 2 at frame 4: 2 - 0.6^k after k frames
    const Image y = develop(Image(16, 16, 2.0), s, e, std::uint64_t(3 + k), &history).image;
    EXPECT_NEAR(y.px[77], 2 - std::pow(0.6, k), 1e-12) << k;
  }
  const double settled = 2 - std::pow(0.6, 6);  // frame 9's
  // A late frame (number 8, after 9) is filtered against the newest and not kept.
  EXPECT_NEAR(develop(Image(16, 16, 0.0), s, e, 8, &history).image.px[0], 0.6 * settled, 1e-12);
  EXPECT_NEAR(develop(Image(16, 16, 2.0), s, e, 10, &history).image.px[0], 0.6 * settled + 0.4 * 2,
              1e-12);
  // Another size starts afresh; no history (a one-shot render) and weight 0 show the frame.
  EXPECT_DOUBLE_EQ(develop(Image(8, 8, 3.0), s, e, 11, &history).image.px[0], 3.0);
  EXPECT_DOUBLE_EQ(develop(Image(16, 16, 5.0), s, e, 12).image.px[0], 5.0);
  s.effects.temporal_filter = 0;
  EXPECT_DOUBLE_EQ(develop(Image(8, 8, 4.0), s, e, 13, &history).image.px[0], 4.0);
  // Turned on again, it starts from the frame it is given, not from frame 11's 3.0.
  s.effects.temporal_filter = 0.6;
  EXPECT_DOUBLE_EQ(develop(Image(8, 8, 6.0), s, e, 14, &history).image.px[0], 6.0);
  EXPECT_NEAR(develop(Image(8, 8, 1.0), s, e, 15, &history).image.px[0], 0.6 * 6 + 0.4 * 1, 1e-12);
}

}  // namespace
}  // namespace fluoro::sim
