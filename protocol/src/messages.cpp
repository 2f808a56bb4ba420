// Control messages and events (docs/PROTOCOL.md): one table of every control message type, the
// parser that validates a whole message, and the JSON events the server sends. The settings
// groups (settings.cpp), devices (devices.cpp) and the binary messages (binary.cpp) are the
// protocol's other files.
//
// Sections:
//   Injections ......... the inject message's fields (injection_fields, put_injection)
//   Message table ...... per control type (Message, kMessages, message_for, parse_object)
//   Control messages ... (ProtocolError, parse_control, to_json(Control), as_spec)
//   Events ............. JSON events (parse_event, ack_event, error_event, closing_event)
//   Printable text ..... safe UTF-8 for logs and errors (printable)
#include "fluoro/protocol/messages.h"

#include <tuple>
#include <type_traits>

#include "fluoro/protocol/fields.h"
#include "fluoro/protocol/json_text.h"
#include "wire.h"

namespace fluoro::protocol {
namespace {

using nlohmann::json;
using namespace wire;

// ---- Injections ----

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

// An optional field goes into the JSON only when it is set.
template <class T>
void put_opt(json& j, const char* key, const std::optional<T>& v) {
  if (v) j[key] = *v;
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
    Message<Pose>{"pose", read_pose, [](json& j, const Pose& b) { write_pose(j, b); },
                  [](SessionSpec& s, const Pose& b) { s.pose = b; }},
    Message<DetectorSetting>{"detector", read_detector,
                             [](json& j, const DetectorSetting& b) { write_detector(j, b); },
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
    Message<BeamSetting>{"beam", read_beam, [](json& j, const BeamSetting& b) { write_beam(j, b); },
                         [](SessionSpec& s, const BeamSetting& b) { s.beam = b; }},
    Message<Effects>{"effects", read_effects,
                     [](json& j, const Effects& b) { write_effects(j, b); },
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
    Message<Keyframe>{"keyframe",
                      [](const json& j) {
                        only_fields(j, {});
                        return Keyframe{};
                      },
                      [](json&, const Keyframe&) {}, nullptr},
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
    Message<MotionSetting>{"motion", read_motion,
                           [](json& j, const MotionSetting& b) { write_motion(j, b); },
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

}  // namespace

ProtocolError wire::too_large(std::size_t size, std::size_t limit, const char* which) {
  return ProtocolError("", "message of " + std::to_string(size) + " bytes exceeds the " +
                               std::to_string(limit) + "-byte limit" + which);
}

json wire::parse_object(const std::string& text, const char* what) {
  if (text.size() > kMaxDeviceControlBytes)
    throw too_large(text.size(), kMaxDeviceControlBytes, "");
  return parse_json_object(text, what);
}

// ---- Control messages ----
ProtocolError::ProtocolError(std::string field, std::string reason)
    : std::invalid_argument(field.empty() ? reason : field + ": " + reason),
      field_(std::move(field)),
      reason_(std::move(reason)) {}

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