// Sections:
//   Field readers ...... (pose_fields and the other *_fields, subtraction_from)
//   Devices ............ (check_device_points, device_fields, devices_field, device_json)
//   Field writers ...... (put_opt, put_pose, put_detector, put_injection, put_beam, put_effects)
//   Message table ...... per control type (Message, kMessages, message_for, parse_object)
//   Control messages ... (ProtocolError, parse_control, to_json(Control), as_spec, merged)
//   Session specs ...... (pixel_format_from_string, parse_session_spec, to_json(SessionSpec))
//   Events ............. JSON events (parse_event, ack_event, error_event, closing_event)
//   Frame headers ...... binary, little-endian (Writer, Reader, encode, decode_frame_header)
//   Point updates ...... binary FLDP (parse_device_points, encode_device_points)
//   Printable text ..... safe UTF-8 for logs and errors (printable)
#include "fluoro/protocol/messages.h"

#include <algorithm>
#include <bit>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <tuple>
#include <type_traits>

#include "fluoro/protocol/fields.h"
#include "fluoro/protocol/json_text.h"

namespace fluoro::protocol {
namespace {

using nlohmann::json;

// ---- Field readers ----
// The readers take a message's fields without its type and seq.
Pose pose_fields(const json& j) {
  only_fields(j, {"primary_deg", "secondary_deg", "sid_mm", "sod_mm", "table_mm"});
  Pose p;
  p.primary_deg = read_number(j, "primary_deg", -180, 180);
  p.secondary_deg = read_number(j, "secondary_deg", -90, 90);
  p.sid_mm = read_number(j, "sid_mm", 0, 5000, true);
  p.sod_mm = read_number(j, "sod_mm", 0, 5000, true);
  if (p.sid_mm && p.sod_mm && *p.sod_mm >= *p.sid_mm)
    throw ProtocolError("sod_mm", "must be smaller than sid_mm");
  p.table_mm = read_numbers<3>(j, "table_mm", -2000, 2000, "LPS mm",
                               "must be a finite number within +-2000 mm");
  return p;
}

DetectorSetting detector_fields(const json& j) {
  only_fields(j, {"width_mm", "height_mm", "cols", "rows"});
  DetectorSetting d;
  d.width_mm = read_number(j, "width_mm", 0, 2000, true);
  d.height_mm = read_number(j, "height_mm", 0, 2000, true);
  d.cols = read_integer(j, "cols", 1, 8192);
  d.rows = read_integer(j, "rows", 1, 8192);
  return d;
}

void check_device_id(const std::string& id, const std::string& field) {
  if (id.empty() || id.size() > kMaxDeviceIdBytes)
    throw ProtocolError(field, "must be 1 to " + std::to_string(kMaxDeviceIdBytes) +
                                   " bytes (got " + std::to_string(id.size()) + ")");
  for (char c : id)
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '_' && c != '.' && c != '-')
      throw ProtocolError(field, "'" + printable(id) + "' may hold only A-Z a-z 0-9 _ . -");
}

Injection injection_fields(const json& j) {
  only_fields(j, {"label", "tip_mm", "device", "rate_ml_s", "duration_s", "concentration_mg_ml",
                  "blood_flow_ml_s"});
  Injection in;
  auto label = read_integer(j, "label", 1, 255);
  in.tip_mm = read_numbers<3>(j, "tip_mm", -5000, 5000, "the catheter tip, LPS mm");
  in.device = read_string(j, "device");
  if (in.device) {
    check_device_id(*in.device, "device");
    if (in.tip_mm)
      throw ProtocolError("device", "give device or tip_mm, not both: the tip is the device's");
  }
  if (!label && !in.tip_mm && !in.device)
    throw ProtocolError("label", "missing: give label, tip_mm (or device) or both");
  in.label = label.value_or(0);
  in.rate_ml_s = required(read_number(j, "rate_ml_s", 0, 50, true), "rate_ml_s");
  in.duration_s = required(read_number(j, "duration_s", 0, 60, true), "duration_s");
  in.concentration_mg_ml = read_number(j, "concentration_mg_ml", 0, 400, true).value_or(300);
  in.blood_flow_ml_s = read_number(j, "blood_flow_ml_s", 0, 500, true);
  return in;
}

BeamSetting beam_fields(const json& j) {
  only_fields(j, {"kvp", "ma", "pulse_ms", "al_mm", "cu_mm", "polychromatic", "abc"});
  BeamSetting b;
  b.kvp = read_number(j, "kvp", 40, 150);
  b.ma = read_number(j, "ma", 0, 1000, true);
  b.pulse_ms = read_number(j, "pulse_ms", 0, 100, true);
  b.al_mm = read_number(j, "al_mm", 0, 20);
  b.cu_mm = read_number(j, "cu_mm", 0, 2);
  b.polychromatic = read_bool(j, "polychromatic");
  b.abc = read_bool(j, "abc");
  return b;
}

Effects effects_fields(const json& j) {
  only_fields(j, {"noise", "blur_px", "scatter_spr", "scatter", "grid", "collimation"});
  Effects e;
  e.noise = read_bool(j, "noise");
  e.scatter = read_bool(j, "scatter");
  e.grid = read_bool(j, "grid");
  e.blur_px = read_number(j, "blur_px", 0, 10);
  e.scatter_spr = read_number(j, "scatter_spr", 0, 10);
  e.collimation =
      read_numbers<4>(j, "collimation", 0, 0.45, "left, right, top, bottom shares of the detector");
  return e;
}

Respiration respiration_fields(const json& j) {
  only_fields(j, {"on", "period_s", "amplitude_mm", "shape", "hold", "dome_mm", "spine_mm"});
  Respiration r;
  r.on = read_bool(j, "on");
  r.period_s = read_number(j, "period_s", 1, 30);
  r.amplitude_mm = read_number(j, "amplitude_mm", 0, 30);
  r.shape = read_integer(j, "shape", 1, 4);
  r.hold = read_bool(j, "hold");
  r.dome_mm = read_number(j, "dome_mm", -5000, 5000);
  r.spine_mm = read_number(j, "spine_mm", -5000, 5000);
  return r;
}

Cardiac cardiac_fields(const json& j) {
  only_fields(j, {"on", "rate_bpm", "amplitude_mm", "centre_mm", "radius_mm"});
  Cardiac c;
  c.on = read_bool(j, "on");
  c.rate_bpm = read_number(j, "rate_bpm", 30, 200);
  c.amplitude_mm = read_number(j, "amplitude_mm", 0, 15);
  c.centre_mm = read_numbers<3>(j, "centre_mm", -5000, 5000, "the heart's centre, LPS mm");
  c.radius_mm = read_number(j, "radius_mm", 0, 150, true);
  return c;
}

MotionSetting motion_fields(const json& j) {
  only_fields(j, {"respiration", "cardiac"});
  MotionSetting m;
  if (auto r = read_object(j, "respiration", respiration_fields)) m.respiration = *r;
  if (auto c = read_object(j, "cardiac", cardiac_fields)) m.cardiac = *c;
  return m;
}

Subtraction subtraction_from(const char* key, const std::string& m) {
  if (m == "off") return Subtraction::off;
  if (m == "dsa") return Subtraction::dsa;
  if (m == "roadmap") return Subtraction::roadmap;
  throw ProtocolError(key, "must be off, dsa or roadmap (got '" + m + "')");
}

// ---- Devices ----
std::string at(const std::string& field, std::size_t k) {
  return field + "[" + std::to_string(k) + "]";
}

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
  check_device_points(d.points, d.bend_radius_mm(), "points");
  if (const double helix = d.helix_points(); helix > double(kMaxHelixPoints))
    throw ProtocolError("points", std::string("a ") + to_string(d.kind) + " at a " +
                                      mm(d.pitch_mm) + " pitch is " + std::to_string(long(helix)) +
                                      " helix points, over " + std::to_string(kMaxHelixPoints));
  return d;
}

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
  // The bend rule needs the device's radius: the session checks it against the device.
  check_device_points(p.points, 0, "points");
  return p;
}

// ---- Field writers ----
// An optional field goes into the JSON only when it is set.
template <class T>
void put_opt(json& j, const char* key, const std::optional<T>& v) {
  if (v) j[key] = *v;
}

void put_pose(json& j, const Pose& b) {
  put_opt(j, "primary_deg", b.primary_deg);
  put_opt(j, "secondary_deg", b.secondary_deg);
  put_opt(j, "sid_mm", b.sid_mm);
  put_opt(j, "sod_mm", b.sod_mm);
  put_opt(j, "table_mm", b.table_mm);
}

void put_detector(json& j, const DetectorSetting& b) {
  put_opt(j, "width_mm", b.width_mm);
  put_opt(j, "height_mm", b.height_mm);
  put_opt(j, "cols", b.cols);
  put_opt(j, "rows", b.rows);
}

void put_injection(json& j, const Injection& b) {
  if (b.label) j["label"] = b.label;  // 0: any vessel at the tip, sent as no label
  j["rate_ml_s"] = b.rate_ml_s;
  j["duration_s"] = b.duration_s;
  j["concentration_mg_ml"] = b.concentration_mg_ml;
  put_opt(j, "tip_mm", b.tip_mm);
  put_opt(j, "device", b.device);
  put_opt(j, "blood_flow_ml_s", b.blood_flow_ml_s);
}

void put_beam(json& j, const BeamSetting& b) {
  put_opt(j, "kvp", b.kvp);
  put_opt(j, "ma", b.ma);
  put_opt(j, "pulse_ms", b.pulse_ms);
  put_opt(j, "al_mm", b.al_mm);
  put_opt(j, "cu_mm", b.cu_mm);
  put_opt(j, "polychromatic", b.polychromatic);
  put_opt(j, "abc", b.abc);
}

void put_effects(json& j, const Effects& e) {
  put_opt(j, "noise", e.noise);
  put_opt(j, "blur_px", e.blur_px);
  put_opt(j, "scatter_spr", e.scatter_spr);
  put_opt(j, "scatter", e.scatter);
  put_opt(j, "grid", e.grid);
  put_opt(j, "collimation", e.collimation);
}

void put_motion(json& j, const MotionSetting& m) {
  json r = json::object(), c = json::object();
  put_opt(r, "on", m.respiration.on);
  put_opt(r, "period_s", m.respiration.period_s);
  put_opt(r, "amplitude_mm", m.respiration.amplitude_mm);
  put_opt(r, "shape", m.respiration.shape);
  put_opt(r, "hold", m.respiration.hold);
  put_opt(r, "dome_mm", m.respiration.dome_mm);
  put_opt(r, "spine_mm", m.respiration.spine_mm);
  put_opt(c, "on", m.cardiac.on);
  put_opt(c, "rate_bpm", m.cardiac.rate_bpm);
  put_opt(c, "amplitude_mm", m.cardiac.amplitude_mm);
  put_opt(c, "centre_mm", m.cardiac.centre_mm);
  put_opt(c, "radius_mm", m.cardiac.radius_mm);
  if (!r.empty()) j["respiration"] = r;
  if (!c.empty()) j["cardiac"] = c;
}

// ---- Message table ----
// One control message type: its wire name, its reader and writer of the fields besides type
// and seq, and the session settings it changes (nullptr for an action, which changes none:
// SessionClient's recreate and the server's state both start from these patches).
template <class T>
struct Message {
  using Type = T;
  const char* name;
  T (*read)(const json&);
  void (*write)(json&, const T&);
  void (*patch)(SessionSpec&, const T&);
  std::size_t max_bytes = kMaxControlBytes;  // the message's text, whole
};

// Every control message, in Body's order. A new one is one entry here, its Body alternative,
// Session::apply in the server and its row in docs/PROTOCOL.md.
constexpr std::tuple kMessages{
    Message<Pose>{"pose", pose_fields, put_pose, [](SessionSpec& s, const Pose& b) { s.pose = b; }},
    Message<DetectorSetting>{"detector", detector_fields, put_detector,
                             [](SessionSpec& s, const DetectorSetting& b) { s.detector = b; }},
    Message<Pedal>{"pedal",
                   [](const json& j) {
                     only_fields(j, {"on"});
                     return Pedal{required(read_bool(j, "on"), "on")};
                   },
                   [](json& j, const Pedal& b) { j["on"] = b.on; },
                   [](SessionSpec& s, const Pedal& b) { s.pedal = b.on; }},
    Message<Injection>{"inject", injection_fields, put_injection, nullptr},
    Message<FrameRate>{"frame_rate",
                       [](const json& j) {
                         only_fields(j, {"fps"});
                         return FrameRate{required(read_number(j, "fps", 1, 60), "fps")};
                       },
                       [](json& j, const FrameRate& b) { j["fps"] = b.fps; },
                       [](SessionSpec& s, const FrameRate& b) { s.fps = b.fps; }},
    Message<Format>{"format",
                    [](const json& j) {
                      only_fields(j, {"format"});
                      return Format{
                          pixel_format_from_string(required(read_string(j, "format"), "format"))};
                    },
                    [](json& j, const Format& b) { j["format"] = to_string(b.format); },
                    [](SessionSpec& s, const Format& b) { s.format = b.format; }},
    Message<BeamSetting>{"beam", beam_fields, put_beam,
                         [](SessionSpec& s, const BeamSetting& b) { s.beam = b; }},
    Message<Effects>{"effects", effects_fields, put_effects,
                     [](SessionSpec& s, const Effects& b) { s.effects = b; }},
    Message<SubtractionSetting>{
        "subtraction",
        [](const json& j) {
          only_fields(j, {"mode"});
          return SubtractionSetting{
              subtraction_from("mode", required(read_string(j, "mode"), "mode"))};
        },
        [](json& j, const SubtractionSetting& b) { j["mode"] = to_string(b.mode); },
        [](SessionSpec& s, const SubtractionSetting& b) { s.subtraction = b.mode; }},
    Message<Mask>{"mask",
                  [](const json& j) {
                    only_fields(j, {});
                    return Mask{};
                  },
                  [](json&, const Mask&) {}, nullptr},
    Message<Devices>{"devices",
                     [](const json& j) {
                       only_fields(j, {"devices"});
                       return Devices{devices_field(j, "devices")};
                     },
                     [](json& j, const Devices& b) { j["devices"] = devices_json(b.devices); },
                     [](SessionSpec& s, const Devices& b) { s.devices = b.devices; },
                     kMaxDeviceControlBytes},
    // An action for the spec: it patches one device of a set the patch alone does not hold.
    Message<DevicePoints>{"device_points", device_points_fields,
                          [](json& j, const DevicePoints& b) {
                            j["id"] = b.id;
                            j["points"] = b.points;
                          },
                          nullptr, kMaxDeviceControlBytes},
    Message<Record>{"record",
                    [](const json& j) {
                      only_fields(j, {"on"});
                      return Record{required(read_bool(j, "on"), "on")};
                    },
                    [](json& j, const Record& b) { j["on"] = b.on; },
                    [](SessionSpec& s, const Record& b) { s.record = b.on; }},
    Message<MotionSetting>{"motion", motion_fields, put_motion,
                           [](SessionSpec& s, const MotionSetting& b) { s.motion = b; }},
};

template <class... M>
std::variant<typename M::Type...> variant_of(const std::tuple<M...>&);
static_assert(std::is_same_v<decltype(variant_of(kMessages)), Body>,
              "kMessages lists each Body alternative once, in Body's order");

template <class T>
constexpr const Message<T>& message_for(const T&) {
  return std::get<Message<T>>(kMessages);
}

ProtocolError too_large(std::size_t size, std::size_t limit, const char* which) {
  return ProtocolError("", "message of " + std::to_string(size) + " bytes exceeds the " +
                               std::to_string(limit) + "-byte limit" + which);
}

// Texts up to the larger devices limit are parsed; the caller refuses one over its own type's
// limit once the type is known (which may come last in the object).
json parse_object(const std::string& text, const char* what) {
  if (text.size() > kMaxDeviceControlBytes)
    throw too_large(text.size(), kMaxDeviceControlBytes, "");
  return parse_json_object(text, what);
}

}  // namespace

// ---- Control messages ----
ProtocolError::ProtocolError(std::string field, std::string reason)
    : std::invalid_argument(field.empty() ? reason : field + ": " + reason),
      field_(std::move(field)),
      reason_(std::move(reason)) {}

const char* to_string(PixelFormat f) {
  switch (f) {
    case PixelFormat::jpeg:
      return "jpeg";
    case PixelFormat::png16:
      return "png16";
    case PixelFormat::raw16:
      return "raw16";
    case PixelFormat::float32:
      return "float32";
  }
  return "?";
}

const char* type_name(const Body& b) {
  return std::visit([](const auto& x) { return message_for(x).name; }, b);
}

Control parse_control(const std::string& text) {
  json j = parse_object(text, "a control message");
  const std::string type = required(read_string(j, "type"), "type");
  auto s = j.find("seq");
  if (s == j.end()) throw ProtocolError("seq", "missing");
  if (!s->is_number_unsigned()) throw ProtocolError("seq", "must be a non-negative whole number");
  Control c;
  c.seq = s->get<std::uint64_t>();
  j.erase("type");
  j.erase("seq");
  const bool known = std::apply(
      [&](const auto&... m) {
        return ((type == m.name &&
                 (text.size() > m.max_bytes
                      ? throw too_large(text.size(), m.max_bytes, " (devices messages: 1 MiB)")
                      : (c.body = m.read(j), true))) ||
                ...);
      },
      kMessages);
  if (!known) throw ProtocolError("type", "unknown message type '" + printable(type) + "'");
  return c;
}

std::string to_json(const Control& c) {
  json j = {{"type", type_name(c.body)}, {"seq", c.seq}};
  std::visit([&](const auto& b) { message_for(b).write(j, b); }, c.body);
  return dump(j);
}

std::optional<SessionSpec> as_spec(const Body& b) {
  return std::visit(
      [](const auto& x) -> std::optional<SessionSpec> {
        const auto& m = message_for(x);
        if (!m.patch) return std::nullopt;
        SessionSpec s;
        m.patch(s, x);
        return s;
      },
      b);
}

SessionSpec merged(SessionSpec into, const SessionSpec& patch) {
  auto over = [](auto& field, const auto& from) {
    if (from) field = from;
  };
  over(into.volume, patch.volume);
  over(into.pose.primary_deg, patch.pose.primary_deg);
  over(into.pose.secondary_deg, patch.pose.secondary_deg);
  over(into.pose.sid_mm, patch.pose.sid_mm);
  over(into.pose.sod_mm, patch.pose.sod_mm);
  over(into.pose.table_mm, patch.pose.table_mm);
  over(into.detector.width_mm, patch.detector.width_mm);
  over(into.detector.height_mm, patch.detector.height_mm);
  over(into.detector.cols, patch.detector.cols);
  over(into.detector.rows, patch.detector.rows);
  over(into.method, patch.method);
  over(into.fps, patch.fps);
  over(into.format, patch.format);
  over(into.stream, patch.stream);
  over(into.pedal, patch.pedal);
  over(into.record, patch.record);
  over(into.jpeg_quality, patch.jpeg_quality);
  over(into.radiograph, patch.radiograph);
  over(into.adaptive, patch.adaptive);
  over(into.beam.kvp, patch.beam.kvp);
  over(into.beam.ma, patch.beam.ma);
  over(into.beam.pulse_ms, patch.beam.pulse_ms);
  over(into.beam.al_mm, patch.beam.al_mm);
  over(into.beam.cu_mm, patch.beam.cu_mm);
  over(into.beam.polychromatic, patch.beam.polychromatic);
  over(into.beam.abc, patch.beam.abc);
  over(into.effects.noise, patch.effects.noise);
  over(into.effects.blur_px, patch.effects.blur_px);
  over(into.effects.scatter_spr, patch.effects.scatter_spr);
  over(into.effects.scatter, patch.effects.scatter);
  over(into.effects.grid, patch.effects.grid);
  over(into.effects.collimation, patch.effects.collimation);
  over(into.subtraction, patch.subtraction);
  over(into.devices, patch.devices);
  Respiration& r = into.motion.respiration;
  const Respiration& pr = patch.motion.respiration;
  over(r.on, pr.on);
  over(r.period_s, pr.period_s);
  over(r.amplitude_mm, pr.amplitude_mm);
  over(r.shape, pr.shape);
  over(r.hold, pr.hold);
  over(r.dome_mm, pr.dome_mm);
  over(r.spine_mm, pr.spine_mm);
  Cardiac& c = into.motion.cardiac;
  const Cardiac& pc = patch.motion.cardiac;
  over(c.on, pc.on);
  over(c.rate_bpm, pc.rate_bpm);
  over(c.amplitude_mm, pc.amplitude_mm);
  over(c.centre_mm, pc.centre_mm);
  over(c.radius_mm, pc.radius_mm);
  return into;
}

// ---- Session specs ----
PixelFormat pixel_format_from_string(const std::string& f) {
  if (f == "jpeg") return PixelFormat::jpeg;
  if (f == "png16") return PixelFormat::png16;
  if (f == "raw16") return PixelFormat::raw16;
  if (f == "float32") return PixelFormat::float32;
  throw ProtocolError("format", "must be jpeg, png16, raw16 or float32 (got '" + f + "')");
}

const char* to_string(Subtraction m) {
  return m == Subtraction::dsa ? "dsa" : m == Subtraction::roadmap ? "roadmap" : "off";
}

const char* to_string(StreamMode m) { return m == StreamMode::pedal ? "pedal" : "continuous"; }

SessionSpec parse_session_spec(const std::string& text) {
  const json j = parse_object(text, "a session");
  only_fields(j, {"volume", "pose", "detector", "method", "fps", "format", "stream", "pedal",
                  "record", "jpeg_quality", "radiograph", "adaptive", "beam", "effects",
                  "subtraction", "devices", "motion"});
  if (text.size() > kMaxControlBytes && !j.contains("devices"))
    throw too_large(text.size(), kMaxControlBytes, " (a session with devices: 1 MiB)");
  SessionSpec s;
  s.volume = read_string(j, "volume");
  if (auto p = read_object(j, "pose", pose_fields)) s.pose = *p;
  if (auto d = read_object(j, "detector", detector_fields)) s.detector = *d;
  s.method = read_string(j, "method");
  s.fps = read_number(j, "fps", 1, 60);
  if (auto f = read_string(j, "format")) s.format = pixel_format_from_string(*f);
  if (auto m = read_string(j, "stream")) {
    if (*m == "pedal")
      s.stream = StreamMode::pedal;
    else if (*m == "continuous")
      s.stream = StreamMode::continuous;
    else
      throw ProtocolError("stream", "must be pedal or continuous (got '" + *m + "')");
  }
  s.pedal = read_bool(j, "pedal");
  s.record = read_bool(j, "record");
  s.radiograph = read_bool(j, "radiograph");
  s.adaptive = read_bool(j, "adaptive");
  s.jpeg_quality = read_integer(j, "jpeg_quality", 1, 100);
  if (auto b = read_object(j, "beam", beam_fields)) s.beam = *b;
  if (auto e = read_object(j, "effects", effects_fields)) s.effects = *e;
  if (auto m = read_string(j, "subtraction")) s.subtraction = subtraction_from("subtraction", *m);
  if (j.contains("devices")) s.devices = devices_field(j, "devices");
  if (auto m = read_object(j, "motion", motion_fields)) s.motion = *m;
  return s;
}

std::string to_json(const SessionSpec& s) {
  json j = json::object();
  if (s.volume) j["volume"] = *s.volume;
  json pose = json::object(), det = json::object();
  put_pose(pose, s.pose);
  put_detector(det, s.detector);
  if (!pose.empty()) j["pose"] = pose;
  if (!det.empty()) j["detector"] = det;
  if (s.method) j["method"] = *s.method;
  if (s.fps) j["fps"] = *s.fps;
  if (s.format) j["format"] = to_string(*s.format);
  if (s.stream) j["stream"] = to_string(*s.stream);
  if (s.pedal) j["pedal"] = *s.pedal;
  if (s.record) j["record"] = *s.record;
  if (s.jpeg_quality) j["jpeg_quality"] = *s.jpeg_quality;
  if (s.radiograph) j["radiograph"] = *s.radiograph;
  if (s.adaptive) j["adaptive"] = *s.adaptive;
  json beam = json::object(), effects = json::object();
  put_beam(beam, s.beam);
  put_effects(effects, s.effects);
  if (!beam.empty()) j["beam"] = beam;
  if (!effects.empty()) j["effects"] = effects;
  if (s.subtraction) j["subtraction"] = to_string(*s.subtraction);
  if (s.devices) j["devices"] = devices_json(*s.devices);
  json motion = json::object();
  put_motion(motion, s.motion);
  if (!motion.empty()) j["motion"] = motion;
  return dump(j);
}

// ---- Events ----
Event parse_event(const std::string& text) {
  json j;
  try {
    j = json::parse(text);
  } catch (const json::exception& e) {
    throw ProtocolError("", std::string("malformed JSON event: ") + e.what());
  }
  if (!j.is_object() || !j.contains("type") || !j["type"].is_string())
    throw ProtocolError("type", "an event must be a JSON object with a string type");
  Event e;
  e.type = j["type"].get<std::string>();
  if (j.contains("seq") && j["seq"].is_number_unsigned()) e.seq = j["seq"].get<std::uint64_t>();
  auto str = [&](const char* k) {
    return j.contains(k) && j[k].is_string() ? j[k].get<std::string>() : std::string();
  };
  e.code = str("code");
  e.field = str("field");
  e.message = str("message");
  e.json = text;
  return e;
}

std::string ack_event(std::uint64_t seq, const std::string& applied) {
  return dump(json{{"type", "ack"}, {"seq", seq}, {"applied", applied}});
}

std::string error_event(std::optional<std::uint64_t> seq, const std::string& code,
                        const std::string& field, const std::string& message) {
  json j = {{"type", "error"}, {"code", code}, {"field", field}, {"message", message}};
  if (seq) j["seq"] = *seq;
  return dump(j);
}

std::string closing_event(const std::string& reason) {
  return dump(json{{"type", "closing"}, {"message", reason}});
}

std::string tips_event(std::uint64_t frame, std::uint64_t seq, const std::vector<TipPixel>& tips) {
  json t = json::array();
  for (const TipPixel& p : tips) t.push_back({{"id", p.id}, {"px", p.px}});
  return dump(json{{"type", "tips"}, {"frame", frame}, {"seq", seq}, {"tips", t}});
}

std::string motion_event(std::uint64_t frame, std::uint64_t seq, const MotionSignals& m) {
  json j{{"type", "motion"}, {"frame", frame}, {"seq", seq}, {"t_us", m.t_us}};
  if (m.breathing_phase)
    j["breathing"] = {
        {"phase", *m.breathing_phase}, {"signal", *m.breathing_signal}, {"hold", m.hold}};
  if (m.cardiac_phase)
    j["cardiac"] = {
        {"phase", *m.cardiac_phase}, {"signal", *m.cardiac_signal}, {"r_waves_us", m.r_waves_us}};
  return dump(j);
}

// ---- Devices ----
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

void check_device_points(const std::vector<DevicePoint>& p, double r, const std::string& field) {
  const std::size_t n = p.size();
  if (n < 2 || n > kMaxDevicePoints)
    throw ProtocolError(field, "has " + std::to_string(n) + " points: 2 to " +
                                   std::to_string(kMaxDevicePoints) + " are allowed");
  for (std::size_t k = 0; k < n; ++k)
    for (double v : p[k])
      if (!std::isfinite(v) || std::abs(v) > kMaxDeviceCoordinateMm)
        throw ProtocolError(at(field, k), "must be finite numbers within +-" +
                                              mm(kMaxDeviceCoordinateMm) + " (LPS)");
  // Segment vectors and lengths, then each joint's tan(a/2) = |d0 x d1| / (|d0||d1| + d0.d1).
  std::vector<std::array<double, 3>> d(n - 1);
  std::vector<double> len(n - 1), tan_half(n, 0.0);
  for (std::size_t k = 0; k + 1 < n; ++k) {
    for (int c = 0; c < 3; ++c) d[k][c] = p[k + 1][c] - p[k][c];
    len[k] = std::sqrt(d[k][0] * d[k][0] + d[k][1] * d[k][1] + d[k][2] * d[k][2]);
    if (!(len[k] >= kMinDeviceSegmentMm))
      throw ProtocolError(at(field, k + 1), "lies within " + mm(kMinDeviceSegmentMm) + " of " +
                                                at(field, k) + ": a zero-length segment");
  }
  for (std::size_t k = 1; k + 1 < n; ++k) {
    const auto &a = d[k - 1], &b = d[k];
    const double dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2], ll = len[k - 1] * len[k];
    const double cx = a[1] * b[2] - a[2] * b[1], cy = a[2] * b[0] - a[0] * b[2],
                 cz = a[0] * b[1] - a[1] * b[0];
    const double cross = std::sqrt(cx * cx + cy * cy + cz * cz);
    if (dot < -1e-9 * ll) {
      char m[96];
      std::snprintf(m, sizeof m, "turns by %.1f degrees: at most 90 at a joint",
                    std::atan2(cross, dot) * 180 / 3.14159265358979323846);
      throw ProtocolError(at(field, k), m);
    }
    tan_half[k] = cross / (ll + dot);
  }
  for (std::size_t k = 0; k + 1 < n; ++k) {
    const double need = r * (tan_half[k] + tan_half[k + 1]);
    if (need > len[k] * (1 + 1e-9))
      throw ProtocolError(at(field, k + 1),
                          "the segment from " + at(field, k) + " is " + mm(len[k]) +
                              ", shorter than its bends need for a tube of radius " + mm(r) +
                              " (r (tan(a0/2) + tan(a1/2)) = " + mm(need) + ")");
  }
}

namespace {

// ---- Frame headers ----
struct Writer {
  std::vector<std::uint8_t>& out;
  template <class T>
  void put(T v) {  // little-endian whatever the host
    std::uint8_t b[sizeof(T)];
    std::memcpy(b, &v, sizeof(T));
    if constexpr (std::endian::native == std::endian::big) std::reverse(b, b + sizeof(T));
    out.insert(out.end(), b, b + sizeof(T));
  }
};

struct Reader {
  const std::uint8_t* p;
  template <class T>
  T get() {
    std::uint8_t b[sizeof(T)];
    std::memcpy(b, p, sizeof(T));
    if constexpr (std::endian::native == std::endian::big) std::reverse(b, b + sizeof(T));
    p += sizeof(T);
    T v;
    std::memcpy(&v, b, sizeof(T));
    return v;
  }
};

}  // namespace

std::vector<std::uint8_t> encode(const FrameHeader& h) {
  std::vector<std::uint8_t> out;
  out.reserve(FrameHeader::kSize);
  out.insert(out.end(), FrameHeader::kMagic.begin(), FrameHeader::kMagic.end());
  Writer w{out};
  w.put(h.version);
  w.put(std::uint16_t(h.format));
  w.put(h.frame);
  w.put(h.capture_us);
  w.put(h.last_seq);
  w.put(h.render_us);
  w.put(h.encode_us);
  w.put(h.width);
  w.put(h.height);
  w.put(h.payload_bytes);
  w.put(std::uint32_t(0));  // reserved
  for (double m : h.projection) w.put(m);
  return out;
}

FrameHeader decode_frame_header(const std::uint8_t* data, std::size_t size) {
  if (size < FrameHeader::kSize)
    throw ProtocolError("", "frame of " + std::to_string(size) + " bytes is shorter than its " +
                                std::to_string(FrameHeader::kSize) + "-byte header");
  if (std::memcmp(data, FrameHeader::kMagic.data(), 4) != 0)
    throw ProtocolError("magic", "not a Fluoro frame");
  Reader r{data + 4};
  FrameHeader h;
  h.version = r.get<std::uint16_t>();
  if (h.version != kVersion)
    throw ProtocolError("version", "protocol version " + std::to_string(h.version) + " is not " +
                                       std::to_string(kVersion));
  const auto f = r.get<std::uint16_t>();
  if (f < 1 || f > 4) throw ProtocolError("format", "unknown pixel format " + std::to_string(f));
  h.format = PixelFormat(f);
  h.frame = r.get<std::uint64_t>();
  h.capture_us = r.get<std::uint64_t>();
  h.last_seq = r.get<std::uint64_t>();
  h.render_us = r.get<std::uint32_t>();
  h.encode_us = r.get<std::uint32_t>();
  h.width = r.get<std::uint32_t>();
  h.height = r.get<std::uint32_t>();
  h.payload_bytes = r.get<std::uint32_t>();
  r.get<std::uint32_t>();
  for (double& m : h.projection) m = r.get<double>();
  if (size - FrameHeader::kSize != h.payload_bytes)
    throw ProtocolError("payload_bytes", "header says " + std::to_string(h.payload_bytes) +
                                             " bytes, frame holds " +
                                             std::to_string(size - FrameHeader::kSize));
  return h;
}

// ---- Point updates ----
namespace {
constexpr std::array<char, 4> kPointsMagic = {'F', 'L', 'D', 'P'};
constexpr std::size_t kPointsHeader = 20;
std::size_t points_offset(std::size_t id_bytes) { return (kPointsHeader + id_bytes + 3) / 4 * 4; }
}  // namespace

Control parse_device_points(const std::uint8_t* data, std::size_t size) {
  if (size < kPointsHeader)
    throw ProtocolError("", "a binary message of " + std::to_string(size) +
                                " bytes is shorter than the 20-byte FLDP header");
  if (std::memcmp(data, kPointsMagic.data(), 4) != 0)
    throw ProtocolError("magic", "binary messages are FLDP point updates only");
  Reader r{data + 4};
  const auto version = r.get<std::uint16_t>();
  if (version != 1)
    throw ProtocolError("version", "FLDP version " + std::to_string(version) + " is not 1");
  const auto n = r.get<std::uint8_t>();
  const auto reserved = r.get<std::uint8_t>();
  Control c;
  c.seq = r.get<std::uint64_t>();
  const auto k = r.get<std::uint32_t>();
  if (n < 1 || n > kMaxDeviceIdBytes)
    throw ProtocolError("id", "an id of " + std::to_string(n) + " bytes: 1 to " +
                                  std::to_string(kMaxDeviceIdBytes) + " are allowed");
  if (reserved != 0) throw ProtocolError("reserved", "must be 0");
  if (k < 2 || k > kMaxDevicePoints)
    throw ProtocolError("count", std::to_string(k) + " points: 2 to " +
                                     std::to_string(kMaxDevicePoints) + " are allowed");
  if (size < kPointsHeader + n)
    throw ProtocolError("id", "its " + std::to_string(n) + " bytes run past the message's end");
  const std::size_t from = points_offset(n), want = from + std::size_t(12) * k;
  if (size != want)
    throw ProtocolError("count", std::to_string(k) + " points with a " + std::to_string(n) +
                                     "-byte id make " + std::to_string(want) +
                                     " bytes; the message has " + std::to_string(size));
  DevicePoints p;
  p.id.assign(reinterpret_cast<const char*>(data + kPointsHeader), n);
  check_device_id(p.id, "id");
  for (std::size_t b = kPointsHeader + n; b < from; ++b)
    if (data[b] != 0) throw ProtocolError("id", "the padding after the id must be zeros");
  p.points.resize(k);
  Reader pr{data + from};
  for (auto& q : p.points)
    for (double& v : q) v = pr.get<float>();
  check_device_points(p.points, 0, "points");  // the bend rule: against the device (server)
  c.body = std::move(p);
  return c;
}

std::vector<std::uint8_t> encode_device_points(std::uint64_t seq, const DevicePoints& p) {
  std::vector<std::uint8_t> out(kPointsMagic.begin(), kPointsMagic.end());
  out.reserve(points_offset(p.id.size()) + 12 * p.points.size());
  Writer w{out};
  w.put(std::uint16_t(1));
  w.put(std::uint8_t(p.id.size()));
  w.put(std::uint8_t(0));
  w.put(seq);
  w.put(std::uint32_t(p.points.size()));
  out.insert(out.end(), p.id.begin(), p.id.end());
  out.resize(points_offset(p.id.size()), 0);
  for (const auto& q : p.points)
    for (double v : q) w.put(float(v));
  return out;
}

}  // namespace fluoro::protocol

namespace fluoro::protocol {

// ---- Printable text ----
std::string printable(std::string_view raw, std::size_t max_bytes) {
  std::string out;
  std::size_t i = 0;
  while (i < raw.size() && out.size() < max_bytes) {
    const auto c = static_cast<unsigned char>(raw[i]);
    // The length of a well-formed UTF-8 sequence starting here (0: not one).
    std::size_t n = c < 0x80                        ? 1
                    : (c >> 5) == 0x6 && c >= 0xC2  ? 2
                    : (c >> 4) == 0xE               ? 3
                    : (c >> 3) == 0x1E && c <= 0xF4 ? 4
                                                    : 0;
    for (std::size_t k = 1; k < n; ++k)
      if (i + k >= raw.size() || (static_cast<unsigned char>(raw[i + k]) & 0xC0) != 0x80) n = 0;
    if (n == 3) {  // no overlong forms, no surrogates
      const auto d = static_cast<unsigned char>(raw[i + 1]);
      if ((c == 0xE0 && d < 0xA0) || (c == 0xED && d >= 0xA0)) n = 0;
    } else if (n == 4) {
      const auto d = static_cast<unsigned char>(raw[i + 1]);
      if ((c == 0xF0 && d < 0x90) || (c == 0xF4 && d >= 0x90)) n = 0;
    }
    if (n == 1 && (c < 0x20 || c == 0x7F)) n = 0;  // control bytes would garble a log line
    if (n == 0) {
      out += '?';
      ++i;
    } else {
      out.append(raw.substr(i, n));
      i += n;
    }
  }
  if (i < raw.size()) out += "...";
  return out;
}

}  // namespace fluoro::protocol
