// Devices on the wire (docs/PROTOCOL.md, "Devices"): each kind's fields read and checked, the
// set's ids unique, written back with the kind's default material filled in. The points are
// checked here for what needs no geometry (count, finite, range); the bend rule is the
// simulation's (sim/devices.h), which knows each device's radius.
#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>

#include "fluoro/protocol/fields.h"
#include "fluoro/protocol/messages.h"
#include "wire.h"

namespace fluoro::protocol {
namespace wire {

using nlohmann::json;

void check_device_id(const std::string& id, const std::string& field) {
  if (id.empty() || id.size() > kMaxDeviceIdBytes)
    throw ProtocolError(field, "must be 1 to " + std::to_string(kMaxDeviceIdBytes) +
                                   " bytes (got " + std::to_string(id.size()) + ")");
  for (char c : id)
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '_' && c != '.' && c != '-')
      throw ProtocolError(field, "'" + printable(id) + "' may hold only A-Z a-z 0-9 _ . -");
}

std::string at(const std::string& field, std::size_t k) {
  return field + "[" + std::to_string(k) + "]";
}

}  // namespace wire

namespace {

using namespace wire;

// f(), its errors named under `prefix` ("devices[2]" + "." + the field).
template <class F>
auto under(const std::string& prefix, F f) -> decltype(f()) {
  try {
    return f();
  } catch (const ProtocolError& e) {
    throw ProtocolError(e.field().empty() ? prefix : prefix + "." + e.field(), e.reason());
  }
}

constexpr double kPi = 3.14159265358979323846;

std::string mm(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.4g mm", v);
  return b;
}

std::string material_field(const json& j, const char* key, const char* fallback) {
  std::string m = read_string(j, key).value_or(fallback);
  const auto& known = device_material_names();
  if (std::find(known.begin(), known.end(), m) != known.end()) return m;
  std::string list;
  for (const auto& k : known) list += (list.empty() ? "" : ", ") + k;
  throw ProtocolError(key, "unknown material '" + printable(m) + "' (known: " + list + ")");
}

// j[key] as points: parsed here, checked by check_device_points.
std::vector<DevicePoint> points_field(const json& j, const char* key) {
  auto it = j.find(key);
  if (it == j.end()) throw ProtocolError(key, "missing");
  if (!it->is_array()) throw ProtocolError(key, "must be an array of [x, y, z] points (LPS mm)");
  if (it->size() < 2 || it->size() > kMaxDevicePoints)
    throw ProtocolError(key, "has " + std::to_string(it->size()) + " points: 2 to " +
                                 std::to_string(kMaxDevicePoints) + " are allowed");
  std::vector<DevicePoint> out(it->size());
  for (std::size_t k = 0; k < out.size(); ++k) {
    const json& p = (*it)[k];
    if (!p.is_array() || p.size() != 3 || !p[0].is_number() || !p[1].is_number() ||
        !p[2].is_number())
      throw ProtocolError(at(key, k), "must be 3 numbers (x, y, z LPS mm)");
    for (int c = 0; c < 3; ++c) out[k][c] = p[c].get<double>();
  }
  return out;
}

DeviceTip tip_fields(const json& j) {
  only_fields(j, {"length_mm", "material"});
  DeviceTip t;
  t.length_mm = required(read_number(j, "length_mm", 0, 100, true), "length_mm");
  t.material = material_field(j, "material", "pt_w");
  return t;
}

DeviceMarker marker_fields(const json& j) {
  if (!j.is_object()) throw ProtocolError("", "must be a JSON object");
  only_fields(j, {"at_mm", "length_mm", "material"});
  DeviceMarker m;
  m.at_mm = required(read_number(j, "at_mm", 0, 10000), "at_mm");
  m.length_mm = required(read_number(j, "length_mm", 0, 5, true), "length_mm");
  m.material = material_field(j, "material", "pt_ir");
  return m;
}

Device device_fields(const json& j) {
  if (!j.is_object()) throw ProtocolError("", "must be a JSON object");
  Device d;
  d.id = required(read_string(j, "id"), "id");
  check_device_id(d.id, "id");
  const std::string kind = required(read_string(j, "kind"), "kind");
  if (kind == "guidewire") {
    d.kind = DeviceKind::guidewire;
    only_fields(j, {"id", "kind", "points", "diameter_mm", "material", "tip"});
    d.diameter_mm = required(read_number(j, "diameter_mm", 0.1, 1.5), "diameter_mm");
    d.material = material_field(j, "material", "nitinol");
    d.tip = read_object(j, "tip", tip_fields);
  } else if (kind == "catheter") {
    d.kind = DeviceKind::catheter;
    only_fields(j, {"id", "kind", "points", "outer_mm", "inner_mm", "material", "markers"});
    d.outer_mm = required(read_number(j, "outer_mm", 0.6, 4.0), "outer_mm");
    d.inner_mm = required(read_number(j, "inner_mm", 0.2, 4.0), "inner_mm");
    if (d.inner_mm >= d.outer_mm)
      throw ProtocolError("inner_mm", "must be smaller than outer_mm (" + mm(d.outer_mm) + ")");
    d.material = material_field(j, "material", "pebax_baso4_30");
    if (auto it = j.find("markers"); it != j.end()) {
      if (!it->is_array()) throw ProtocolError("markers", "must be an array of marker bands");
      if (it->size() > kMaxDeviceMarkers)
        throw ProtocolError("markers", std::to_string(it->size()) + " bands: at most " +
                                           std::to_string(kMaxDeviceMarkers));
      for (std::size_t k = 0; k < it->size(); ++k)
        d.markers.push_back(under(at("markers", k), [&] { return marker_fields((*it)[k]); }));
    }
  } else if (kind == "coil") {
    d.kind = DeviceKind::coil;
    only_fields(j, {"id", "kind", "points", "wire_mm", "loop_mm", "pitch_mm", "material"});
    d.wire_mm = required(read_number(j, "wire_mm", 0.05, 0.5), "wire_mm");
    d.loop_mm = required(read_number(j, "loop_mm", 0.5, 30), "loop_mm");
    // A loop under twice the wire would wind the helix through its own axis.
    if (d.loop_mm < 2 * d.wire_mm)
      throw ProtocolError("loop_mm", "must be at least twice wire_mm (" + mm(d.wire_mm) + ")");
    d.pitch_mm = required(read_number(j, "pitch_mm", 0, 10, true), "pitch_mm");
    if (d.pitch_mm < d.wire_mm)  // closer turns would overlap
      throw ProtocolError("pitch_mm", "must be at least wire_mm (" + mm(d.wire_mm) + ")");
    d.material = material_field(j, "material", "platinum");
  } else if (kind == "stent") {
    d.kind = DeviceKind::stent;
    only_fields(
        j, {"id", "kind", "points", "diameter_mm", "wire_mm", "pitch_mm", "wires", "material"});
    d.diameter_mm = required(read_number(j, "diameter_mm", 2, 40), "diameter_mm");
    d.wire_mm = required(read_number(j, "wire_mm", 0.05, 0.3), "wire_mm");
    d.pitch_mm = required(read_number(j, "pitch_mm", 0, 50, true), "pitch_mm");
    if (d.pitch_mm < d.wire_mm)  // closer turns of one wire would overlap
      throw ProtocolError("pitch_mm", "must be at least wire_mm (" + mm(d.wire_mm) + ")");
    d.wires = required(read_integer(j, "wires", 1, kMaxStentWires), "wires");
    // Neighbouring wires of one hand are parallel helices pi D / wires apart around the
    // circumference, pi D / wires cos(helix angle) apart square to the wire: at least wire_mm.
    const double around = kPi * d.diameter_mm;
    const double gap = around / d.wires * d.pitch_mm / std::hypot(around, d.pitch_mm);
    if (gap < d.wire_mm)
      throw ProtocolError("wires", std::to_string(d.wires) + " wires of each hand " +
                                       mm(d.diameter_mm) + " across at a " + mm(d.pitch_mm) +
                                       " pitch are " + mm(gap) + " apart: under wire_mm");
    d.material = material_field(j, "material", "nitinol");
  } else {
    throw ProtocolError(
        "kind", "must be guidewire, catheter, coil or stent (got '" + printable(kind) + "')");
  }
  d.points = points_field(j, "points");
  check_device_points(d.points, "points");
  if (const double helix = d.helix_points(); helix > double(kMaxHelixPoints))
    throw ProtocolError("points", std::string("a ") + to_string(d.kind) + " at a " +
                                      mm(d.pitch_mm) + " pitch is " + std::to_string(long(helix)) +
                                      " helix points, over " + std::to_string(kMaxHelixPoints));
  return d;
}

json device_json(const Device& d) {
  json j = {
      {"id", d.id}, {"kind", to_string(d.kind)}, {"points", d.points}, {"material", d.material}};
  switch (d.kind) {
    case DeviceKind::guidewire:
      j["diameter_mm"] = d.diameter_mm;
      if (d.tip) j["tip"] = {{"length_mm", d.tip->length_mm}, {"material", d.tip->material}};
      break;
    case DeviceKind::catheter: {
      j["outer_mm"] = d.outer_mm;
      j["inner_mm"] = d.inner_mm;
      json m = json::array();
      for (const DeviceMarker& b : d.markers)
        m.push_back({{"at_mm", b.at_mm}, {"length_mm", b.length_mm}, {"material", b.material}});
      if (!d.markers.empty()) j["markers"] = m;
      break;
    }
    case DeviceKind::coil:
      j["wire_mm"] = d.wire_mm;
      j["loop_mm"] = d.loop_mm;
      j["pitch_mm"] = d.pitch_mm;
      break;
    case DeviceKind::stent:
      j["diameter_mm"] = d.diameter_mm;
      j["wire_mm"] = d.wire_mm;
      j["pitch_mm"] = d.pitch_mm;
      j["wires"] = d.wires;
      break;
  }
  return j;
}

}  // namespace

namespace wire {

std::vector<Device> devices_field(const json& j, const char* key) {
  auto it = j.find(key);
  if (it == j.end()) throw ProtocolError(key, "missing");
  if (!it->is_array()) throw ProtocolError(key, "must be an array of devices");
  if (it->size() > kMaxDevices)
    throw ProtocolError(key, std::to_string(it->size()) + " devices: at most " +
                                 std::to_string(kMaxDevices) + " a session");
  std::vector<Device> out;
  out.reserve(it->size());
  for (std::size_t k = 0; k < it->size(); ++k) {
    out.push_back(under(at(key, k), [&] { return device_fields((*it)[k]); }));
    for (std::size_t i = 0; i < k; ++i)
      if (out[i].id == out[k].id)
        throw ProtocolError(at(key, k) + ".id",
                            "'" + out[k].id + "' is " + at(key, i) + "'s id already");
  }
  return out;
}

json devices_json(const std::vector<Device>& ds) {
  json j = json::array();
  for (const Device& d : ds) j.push_back(device_json(d));
  return j;
}

DevicePoints device_points_fields(const json& j) {
  only_fields(j, {"id", "points"});
  DevicePoints p;
  p.id = required(read_string(j, "id"), "id");
  check_device_id(p.id, "id");
  p.points = points_field(j, "points");
  check_device_points(p.points, "points");
  return p;
}

}  // namespace wire

const char* to_string(DeviceKind k) {
  switch (k) {
    case DeviceKind::guidewire:
      return "guidewire";
    case DeviceKind::catheter:
      return "catheter";
    case DeviceKind::coil:
      return "coil";
    case DeviceKind::stent:
      return "stent";
  }
  return "?";
}

const std::vector<std::string>& device_material_names() {
  // The renderer's catalogue (device_materials()); a server test keeps the two the same.
  static const std::vector<std::string> names = {
      "nitinol", "stainless_steel", "pt_w",           "pt_ir",          "platinum",   "cocr",
      "pebax",   "pebax_baso4_20",  "pebax_baso4_30", "pebax_baso4_40", "pebax_w_20", "tantalum"};
  return names;
}

double Device::bend_radius_mm() const {
  switch (kind) {
    case DeviceKind::guidewire:
      return diameter_mm / 2;
    case DeviceKind::catheter:  // a marker band sits on the outer surface
      return outer_mm / 2 + kMarkerThicknessMm;
    case DeviceKind::coil:  // the helix's envelope around the centreline
      return (loop_mm + wire_mm) / 2;
    case DeviceKind::stent:  // the outer layer's wires lie wire_mm / 2 outside diameter_mm
      return diameter_mm / 2 + wire_mm;
  }
  return 0;
}

double Device::helix_points() const {
  if (kind != DeviceKind::coil && kind != DeviceKind::stent) return 0;
  double length = 0;
  for (std::size_t k = 1; k < points.size(); ++k) {
    const double dx = points[k][0] - points[k - 1][0], dy = points[k][1] - points[k - 1][1],
                 dz = points[k][2] - points[k - 1][2];
    length += std::sqrt(dx * dx + dy * dy + dz * dz);
  }
  const double one = std::ceil(length / pitch_mm * kHelixPointsPerTurn) + 1;
  return kind == DeviceKind::coil ? one : 2.0 * wires * one;
}

void check_device_points(const std::vector<DevicePoint>& p, const std::string& field) {
  const std::size_t n = p.size();
  if (n < 2 || n > kMaxDevicePoints)
    throw ProtocolError(field, "has " + std::to_string(n) + " points: 2 to " +
                                   std::to_string(kMaxDevicePoints) + " are allowed");
  for (std::size_t k = 0; k < n; ++k)
    for (double v : p[k])
      if (!std::isfinite(v) || std::abs(v) > kMaxDeviceCoordinateMm)
        throw ProtocolError(wire::at(field, k), "must be finite numbers within +-" +
                                                    mm(kMaxDeviceCoordinateMm) + " (LPS)");
}

}  // namespace fluoro::protocol
