// DSA and the roadmap (server/src/session/subtractor.h) on frames built in code: what the mask
// takes off, when it is captured again, what a cheaper frame shows. No daemon, no GL.
#include <gtest/gtest.h>

#include "fluoro/renderer/detector.h"
#include "fluoro/sim/payload.h"
#include "session/subtractor.h"

namespace fluoro::server {
namespace {

using protocol::Subtraction;

// The subtractor's frame as the session hands it one, its window going into o as the session's
// encode options take it.
Image apply(Subtractor& sub, Image p, Subtraction mode, const Projection& proj, bool full_quality,
            bool noisy, double n0, sim::EncodeOptions& o, const Collimation& c = {},
            const std::vector<std::uint8_t>& cover = {}, bool* captured = nullptr,
            std::uint64_t take = 0, std::uint64_t applied = 0) {
  Subtractor::Input in;
  in.mode = mode;
  in.projection = proj;
  in.full_quality = full_quality;
  in.noisy = noisy;
  in.n0 = n0;
  in.collimation = c;
  in.cover = &cover;
  in.take = take;
  in.applied = applied;
  Subtractor::Shown out = sub.apply(std::move(p), in);
  if (out.window) {
    o.window_lo = (*out.window)[0];
    o.window_hi = (*out.window)[1];
  }
  if (captured && out.captured) *captured = true;
  return std::move(out.image);
}

Projection at(double primary_deg) {
  CArmPose pose;
  pose.primary_deg = primary_deg;
  return Projection::from(pose, Detector{100, 100, 4, 4}, glm::dvec3(0));
}

Image frame(double value) {
  Image p(4, 4);
  for (auto& v : p.px) v = value;
  return p;
}

TEST(Subtractor, OffPassesTheFrameThrough) {
  Subtractor sub;
  sim::EncodeOptions o;
  const Image out = apply(sub, frame(2), Subtraction::off, at(0), true, false, 1e4, o);
  EXPECT_EQ(out.px, frame(2).px);
  EXPECT_EQ(o.window_lo, 0);  // automatic window
}

TEST(Subtractor, DsaTakesTheMaskOffWithAWindowThatFollowsTheSignal) {
  Subtractor sub;
  sim::EncodeOptions o;
  Image first = apply(sub, frame(2), Subtraction::dsa, at(0), true, false, 1e4, o);
  for (double v : first.px) EXPECT_DOUBLE_EQ(v, 0);  // the first frame is the mask
  EXPECT_NEAR(o.window_lo, kDsaWindow[0], 1e-12);
  EXPECT_DOUBLE_EQ(o.window_hi, kDsaWindow[1]);
  Image filled = frame(2);
  filled.px[5] = 2.75;  // iodine in one pixel
  Image out = apply(sub, filled, Subtraction::dsa, at(0), true, false, 1e4, o);
  EXPECT_NEAR(out.px[5], 0.75, 1e-6);
  EXPECT_NEAR(out.px[0], 0, 1e-6);
  // Iodine over the field: the window widens to 1.1 x its largest 5 x 5 mean, and
  // keeps that as the bolus washes out, until the next mask.
  for (double& v : filled.px) v = 4.0;
  apply(sub, filled, Subtraction::dsa, at(0), true, false, 1e4, o);
  EXPECT_NEAR(o.window_hi, 1.1 * 2.0, 1e-12);
  EXPECT_NEAR(o.window_lo, -1.1 * 2.0 / 15, 1e-12);
  apply(sub, frame(2), Subtraction::dsa, at(0), true, false, 1e4, o);
  EXPECT_NEAR(o.window_hi, 1.1 * 2.0, 1e-12);
  sub.request_mask();
  apply(sub, frame(2), Subtraction::dsa, at(0), true, false, 1e4, o);
  EXPECT_DOUBLE_EQ(o.window_hi, kDsaWindow[1]);
}

TEST(Subtractor, ANewPoseOrARequestCapturesANewMask) {
  Subtractor sub;
  sim::EncodeOptions o;
  apply(sub, frame(2), Subtraction::dsa, at(0), true, false, 1e4, o);
  // The C-arm moved: the new pose's first frame is its mask.
  Image out = apply(sub, frame(3), Subtraction::dsa, at(20), true, false, 1e4, o);
  EXPECT_NEAR(out.px[0], 0, 1e-6);
  out = apply(sub, frame(3.5), Subtraction::dsa, at(20), true, false, 1e4, o);
  EXPECT_NEAR(out.px[0], 0.5, 1e-6);
  sub.request_mask();
  out = apply(sub, frame(3.5), Subtraction::dsa, at(20), true, false, 1e4, o);
  EXPECT_NEAR(out.px[0], 0, 1e-6);
}

// A DSA run's own mask: a late frame of the run before (an older take) does not take it.
TEST(Subtractor, ARunsMaskRequestWaitsForAFrameOfThatRun) {
  Subtractor sub;
  sim::EncodeOptions o;
  bool captured = false;
  apply(sub, frame(2), Subtraction::dsa, at(0), true, false, 1e4, o, {}, {}, &captured, 1);
  EXPECT_TRUE(captured);
  sub.request_mask(2);
  captured = false;
  Image out =
      apply(sub, frame(3), Subtraction::dsa, at(0), true, false, 1e4, o, {}, {}, &captured, 1);
  EXPECT_FALSE(captured);
  EXPECT_NEAR(out.px[0], 1, 1e-6);  // still the old mask
  out = apply(sub, frame(3), Subtraction::dsa, at(0), true, false, 1e4, o, {}, {}, &captured, 2);
  EXPECT_TRUE(captured);
  EXPECT_NEAR(out.px[0], 0, 1e-6);
}

// A Mask control: a frame rendered from the state before it (already rendering when the
// control arrived, finished after) does not take the mask, even at a new pose, and leaves the
// request for the first frame that applied the control. (Seen in the daemon under load: a
// breathing frame became the breath-hold mask.)
TEST(Subtractor, AMaskRequestWaitsForAFrameThatAppliedIt) {
  Subtractor sub;
  sim::EncodeOptions o;
  bool captured = false;
  apply(sub, frame(2), Subtraction::dsa, at(0), true, false, 1e4, o, {}, {}, &captured, 0, 3);
  EXPECT_TRUE(captured);
  sub.request_mask(0, 7);
  captured = false;
  Image out =
      apply(sub, frame(3), Subtraction::dsa, at(0), true, false, 1e4, o, {}, {}, &captured, 0, 6);
  EXPECT_FALSE(captured);
  EXPECT_NEAR(out.px[0], 1, 1e-6);  // still the old mask
  // An older frame at a new pose is that pose's mask, but the request stays.
  out =
      apply(sub, frame(4), Subtraction::dsa, at(20), true, false, 1e4, o, {}, {}, &captured, 0, 6);
  EXPECT_TRUE(captured);
  EXPECT_NEAR(out.px[0], 0, 1e-6);
  captured = false;
  out =
      apply(sub, frame(5), Subtraction::dsa, at(20), true, false, 1e4, o, {}, {}, &captured, 0, 7);
  EXPECT_TRUE(captured);
  EXPECT_NEAR(out.px[0], 0, 1e-6);
  captured = false;
  out =
      apply(sub, frame(6), Subtraction::dsa, at(20), true, false, 1e4, o, {}, {}, &captured, 0, 8);
  EXPECT_FALSE(captured);
  EXPECT_NEAR(out.px[0], 1, 1e-6);
}

TEST(Subtractor, ACheaperFrameNeverBecomesTheMask) {
  Subtractor sub;
  sim::EncodeOptions o;
  // No mask yet and a cheaper (moving) frame: DSA shows a blank field, the roadmap the live
  // image, and the request waits for a full-quality frame.
  Image out = apply(sub, frame(2), Subtraction::dsa, at(0), false, false, 1e4, o);
  for (double v : out.px) EXPECT_DOUBLE_EQ(v, 0);
  sim::EncodeOptions live;
  out = apply(sub, frame(2), Subtraction::roadmap, at(0), false, false, 1e4, live);
  EXPECT_EQ(out.px, frame(2).px);
  EXPECT_EQ(live.window_lo, 0);
  apply(sub, frame(1), Subtraction::dsa, at(0), true, false, 1e4, o);  // the mask
  out = apply(sub, frame(1.25), Subtraction::dsa, at(0), true, false, 1e4, o);
  EXPECT_NEAR(out.px[0], 0.25, 1e-6);

  // A requested mask is not taken from a cheaper frame either: the old one stays meanwhile.
  sub.request_mask();
  out = apply(sub, frame(1.5), Subtraction::dsa, at(0), false, false, 1e4, o);
  for (double v : out.px) EXPECT_DOUBLE_EQ(v, 0);
  out = apply(sub, frame(1.5), Subtraction::dsa, at(0), true, false, 1e4, o);  // captured now
  EXPECT_NEAR(out.px[0], 0, 1e-6);
}

TEST(Subtractor, TheRoadmapKeepsEachPixelsMostOpacifiedAboveTheNoiseFloor) {
  Subtractor sub;
  sim::EncodeOptions o;
  apply(sub, frame(2), Subtraction::roadmap, at(0), true, false, 1e4, o);  // the mask
  Image filling = frame(2);
  filling.px[3] = 2.5;    // a vessel fills
  filling.px[7] = 2.005;  // below the 0.01 floor without noise
  Image out = apply(sub, filling, Subtraction::roadmap, at(0), true, false, 1e4, o);
  EXPECT_NEAR(out.px[3], 2.0, 1e-6);    // live minus the roadmap: the vessel white
  EXPECT_NEAR(out.px[7], 2.005, 1e-6);  // noise is not kept
  Image washing = frame(2);
  washing.px[3] = 2.2;  // the contrast washes out; the roadmap keeps the 0.5
  out = apply(sub, washing, Subtraction::roadmap, at(0), true, false, 1e4, o);
  EXPECT_NEAR(out.px[3], 1.7, 1e-6);
  EXPECT_NEAR(out.px[0], 2.0, 1e-6);
}

TEST(Subtractor, TheNoiseFloorFollowsThePhotonCount) {
  EXPECT_DOUBLE_EQ(Subtractor::roadmap_floor(false, 1e4), 0.01);
  // 4 sigma of a difference at 5 % of the photons: 4 / sqrt(500).
  EXPECT_NEAR(Subtractor::roadmap_floor(true, 1e4), 4.0 / std::sqrt(500.0), 1e-12);
  EXPECT_DOUBLE_EQ(Subtractor::roadmap_floor(true, 1), 4.0);  // at least one photon
}

// DSA and roadmap with a device, on 8 x 1 frames: pixel 1 a vessel that fills, pixels 3..6 the
// places a wire lies. Line integrals: anatomy 2, the vessel's iodine +0.5, the wire +0.3.
TEST(Subtractor, DsaShowsAMovedDeviceAndTheRoadmapKeepsTheLiveDeviceOnTop) {
  const Projection proj = Projection::from(CArmPose{}, Detector{100, 100, 8, 1}, glm::dvec3(0));
  auto frame = [](double iodine, int wire_at) {
    Image p(8, 1);
    for (auto& v : p.px) v = 2;
    p.px[1] += iodine;
    if (wire_at >= 0) p.px[wire_at] += 0.3;
    return p;
  };
  auto cover_at = [](int k) {
    std::vector<std::uint8_t> c(8, 0);
    c[k] = 1;
    return c;
  };
  sim::EncodeOptions o;
  {
    Subtractor dsa;
    apply(dsa, frame(0, 3), protocol::Subtraction::dsa, proj, true, false, 1e4, o);  // the mask
    Image still = apply(dsa, frame(0, 3), protocol::Subtraction::dsa, proj, true, false, 1e4, o);
    for (double v : still.px) EXPECT_NEAR(v, 0, 1e-6);  // an unmoved wire cancels
    Image moved = apply(dsa, frame(0.5, 4), protocol::Subtraction::dsa, proj, true, false, 1e4, o);
    EXPECT_NEAR(moved.px[4], 0.3, 1e-6);   // where it went: it appears
    EXPECT_NEAR(moved.px[3], -0.3, 1e-6);  // where it was: the mask's wire, taken off
    EXPECT_NEAR(moved.px[1], 0.5, 1e-6);   // and the contrast
  }
  Subtractor road;
  apply(road, frame(0, 3), protocol::Subtraction::roadmap, proj, true, false, 1e4, o, {},
        cover_at(3));
  // The vessel fills while the wire advances 3 -> 4 -> 5 -> 6.
  for (int at = 4; at <= 6; ++at) {
    const Image out = apply(road, frame(0.5, at), protocol::Subtraction::roadmap, proj, true, false,
                            1e4, o, {}, cover_at(at));
    EXPECT_NEAR(out.px[1], 2.0, 1e-6) << at;       // the vessel map: live 2.5 less 0.5
    EXPECT_NEAR(out.px[at], 2.3, 1e-6) << at;      // the live wire on top, not taken off
    EXPECT_NEAR(out.px[at - 1], 2.0, 1e-6) << at;  // no trail behind it
  }
  // Without the cover, the old rule gathers the wire: it vanishes from the roadmap and its
  // path stays white (the failure the cover exists for).
  Subtractor old;
  apply(old, frame(0, 3), protocol::Subtraction::roadmap, proj, true, false, 1e4, o);
  apply(old, frame(0.5, 4), protocol::Subtraction::roadmap, proj, true, false, 1e4, o);
  const Image bad =
      apply(old, frame(0.5, 5), protocol::Subtraction::roadmap, proj, true, false, 1e4, o);
  EXPECT_NEAR(bad.px[4], 1.7, 1e-6);  // a white trail where the wire was
  EXPECT_NEAR(bad.px[5], 2.0, 1e-6);  // the live wire taken off
}

}  // namespace
}  // namespace fluoro::server
