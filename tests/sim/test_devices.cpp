// The simulation's devices (sim/devices.h, state.h): the tubes each kind becomes, the bend
// rule, the scene remade exactly when the devices change, point updates checked against their
// device, the lumen's contrast, the tips' pixels, and the parse + apply cost of a 2,000-point
// update (printed for docs/BENCHMARKS.md). No daemon, no GL.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <optional>

#include "fluoro/protocol/messages.h"
#include "fluoro/sim/devices.h"
#include "fluoro/sim/state.h"
#include "support/devices.h"

namespace fluoro::sim {
namespace {

constexpr double kPi = 3.14159265358979323846;
using protocol::Device;
using protocol::DeviceKind;

using test::coil;
using test::line;
using test::wire;

// The catheter with two bands (1.5 mm and 20 mm from the tip).
Device catheter(std::vector<protocol::DevicePoint> p) {
  return test::catheter(std::move(p), {{1.5, 1.0, "pt_ir"}, {20, 2.0, "pt_ir"}});
}

protocol::SessionSpec with_devices(std::vector<Device> ds) {
  protocol::SessionSpec s;
  s.devices = std::move(ds);
  return s;
}

std::string refused_field(const std::function<void()>& f) {
  try {
    f();
  } catch (const InvalidSetting& e) {
    return e.field();
  } catch (const protocol::ProtocolError& e) {
    return e.field();
  }
  return "<accepted>";
}

TEST(Devices, TheProtocolsMaterialsAreTheRenderers) {
  std::vector<std::string> renderer;
  for (const DeviceMaterial& m : device_materials())
    if (m.name != kLumenIodine) renderer.push_back(m.name);
  std::vector<std::string> wire = protocol::device_material_names();
  std::sort(renderer.begin(), renderer.end());
  std::sort(wire.begin(), wire.end());
  EXPECT_EQ(wire, renderer);
}

TEST(Devices, EachKindBecomesItsTubes) {
  // A 100 mm wire with a 30 mm tip: a 70 mm nitinol core and a 30 mm Pt-W tip, end to end.
  auto scene = device_scene({wire(line(101))});
  ASSERT_TRUE(scene);
  ASSERT_EQ(scene->tubes.size(), 2u);
  EXPECT_EQ(scene->tubes[0].material, "nitinol");
  EXPECT_EQ(scene->tubes[1].material, "pt_w");
  EXPECT_NEAR(polyline_length(scene->tubes[0].points), 70, 1e-9);
  EXPECT_NEAR(polyline_length(scene->tubes[1].points), 30, 1e-9);
  EXPECT_EQ(scene->tubes[1].points.back(), glm::dvec3(100, 0, 0));
  EXPECT_EQ(scene->tubes[1].outer_mm, 0.89);
  EXPECT_EQ(scene->tubes[0].inner_mm, 0);
  // A tip longer than the wire: all tip. No tip: all core.
  scene = device_scene({wire(line(11), 50)});
  ASSERT_EQ(scene->tubes.size(), 1u);
  EXPECT_EQ(scene->tubes[0].material, "pt_w");
  scene = device_scene({wire(line(11), 0)});
  ASSERT_EQ(scene->tubes.size(), 1u);
  EXPECT_EQ(scene->tubes[0].material, "nitinol");
  // A catheter: its wall, and each band 0.05 mm thick on the outer surface, its distal edge
  // at_mm from the tip.
  scene = device_scene({catheter(line(101))});
  ASSERT_EQ(scene->tubes.size(), 3u);
  EXPECT_EQ(scene->tubes[0].outer_mm, 1.67);
  EXPECT_EQ(scene->tubes[0].inner_mm, 1.07);
  EXPECT_EQ(scene->tubes[0].material, "pebax_baso4_30");
  const DeviceTube& band = scene->tubes[1];
  EXPECT_EQ(band.material, "pt_ir");
  EXPECT_NEAR(band.outer_mm, 1.77, 1e-12);
  EXPECT_EQ(band.inner_mm, 1.67);
  EXPECT_NEAR(band.points.front().x, 100 - 1.5 - 1.0, 1e-9);
  EXPECT_NEAR(band.points.back().x, 100 - 1.5, 1e-9);
  EXPECT_NEAR(scene->tubes[2].points.front().x, 100 - 22, 1e-9);
  // A ray across the band right through the axis: two 0.05 mm crossings of the ring.
  EXPECT_NEAR(chord_mm(band, {98.2, -5, 0}, {98.2, 5, 0}), 2 * 0.05, 1e-9);
  // A coil: the helix of 24 points a turn around the centreline, of the wire's diameter.
  scene = device_scene({coil(line(11))});
  ASSERT_EQ(scene->tubes.size(), 1u);
  EXPECT_EQ(scene->tubes[0].outer_mm, 0.25);
  EXPECT_EQ(scene->tubes[0].points.size(), std::size_t(std::floor(10 / (0.35 / 24))) + 1);
  for (const glm::dvec3& q : scene->tubes[0].points)
    EXPECT_NEAR(std::hypot(q.y, q.z), 2.0, 1e-9);  // loop_mm / 2 from the axis
  // A stent: 6 wires of each hand, 8 mm across at a 6 mm pitch, phases 60 degrees apart; each
  // step of a wire a chord of its helix (24 a turn).
  Device st;
  st.id = "stent1";
  st.kind = DeviceKind::stent;
  st.points = line(11);
  st.diameter_mm = 8;
  st.wire_mm = 0.1;
  st.pitch_mm = 6;
  st.wires = 6;
  st.material = "cocr";
  scene = device_scene({st});
  ASSERT_EQ(scene->tubes.size(), 12u);
  int right = 0, left = 0;
  std::vector<double> phases;
  for (const DeviceTube& t : scene->tubes) {
    EXPECT_EQ(t.material, "cocr");
    EXPECT_EQ(t.outer_mm, 0.1);
    ASSERT_EQ(t.points.size(), 41u);  // 10 mm / (6 / 24) + 1
    const double a0 = std::atan2(t.points[0].z, t.points[0].y),
                 a1 = std::atan2(t.points[1].z, t.points[1].y);
    const double turn = std::remainder(a1 - a0, 2 * kPi);  // about the +x axis
    EXPECT_NEAR(std::abs(turn), 2 * kPi / 24, 1e-9);
    // Right-handed wires outside, left-handed inside, a wire's thickness apart: no overlaps.
    const double radius = turn > 0 ? 4.05 : 3.95;
    EXPECT_NEAR(polyline_length(t.points),
                40 * std::hypot(2 * radius * std::sin(kPi / 24), 6.0 / 24), 1e-9);
    for (const glm::dvec3& q : t.points) EXPECT_NEAR(std::hypot(q.y, q.z), radius, 1e-9);
    (turn > 0 ? right : left)++;
    phases.push_back(a0);
  }
  EXPECT_EQ(right, 6);
  EXPECT_EQ(left, 6);
  for (std::size_t w = 0; w < 12; w += 2) {  // both hands start together, each pair 60 deg on
    EXPECT_NEAR(phases[w + 1], phases[w], 1e-9);
    EXPECT_NEAR(std::remainder(phases[(w + 2) % 12] - phases[w], 2 * kPi), kPi / 3, 1e-9);
  }
  // device_points can make it longer than its helices may be: refused naming the device.
  st.pitch_mm = 0.1;
  try {
    device_scene({st});
    ADD_FAILURE() << "a 10 mm stent at a 0.1 mm pitch with 12 wires was accepted";
  } catch (const InvalidSetting& e) {
    EXPECT_EQ(e.field(), "devices[0].points") << e.what();
  }
  EXPECT_FALSE(device_scene({}));  // no devices: no scene, no device pass
}

// The bend rule (renderer/devices.h, bend_fault), where a device becomes tubes: refused naming
// the point where it breaks, in a session spec ("devices[k].points[j]") as in a point update
// ("points[j]"). The wire's radius 0.445 mm; the stent's 4.1 mm (its outer layer).
TEST(Devices, TheBendRuleNamesThePointWhereItBreaks) {
  auto refused_points = [](Device d, std::vector<protocol::DevicePoint> p) {
    d.points = std::move(p);
    return refused_field([&] { merged(SessionState{}, with_devices({wire(line(20)), d})); });
  };
  const Device w = wire(line(20));
  std::vector<protocol::DevicePoint> zero = line(20);
  zero[17] = zero[16];  // a zero-length segment, and one under 1 um
  EXPECT_EQ(refused_points(w, zero), "devices[1].points[17]");
  zero[17] = {zero[16][0] + 5e-4, 0, 0};
  EXPECT_EQ(refused_points(w, zero), "devices[1].points[17]");
  // A joint over 90 degrees; exactly 90 is allowed.
  EXPECT_EQ(refused_points(w, {{0, 0, 0}, {10, 0, 0}, {0, 1, 0}}), "devices[1].points[1]");
  EXPECT_EQ(refused_points(w, {{0, 0, 0}, {10, 0, 0}, {10, 10, 0}}), "<accepted>");
  // 60-degree joints 0.3 mm apart: a 0.89 mm wire needs 0.445 * 2 tan(30) = 0.51 mm.
  const std::vector<protocol::DevicePoint> sharp = {
      {0, 0, 0}, {5, 0, 0}, {5.15, 0.2598, 0}, {5.45, 0.2598, 0}};
  EXPECT_EQ(refused_points(w, sharp), "devices[1].points[2]");
  try {
    check_bends(sharp, w.bend_radius_mm(), "points");
    ADD_FAILURE() << "accepted";
  } catch (const InvalidSetting& e) {
    EXPECT_EQ(e.field(), "points[2]");
    EXPECT_STREQ(e.what(),
                 "the segment from points[1] is 0.3 mm, shorter than its bends need for a tube of "
                 "radius 0.445 mm (r (tan(a0/2) + tan(a1/2)) = 0.5138 mm)");
  }
  // A stent's centreline keeps the rule at the stent's own radius, not its wire's: 63 degrees
  // needs 4.1 tan(32) = 2.6 mm, over the 2 mm segment.
  Device st;
  st.id = "stent1";
  st.kind = DeviceKind::stent;
  st.diameter_mm = 8;
  st.wire_mm = 0.1;
  st.pitch_mm = 6;
  st.wires = 6;
  st.material = "nitinol";
  EXPECT_EQ(refused_points(st, {{0, 0, 0}, {2, 0, 0}, {3, 2, 0}}), "devices[1].points[1]");
  // The FLDP update's zero-length segment: parsed, then refused where it is applied.
  const SessionState s = merged(SessionState{}, with_devices({w}));
  std::vector<protocol::DevicePoint> moved = line(20);
  moved[9] = moved[8];
  const auto bin = protocol::encode_device_points(3, {"wire1", moved});
  const protocol::Control c = protocol::parse_device_points(bin.data(), bin.size());
  EXPECT_EQ(refused_field([&] { apply(s, c, {64, 64, 64}, {}); }), "points[9]");
  auto dp = [&](std::vector<protocol::DevicePoint> p) {
    return refused_field([&] {
      apply(s, protocol::Control{4, protocol::DevicePoints{"wire1", std::move(p)}}, {64, 64, 64},
            {});
    });
  };
  EXPECT_EQ(dp({{0, 0, 0}, {0, 0, 0}}), "points[1]");
  EXPECT_EQ(dp({{0, 0, 0}, {0, 0, 1}, {0, 0, 0.5}}), "points[1]");  // turns back
}

TEST(Devices, CutsAtABendKeepTheBendRule) {
  // A wire turning 60 degrees at x = 50; the tip/core cut asked for 0.01 mm past the joint,
  // where a flat cap would fold a 0.89 mm tube over: moved to r tan(30) (0.257 mm) past it.
  std::vector<protocol::DevicePoint> p = line(51);
  for (int k = 1; k <= 50; ++k) p.push_back({50 + 0.5 * k, 0.866025403784 * k, 0});
  const double length = 50 + 50;
  const double tip = length - 50 - 0.01;
  auto scene = device_scene({wire(p, tip)});  // the renderer's validate() passes
  ASSERT_EQ(scene->tubes.size(), 2u);
  const double core = polyline_length(scene->tubes[0].points);
  EXPECT_GE(core, 50 + 0.445 * std::tan(3.14159265358979 / 6));
  EXPECT_LE(core, 50 + 0.445 * std::tan(3.14159265358979 / 6) + 3e-3);
  EXPECT_NEAR(core + polyline_length(scene->tubes[1].points), length, 1e-9);
}

TEST(Devices, TheSceneIsRemadeExactlyWhenTheDevicesChange) {
  const glm::ivec3 dims{64, 64, 64};
  SessionLimits limits;
  SessionState s =
      merged(SessionState{}, with_devices({wire(line(101)), catheter(line(51, 1, 5))}));
  ASSERT_TRUE(s.device_scene && s.devices);
  const auto scene = s.device_scene;
  // Another control: the same scene object (the renderer's caches compare the pointer).
  protocol::Pose turned;
  turned.primary_deg = 10.0;
  protocol::Control pose{1, turned};
  Applied a = apply(s, pose, dims, limits);
  EXPECT_EQ(a.state.device_scene, scene);
  EXPECT_EQ(a.state.devices, s.devices);
  // A point update: a new scene, the device's points changed, the rest kept.
  protocol::Control move{2, protocol::DevicePoints{"wire1", line(101, 1.0, 0.25)}};
  a = apply(s, move, dims, limits);
  EXPECT_NE(a.state.device_scene, scene);
  EXPECT_EQ(a.state.last_seq, 2u);
  EXPECT_EQ((*a.state.devices)[0].points[0][0], 0.25);
  EXPECT_EQ((*a.state.devices)[0].tip->length_mm, 30.0);
  EXPECT_EQ((*a.state.devices)[1], (*s.devices)[1]);
  EXPECT_EQ((*s.devices)[0].points[0][0], 0.0);  // the old state's devices are untouched
  // Refused: an unknown id; a bend sharper than this device's radius (legal for a radius 0);
  // nothing applied then.
  EXPECT_EQ(
      refused_field([&] {
        apply(s, protocol::Control{3, protocol::DevicePoints{"wire9", line(5)}}, dims, limits);
      }),
      "id");
  const std::vector<protocol::DevicePoint> sharp = {
      {0, 0, 0}, {5, 0, 0}, {5.15, 0.2598, 0}, {5.45, 0.2598, 0}};
  EXPECT_EQ(refused_field([&] {
              apply(s, protocol::Control{3, protocol::DevicePoints{"wire1", sharp}}, dims, limits);
            }),
            "points[2]");
  EXPECT_NO_THROW(check_bends(sharp, 0, "points"));
  // The devices control replaces the set; [] removes it and the scene with it.
  a = apply(s, protocol::Control{4, protocol::Devices{{coil(line(11))}}}, dims, limits);
  ASSERT_EQ(a.state.devices->size(), 1u);
  EXPECT_EQ(a.state.device_scene->tubes.size(), 1u);
  a = apply(s, protocol::Control{5, protocol::Devices{}}, dims, limits);
  EXPECT_FALSE(a.state.devices);
  EXPECT_FALSE(a.state.device_scene);
  // A set over the renderer's limits is refused whole: 9 materials a frame (8 allowed).
  std::vector<Device> many;
  const char* mats[] = {"nitinol", "stainless_steel", "pt_w",           "pt_ir",   "platinum",
                        "cocr",    "pebax",           "pebax_baso4_20", "tantalum"};
  for (int k = 0; k < 9; ++k) {
    Device d = wire(line(3, 1.0, 10.0 * k), 0);
    d.id = "w" + std::to_string(k);
    d.material = mats[k];
    many.push_back(d);
  }
  EXPECT_EQ(refused_field([&] { merged(SessionState{}, with_devices(many)); }), "devices");
  many.pop_back();
  EXPECT_EQ(refused_field([&] { merged(SessionState{}, with_devices(many)); }), "<accepted>");
}

TEST(Devices, TheLumenFillsFromTheFirstPointAtTheInjectionsRate) {
  const Device c = catheter(line(101));
  // 4 ml/s through a 1.07 mm lumen (0.899 mm^2): 4,449 mm/s, full in 22.5 ms.
  const double area = lumen_area_mm2(c), mm_per_s = 4 * 1000 / area;
  EXPECT_NEAR(area, 3.14159265358979 * 0.535 * 0.535, 1e-12);
  const LumenFill f{"cath1", 1.0, 0, mm_per_s, 350};
  auto lumen = [&](double t_s) -> std::optional<DeviceTube> {
    auto scene = device_scene({c}, {f}, t_s);
    for (const DeviceTube& t : scene->tubes)
      if (t.material == kLumenIodine) return t;
    return std::nullopt;
  };
  EXPECT_FALSE(lumen(0.5));  // before the injection
  const auto half = lumen(1.0 + 50 / mm_per_s);
  ASSERT_TRUE(half);
  EXPECT_NEAR(polyline_length(half->points), 50, 1e-6);
  EXPECT_EQ(half->points.front(), glm::dvec3(0, 0, 0));
  EXPECT_EQ(half->outer_mm, 1.07);
  EXPECT_EQ(half->inner_mm, 0);
  EXPECT_DOUBLE_EQ(half->density_g_cm3, 0.35);
  const auto full = lumen(10);
  ASSERT_TRUE(full);
  EXPECT_NEAR(polyline_length(full->points), 100, 1e-9);  // full, and it stays
}

TEST(Devices, TipsAreTheLastPointsInTheFramesPixels) {
  CArmPose pose;
  pose.primary_deg = 30;
  pose.secondary_deg = 10;
  const Projection p = Projection::from(pose, Detector{300, 300, 512, 512}, glm::dvec3(0));
  Device w = wire(line(11, 3.0, -20));
  const auto tips = tip_pixels({w, catheter(line(5))}, p);
  ASSERT_EQ(tips.size(), 2u);
  EXPECT_EQ(tips[0].id, "wire1");
  const glm::dvec2 want = p.project({10, 0, 0});
  EXPECT_DOUBLE_EQ(tips[0].px[0], want.x);
  EXPECT_DOUBLE_EQ(tips[0].px[1], want.y);
  // The cover: the wire's pixels (and a margin), nothing far from it.
  const auto scene = device_scene({w});
  const auto cover = device_cover(*scene, p, 1.5);
  const glm::dvec2 mid = p.project({-5, 0, 0});
  EXPECT_EQ(cover[std::size_t(std::lround(mid.y)) * 512 + std::size_t(std::lround(mid.x))], 1);
  EXPECT_EQ(cover[std::size_t(std::lround(mid.y) + 20) * 512 + std::size_t(std::lround(mid.x))], 0);
  const auto covered = std::count(cover.begin(), cover.end(), 1);
  // 30 mm of a 0.89 mm wire at ~1.4x magnification on 0.586 mm pixels: ~72 px long, ~5 wide.
  EXPECT_GT(covered, 150);
  EXPECT_LT(covered, 1200);
}

// The server's whole cost of a 2,000-point update at 250 Hz: parse (JSON or FLDP) and apply
// (points checked against the device, the scene made, the renderer's validate).
TEST(Devices, ParseAndApplyCostOfA2000PointUpdate) {
  std::vector<protocol::DevicePoint> arc;
  double x = 0, y = 0, a = 0;
  for (int k = 0; k < 2000; ++k) {
    arc.push_back({x, y, 100});
    x += 0.5 * std::cos(a);
    y += 0.5 * std::sin(a);
    a += 0.0035;
  }
  const SessionState s = merged(SessionState{}, with_devices({wire(arc), catheter(line(200))}));
  const protocol::DevicePoints update{"wire1", arc};
  const std::string text = protocol::to_json(protocol::Control{9, update});
  const std::vector<std::uint8_t> bin = protocol::encode_device_points(9, update);
  const glm::ivec3 dims{64, 64, 64};
  SessionLimits limits;
  auto time_us = [](auto f) {
    using clk = std::chrono::steady_clock;
    double best = 1e30;
    for (int round = 0; round < 5; ++round) {
      const auto t0 = clk::now();
      for (int k = 0; k < 20; ++k) f();
      best =
          std::min(best, std::chrono::duration<double, std::micro>(clk::now() - t0).count() / 20);
    }
    return best;
  };
  std::size_t tubes = 0;
  const double apply_us = time_us([&] {
    tubes += apply(s, protocol::Control{9, update}, dims, limits).state.device_scene->tubes.size();
  });
  const double json_us = time_us([&] {
    tubes += apply(s, protocol::parse_control(text), dims, limits).state.device_scene->tubes.size();
  });
  const double bin_us = time_us([&] {
    tubes += apply(s, protocol::parse_device_points(bin.data(), bin.size()), dims, limits)
                 .state.device_scene->tubes.size();
  });
  EXPECT_EQ(tubes, 3u * 5 * 20 * 5);  // core, tip, wall, two bands
  std::printf(
      "2,000-point device update (with a 200-point catheter in the set): apply %.0f us; JSON "
      "parse + apply %.0f us = %.1f %% of a core at 250 Hz; FLDP parse + apply %.0f us = %.1f "
      "%%\n",
      apply_us, json_us, json_us * 250 / 1e4, bin_us, bin_us * 250 / 1e4);
  EXPECT_LT(bin_us, json_us);
}

}  // namespace
}  // namespace fluoro::sim
