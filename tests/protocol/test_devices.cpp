// Devices on the wire: the devices and device_points controls, the devices field of a session
// spec and the binary FLDP point update. Every limit of docs/PROTOCOL.md ("Devices") is refused
// naming the field path; the JSON and the binary forms carry the same points; and the parse
// cost of a 2,000-point update is measured both ways (docs/BENCHMARKS.md, "Devices").
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <limits>

#include <nlohmann/json.hpp>

#include "fluoro/protocol/messages.h"

namespace fluoro::protocol {
namespace {

using nlohmann::json;

// A gentle arc in the axial plane: n points, 0.5 mm apart, turning 0.2 degrees a joint.
json arc(int n, double step_mm = 0.5) {
  json p = json::array();
  double x = 0, y = 0, a = 0;
  for (int k = 0; k < n; ++k) {
    p.push_back({x, y, 100.0});
    x += step_mm * std::cos(a);
    y += step_mm * std::sin(a);
    a += 0.2 * 3.14159265358979 / 180;
  }
  return p;
}

json wire(int n = 20) {
  return {{"id", "wire1"},         {"kind", "guidewire"},
          {"points", arc(n)},      {"diameter_mm", 0.89},
          {"material", "nitinol"}, {"tip", {{"length_mm", 30}, {"material", "pt_w"}}}};
}
json catheter(int n = 20) {
  return {{"id", "cath1"},
          {"kind", "catheter"},
          {"points", arc(n)},
          {"outer_mm", 1.67},
          {"inner_mm", 1.07},
          {"material", "pebax_baso4_30"},
          {"markers", {{{"at_mm", 1.5}, {"length_mm", 1.0}, {"material", "pt_ir"}}}}};
}
json coil(int n = 20) {
  return {{"id", "coil1"},  {"kind", "coil"},   {"points", arc(n)},      {"wire_mm", 0.25},
          {"loop_mm", 4.0}, {"pitch_mm", 0.35}, {"material", "platinum"}};
}

std::string devices_message(const json& devices, std::uint64_t seq = 7) {
  return json{{"type", "devices"}, {"seq", seq}, {"devices", devices}}.dump();
}

// The field a rejected message names, or "<accepted>".
std::string refused(const std::string& text) {
  try {
    parse_control(text);
  } catch (const ProtocolError& e) {
    EXPECT_FALSE(e.reason().empty());
    return e.field();
  }
  return "<accepted>";
}
std::string refused_devices(const json& devices) { return refused(devices_message(devices)); }
// One device changed by f, in a set of wire, catheter, coil (devices[0..2]).
template <class F>
std::string refused_change(int which, F f) {
  json set = {wire(), catheter(), coil()};
  f(set[which]);
  return refused_devices(set);
}

std::string refused_spec(const std::string& text) {
  try {
    parse_session_spec(text);
  } catch (const ProtocolError& e) {
    return e.field();
  }
  return "<accepted>";
}

std::string refused_binary(const std::vector<std::uint8_t>& b) {
  try {
    parse_device_points(b.data(), b.size());
  } catch (const ProtocolError& e) {
    EXPECT_FALSE(e.reason().empty());
    return e.field();
  }
  return "<accepted>";
}

DevicePoints some_points(int n) {
  DevicePoints p{"wire1", {}};
  for (const auto& q : arc(n)) p.points.push_back({q[0], q[1], q[2]});
  return p;
}

TEST(Devices, TheDevicesControlRoundTripsAndFillsDefaults) {
  const Control c = parse_control(devices_message({wire(), catheter(), coil()}));
  EXPECT_EQ(c.seq, 7u);
  const auto& ds = std::get<Devices>(c.body).devices;
  ASSERT_EQ(ds.size(), 3u);
  EXPECT_EQ(ds[0].kind, DeviceKind::guidewire);
  EXPECT_EQ(ds[0].points.size(), 20u);
  EXPECT_EQ(ds[0].points[1][0], 0.5);
  EXPECT_EQ(ds[0].diameter_mm, 0.89);
  EXPECT_EQ(ds[0].tip->length_mm, 30.0);
  EXPECT_EQ(ds[1].inner_mm, 1.07);
  ASSERT_EQ(ds[1].markers.size(), 1u);
  EXPECT_EQ(ds[1].markers[0].at_mm, 1.5);
  EXPECT_EQ(ds[2].pitch_mm, 0.35);
  EXPECT_EQ(to_json(parse_control(to_json(c))), to_json(c));
  EXPECT_EQ(std::get<Devices>(parse_control(to_json(c)).body).devices, ds);
  // Materials left out take the kind's default, and say so when written back.
  json bare = {{"id", "w"},
               {"kind", "guidewire"},
               {"points", arc(3)},
               {"diameter_mm", 0.36},
               {"tip", {{"length_mm", 10}}}};
  json cath = {{"id", "c"},        {"kind", "catheter"},
               {"points", arc(3)}, {"outer_mm", 1.33},
               {"inner_mm", 0.9},  {"markers", {{{"at_mm", 0}, {"length_mm", 1}}}}};
  json cl = {{"id", "k"},      {"kind", "coil"}, {"points", arc(3)},
             {"wire_mm", 0.2}, {"loop_mm", 3},   {"pitch_mm", 0.3}};
  const auto d = std::get<Devices>(parse_control(devices_message({bare, cath, cl})).body).devices;
  EXPECT_EQ(d[0].material, "nitinol");
  EXPECT_EQ(d[0].tip->material, "pt_w");
  EXPECT_EQ(d[1].material, "pebax_baso4_30");
  EXPECT_EQ(d[1].markers[0].material, "pt_ir");
  EXPECT_EQ(d[2].material, "platinum");
  // [] removes every device; it is a set, not an absence.
  EXPECT_TRUE(
      std::get<Devices>(parse_control(devices_message(json::array())).body).devices.empty());
}

// A stent: a braid of `wires` helices of each hand around its centreline.
TEST(Devices, AStentIsABraidWithItsOwnLimits) {
  json st = {{"id", "stent1"}, {"kind", "stent"}, {"points", arc(41)}, {"diameter_mm", 8.0},
             {"wire_mm", 0.1}, {"pitch_mm", 6.0}, {"wires", 6}};
  const Control c = parse_control(devices_message(json::array({st})));
  const Device& d = std::get<Devices>(c.body).devices.at(0);
  EXPECT_EQ(d.kind, DeviceKind::stent);
  EXPECT_EQ(d.material, "nitinol");  // the kind's default
  EXPECT_EQ(d.wires, 6);
  EXPECT_NEAR(d.bend_radius_mm(), 4.1, 1e-12);  // the outer layer's surface
  // 20 mm at a 6 mm pitch: ceil(20 / 6 * 24) + 1 = 81 points a wire, 12 wires.
  EXPECT_NEAR(d.helix_points(), 12 * 81, 1e-9);
  EXPECT_EQ(std::get<Devices>(parse_control(to_json(c)).body).devices.at(0), d);
  auto with = [&](const char* key, json v) {
    json x = st;
    x[key] = std::move(v);
    return refused_devices(json::array({x}));
  };
  EXPECT_EQ(with("wires", 0), "devices[0].wires");
  EXPECT_EQ(with("wires", 25), "devices[0].wires");
  EXPECT_EQ(with("wires", 2.5), "devices[0].wires");
  EXPECT_EQ(with("pitch_mm", 0.05), "devices[0].pitch_mm");  // under wire_mm: turns overlap
  EXPECT_EQ(with("diameter_mm", 1.0), "devices[0].diameter_mm");
  EXPECT_EQ(with("wire_mm", 0.5), "devices[0].wire_mm");
  EXPECT_EQ(with("material", "lead"), "devices[0].material");
  EXPECT_EQ(with("loop_mm", 4), "devices[0].loop_mm");  // a coil's field
  // 24 wires a hand at a 1 mm pitch: neighbours 0.04 mm apart, under the wire's 0.1 mm.
  json dense = st;
  dense["wires"] = 24;
  dense["pitch_mm"] = 1.0;
  EXPECT_EQ(refused_devices(json::array({dense})), "devices[0].wires");
  // 24 wires a hand over 200 mm at a 6 mm pitch: 48 x 801 helix points, over 20,000.
  json longer = st;
  longer["wires"] = 24;
  longer["points"] = arc(401);
  EXPECT_EQ(refused_devices(json::array({longer})), "devices[0].points");
  // Its centreline's bend rule is the simulation's (tests/sim/test_devices.cpp).
}

TEST(Devices, DevicesAreASettingAndPointUpdatesAnAction) {
  const Control c = parse_control(devices_message(json::array({wire()})));
  const auto spec = as_spec(c.body);
  ASSERT_TRUE(spec && spec->devices);
  EXPECT_EQ(spec->devices->size(), 1u);
  const std::string dp =
      json{{"type", "device_points"}, {"seq", 8}, {"id", "wire1"}, {"points", arc(5)}}.dump();
  const Control p = parse_control(dp);
  EXPECT_EQ(std::get<DevicePoints>(p.body).points.size(), 5u);
  EXPECT_FALSE(as_spec(p.body).has_value());
  EXPECT_EQ(to_json(parse_control(to_json(p))), to_json(p));
  // A session spec carries the whole set, merged as one field.
  const SessionSpec s = parse_session_spec(json{{"devices", {wire(), catheter()}}}.dump());
  ASSERT_TRUE(s.devices);
  EXPECT_EQ(s.devices->size(), 2u);
  EXPECT_EQ(to_json(parse_session_spec(to_json(s))), to_json(s));
  SessionSpec none;
  none.devices = std::vector<Device>{};
  EXPECT_EQ(merged(s, SessionSpec{}).devices->size(), 2u);  // absent: kept
  EXPECT_TRUE(merged(s, none).devices->empty());            // []: removed
  EXPECT_EQ(refused_spec(R"({"devices":[{"id":"x"}]})"), "devices[0].kind");
}

TEST(Devices, EveryLimitIsRefusedNamingTheFieldPath) {
  EXPECT_EQ(refused_devices({wire(), catheter(), coil()}), "<accepted>");
  auto with = [](int which, const char* key, json v) {
    return refused_change(which, [&](json& d) { d[key] = v; });
  };
  // Points: too few, too many, not three numbers, out of range. What needs the geometry (a
  // zero-length segment, a turn, a bend) is the bend rule: tests/sim/test_devices.cpp.
  EXPECT_EQ(with(0, "points", arc(1)), "devices[0].points");
  EXPECT_EQ(with(1, "points", arc(4097, 0.05)), "devices[1].points");
  EXPECT_EQ(with(1, "points", arc(4096, 0.05)), "<accepted>");
  EXPECT_EQ(refused_change(0, [](json& d) { d["points"][3] = {1, 2}; }), "devices[0].points[3]");
  EXPECT_EQ(refused_change(0,
                           [](json& d) {
                             d["points"][4] = {1, "2", 3};
                           }),
            "devices[0].points[4]");
  EXPECT_EQ(refused_change(2, [](json& d) { d["points"][5][1] = 5001.0; }), "devices[2].points[5]");
  // NaN and infinity are not JSON: such a message is malformed, refused as a whole.
  EXPECT_EQ(
      refused(
          R"({"type":"devices","seq":1,"devices":[{"id":"w","kind":"guidewire","points":[[0,0,0],[1e999,0,0]],"diameter_mm":0.5}]})"),
      "");
  EXPECT_EQ(
      refused(
          R"({"type":"devices","seq":1,"devices":[{"id":"w","kind":"guidewire","points":[[0,0,0],[NaN,0,0]],"diameter_mm":0.5}]})"),
      "");
  // Ids: empty, too long, odd characters, twice in a set.
  EXPECT_EQ(with(0, "id", ""), "devices[0].id");
  EXPECT_EQ(with(0, "id", std::string(33, 'a')), "devices[0].id");
  EXPECT_EQ(with(0, "id", std::string(32, 'a')), "<accepted>");
  EXPECT_EQ(with(0, "id", "wire 1"), "devices[0].id");
  EXPECT_EQ(with(0, "id", "w\xc3\xa9"), "devices[0].id");
  EXPECT_EQ(with(2, "id", "wire1"), "devices[2].id");
  EXPECT_EQ(with(1, "kind", "balloon"), "devices[1].kind");
  EXPECT_EQ(with(1, "colour", "red"), "devices[1].colour");    // unknown fields
  EXPECT_EQ(with(0, "outer_mm", 1.0), "devices[0].outer_mm");  // another kind's field
  // Diameters and materials.
  EXPECT_EQ(with(0, "diameter_mm", 0.09), "devices[0].diameter_mm");
  EXPECT_EQ(with(0, "diameter_mm", 1.6), "devices[0].diameter_mm");
  EXPECT_EQ(refused_change(0, [](json& d) { d.erase("diameter_mm"); }), "devices[0].diameter_mm");
  EXPECT_EQ(with(0, "material", "unobtainium"), "devices[0].material");
  EXPECT_EQ(with(0, "material", "iodine"), "devices[0].material");  // contrast is not a device
  EXPECT_EQ(with(0, "tip", json{{"length_mm", 0}}), "devices[0].tip.length_mm");
  EXPECT_EQ(with(0, "tip", json{{"length_mm", 101}}), "devices[0].tip.length_mm");
  EXPECT_EQ(with(0, "tip", json{{"length_mm", 10}, {"material", "gold"}}),
            "devices[0].tip.material");
  EXPECT_EQ(with(1, "outer_mm", 4.1), "devices[1].outer_mm");
  EXPECT_EQ(with(1, "outer_mm", 0.5), "devices[1].outer_mm");
  EXPECT_EQ(with(1, "inner_mm", 1.67), "devices[1].inner_mm");  // lumen not below the outer
  EXPECT_EQ(with(1, "inner_mm", 2.0), "devices[1].inner_mm");
  EXPECT_EQ(with(1, "inner_mm", 0.1), "devices[1].inner_mm");
  EXPECT_EQ(with(1, "material", "pebax_baso4_50"), "devices[1].material");
  EXPECT_EQ(with(1, "markers", json::array({{{"at_mm", -1}, {"length_mm", 1}}})),
            "devices[1].markers[0].at_mm");
  EXPECT_EQ(with(1, "markers",
                 json::array({{{"at_mm", 1}, {"length_mm", 1}}, {{"at_mm", 1}, {"length_mm", 6}}})),
            "devices[1].markers[1].length_mm");
  EXPECT_EQ(with(1, "markers", json::array({{{"at_mm", 1}, {"length_mm", 1}, {"material", "x"}}})),
            "devices[1].markers[0].material");
  EXPECT_EQ(with(1, "markers", json::array({{{"at_mm", 1}}})), "devices[1].markers[0].length_mm");
  EXPECT_EQ(with(1, "markers", json(std::vector<json>(17, {{"at_mm", 1}, {"length_mm", 1}}))),
            "devices[1].markers");
  EXPECT_EQ(with(1, "markers", json(std::vector<json>(16, {{"at_mm", 1}, {"length_mm", 1}}))),
            "<accepted>");
  EXPECT_EQ(with(2, "wire_mm", 0.6), "devices[2].wire_mm");
  EXPECT_EQ(with(2, "loop_mm", 31), "devices[2].loop_mm");
  EXPECT_EQ(with(2, "pitch_mm", 0.2), "devices[2].pitch_mm");  // under wire_mm: turns overlap
  EXPECT_EQ(with(2, "pitch_mm", 11), "devices[2].pitch_mm");
  // A coil's helix: 24 points a turn, at most 20,000 (a 400 mm coil at 0.35 mm: 27,000).
  EXPECT_EQ(with(2, "points", arc(801)), "devices[2].points");
  EXPECT_EQ(with(2, "points", arc(500)), "<accepted>");
  // The set: at most 16, an array.
  json many = json::array();
  for (int k = 0; k < 17; ++k) {
    json w = wire(3);
    w["id"] = "w" + std::to_string(k);
    many.push_back(w);
  }
  EXPECT_EQ(refused_devices(many), "devices");
  many.erase(many.size() - 1);
  EXPECT_EQ(refused_devices(many), "<accepted>");
  EXPECT_EQ(refused(R"({"type":"devices","seq":1,"devices":{}})"), "devices");
  EXPECT_EQ(refused(R"({"type":"devices","seq":1})"), "devices");
  EXPECT_EQ(refused(R"({"type":"devices","seq":1,"devices":[],"extra":1})"), "extra");
  // device_points: the same point rules, an id.
  auto dp = [](json id, json points) {
    return refused(
        json{{"type", "device_points"}, {"seq", 3}, {"id", id}, {"points", points}}.dump());
  };
  EXPECT_EQ(dp("wire1", arc(5)), "<accepted>");
  EXPECT_EQ(dp("wire1", arc(1)), "points");
  EXPECT_EQ(dp("", arc(5)), "id");
  // A zero-length segment or a turn back: the bend rule's, where it is applied (tests/sim).
  // Injections through a device: a catheter's id instead of tip_mm, never both.
  EXPECT_EQ(refused(R"({"type":"inject","seq":1,"device":"cath1","rate_ml_s":4,"duration_s":2})"),
            "<accepted>");
  EXPECT_EQ(
      refused(
          R"({"type":"inject","seq":1,"device":"cath1","tip_mm":[1,2,3],"rate_ml_s":4,"duration_s":2})"),
      "device");
  EXPECT_EQ(refused(R"({"type":"inject","seq":1,"device":"a b","rate_ml_s":4,"duration_s":2})"),
            "device");
  const Control inj = parse_control(
      R"({"type":"inject","seq":1,"label":2,"device":"cath1","rate_ml_s":4,"duration_s":2})");
  EXPECT_EQ(*std::get<Injection>(inj.body).device, "cath1");
  EXPECT_EQ(to_json(parse_control(to_json(inj))), to_json(inj));
}

TEST(Devices, DeviceMessagesMayBeLargerThanOtherControls) {
  // A 2,000-point device is about 60 KB of JSON at 0.1 um; 4,096 points at full precision
  // about 300 KB: devices messages take up to 1 MiB, every other message 64 KiB.
  json big = wire(4096);
  for (auto& p : big["points"])
    for (auto& v : p) v = v.get<double>() + 1e-9 * 3.14159265358979;
  const std::string text = devices_message(json::array({big}));
  EXPECT_GT(text.size(), kMaxControlBytes);
  EXPECT_LT(text.size(), kMaxDeviceControlBytes);
  std::printf("a 4,096-point guidewire at full precision: %zu bytes of JSON\n", text.size());
  EXPECT_EQ(refused(text), "<accepted>");
  const std::string pose =
      R"({"type":"pose","seq":1,"primary_deg":10,"pad":")" + std::string(70000, 'x') + "\"}";
  EXPECT_EQ(refused(pose), "");  // over 64 KiB for a pose
  EXPECT_EQ(refused(R"({"type":"devices","seq":1,"devices":[],"p":")" +
                    std::string(kMaxDeviceControlBytes, ' ') + "\"}"),
            "");
  // A session spec with devices may be as large; one without them may not.
  EXPECT_EQ(refused_spec(json{{"devices", json::array({big})}}.dump()), "<accepted>");
  EXPECT_EQ(refused_spec(R"({"method":")" + std::string(70000, 'x') + "\"}"), "");
}

TEST(Devices, BinaryPointUpdatesRoundTripAndHostileOnesAreRefusedByField) {
  const DevicePoints p = some_points(2000);
  const std::vector<std::uint8_t> b = encode_device_points(99, p);
  // 20-byte header, "wire1" padded to 8, 12 bytes a point.
  ASSERT_EQ(b.size(), 20u + 8 + 12 * 2000);
  EXPECT_EQ(std::memcmp(b.data(), "FLDP", 4), 0);
  EXPECT_EQ(b[4], 1);  // version, little-endian
  EXPECT_EQ(b[5], 0);
  EXPECT_EQ(b[6], 5);      // id length
  EXPECT_EQ(b[8], 99);     // seq
  EXPECT_EQ(b[16], 0xD0);  // 2000 = 0x7D0
  EXPECT_EQ(b[17], 0x07);
  const Control c = parse_device_points(b.data(), b.size());
  EXPECT_EQ(c.seq, 99u);
  const auto& q = std::get<DevicePoints>(c.body);
  EXPECT_EQ(q.id, "wire1");
  ASSERT_EQ(q.points.size(), 2000u);
  double worst = 0;  // float32: under 1 um at +-300 mm
  for (std::size_t k = 0; k < 2000; ++k)
    for (int i = 0; i < 3; ++i) worst = std::max(worst, std::abs(q.points[k][i] - p.points[k][i]));
  EXPECT_LT(worst, 2e-5);
  // Hostile: short, bad magic, version, id length 0 / 33 / past the end, a count that lies,
  // a trailing byte, NaN and infinite floats, non-zero padding, a bad id character.
  EXPECT_EQ(refused_binary({}), "");
  EXPECT_EQ(refused_binary(std::vector<std::uint8_t>(b.begin(), b.begin() + 19)), "");
  auto bad = [&](std::size_t at, std::uint8_t v) {
    auto x = b;
    x[at] = v;
    return refused_binary(x);
  };
  EXPECT_EQ(bad(0, 'X'), "magic");
  EXPECT_EQ(bad(4, 2), "version");
  EXPECT_EQ(bad(6, 0), "id");
  EXPECT_EQ(bad(6, 33), "id");
  EXPECT_EQ(bad(7, 1), "reserved");
  EXPECT_EQ(bad(16, 0xD1), "count");  // 2001 points claimed
  EXPECT_EQ(bad(16, 0xCF), "count");  // 1999
  EXPECT_EQ(bad(18, 0x01), "count");  // 67,536: over 4,096
  {
    auto x = b;  // one point claimed
    x[16] = 1;
    x[17] = 0;
    EXPECT_EQ(refused_binary(x), "count");
  }
  EXPECT_EQ(bad(25, 'x'), "id");  // the padding
  EXPECT_EQ(bad(21, ' '), "id");  // "w ire1"
  {
    auto x = b;
    x.push_back(0);
    EXPECT_EQ(refused_binary(x), "count");
    std::vector<std::uint8_t> header(b.begin(), b.begin() + 22);
    header[6] = 32;  // the id runs past the end of a 22-byte message
    EXPECT_EQ(refused_binary(header), "id");
  }
  auto with_float = [&](std::size_t point, int axis, float v) {
    auto x = b;
    std::memcpy(x.data() + 28 + 12 * point + 4 * axis, &v, 4);
    return refused_binary(x);
  };
  EXPECT_EQ(with_float(17, 1, std::numeric_limits<float>::quiet_NaN()), "points[17]");
  EXPECT_EQ(with_float(0, 2, std::numeric_limits<float>::infinity()), "points[0]");
  EXPECT_EQ(with_float(1999, 0, -std::numeric_limits<float>::infinity()), "points[1999]");
  EXPECT_EQ(with_float(5, 0, 6000.f), "points[5]");
}

// The seq an error event names comes from the header as far as the seq, whatever is wrong after
// it; a message that is not FLDP, or too short to hold it, has none.
TEST(Devices, APointUpdatesSeqIsReadFromItsHeaderAlone) {
  const std::uint64_t seq = 0x0102030405060708;
  const std::vector<std::uint8_t> b = encode_device_points(seq, some_points(3));
  EXPECT_EQ(device_points_seq(b.data(), b.size()), seq);
  EXPECT_EQ(device_points_seq(b.data(), 16), seq);  // cut just after the seq
  EXPECT_EQ(device_points_seq(b.data(), 15), std::nullopt);
  auto x = b;
  x[4] = 9;   // a version it does not know
  x[7] = 1;   // reserved not 0
  x[16] = 0;  // no points
  EXPECT_EQ(refused_binary(x), "version");
  EXPECT_EQ(device_points_seq(x.data(), x.size()), seq);
  x = b;
  x[3] = 'X';  // "FLDX"
  EXPECT_EQ(device_points_seq(x.data(), x.size()), std::nullopt);
  EXPECT_EQ(device_points_seq(nullptr, 0), std::nullopt);
}

// Parse cost of a 2,000-point update, JSON and FLDP, as % of one core at 250 Hz (printed for
// docs/BENCHMARKS.md; the binary form must be at least 5x cheaper, or it has no reason to be).
TEST(Devices, ParseCostOfA2000PointUpdate) {
  const DevicePoints p = some_points(2000);
  Control c{1, p};
  const std::string text = to_json(c);
  const std::vector<std::uint8_t> bin = encode_device_points(1, p);
  auto time_us = [](auto f) {
    using clk = std::chrono::steady_clock;
    double best = 1e30;
    for (int round = 0; round < 5; ++round) {
      const auto t0 = clk::now();
      for (int k = 0; k < 40; ++k) f();
      best =
          std::min(best, std::chrono::duration<double, std::micro>(clk::now() - t0).count() / 40);
    }
    return best;
  };
  std::size_t sink = 0;
  const double json_us =
      time_us([&] { sink += std::get<DevicePoints>(parse_control(text).body).points.size(); });
  const double bin_us = time_us([&] {
    sink += std::get<DevicePoints>(parse_device_points(bin.data(), bin.size()).body).points.size();
  });
  EXPECT_EQ(sink, 2u * 5 * 40 * 2000);
  std::printf(
      "2,000-point update: JSON %zu bytes, parse %.0f us = %.1f %% of a core at 250 Hz; FLDP %zu "
      "bytes, parse %.0f us = %.2f %%\n",
      text.size(), json_us, json_us * 250 / 1e4, bin.size(), bin_us, bin_us * 250 / 1e4);
  EXPECT_LT(bin_us * 5, json_us);
}

}  // namespace
}  // namespace fluoro::protocol
