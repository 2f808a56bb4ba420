// Sections:
//   Field readers ...... (pose_fields and the other *_fields, subtraction_from)
//   Field writers ...... (put_opt, put_pose, put_detector, put_injection, put_beam, put_effects)
//   Message table ...... per control type (Message, kMessages, message_for, parse_object)
//   Control messages ... (ProtocolError, parse_control, to_json(Control), as_spec, merged)
//   Session specs ...... (pixel_format_from_string, parse_session_spec, to_json(SessionSpec))
//   Events ............. JSON events (parse_event, ack_event, error_event, closing_event)
//   Frame headers ...... binary, little-endian (Writer, Reader, encode, decode_frame_header)
//   Printable text ..... safe UTF-8 for logs and errors (printable)
#include "fluoro/protocol/messages.h"

#include <algorithm>
#include <bit>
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

Injection injection_fields(const json& j) {
  only_fields(j, {"label", "tip_mm", "rate_ml_s", "duration_s", "concentration_mg_ml"});
  Injection in;
  auto label = read_integer(j, "label", 1, 255);
  in.tip_mm = read_numbers<3>(j, "tip_mm", -5000, 5000, "the catheter tip, LPS mm");
  if (!label && !in.tip_mm) throw ProtocolError("label", "missing: give label, tip_mm or both");
  in.label = label.value_or(0);
  in.rate_ml_s = required(read_number(j, "rate_ml_s", 0, 50, true), "rate_ml_s");
  in.duration_s = required(read_number(j, "duration_s", 0, 60, true), "duration_s");
  in.concentration_mg_ml = read_number(j, "concentration_mg_ml", 0, 400, true).value_or(300);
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
  only_fields(j, {"noise", "blur_px", "scatter_spr", "collimation"});
  Effects e;
  e.noise = read_bool(j, "noise");
  e.blur_px = read_number(j, "blur_px", 0, 10);
  e.scatter_spr = read_number(j, "scatter_spr", 0, 10);
  e.collimation =
      read_numbers<4>(j, "collimation", 0, 0.45, "left, right, top, bottom shares of the detector");
  return e;
}

Subtraction subtraction_from(const char* key, const std::string& m) {
  if (m == "off") return Subtraction::off;
  if (m == "dsa") return Subtraction::dsa;
  if (m == "roadmap") return Subtraction::roadmap;
  throw ProtocolError(key, "must be off, dsa or roadmap (got '" + m + "')");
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
  put_opt(j, "collimation", e.collimation);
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
};

template <class... M>
std::variant<typename M::Type...> variant_of(const std::tuple<M...>&);
static_assert(std::is_same_v<decltype(variant_of(kMessages)), Body>,
              "kMessages lists each Body alternative once, in Body's order");

template <class T>
constexpr const Message<T>& message_for(const T&) {
  return std::get<Message<T>>(kMessages);
}

json parse_object(const std::string& text, const char* what) {
  if (text.size() > kMaxControlBytes)
    throw ProtocolError("", "message of " + std::to_string(text.size()) + " bytes exceeds the " +
                                std::to_string(kMaxControlBytes) + "-byte limit");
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
      [&](const auto&... m) { return ((type == m.name && (c.body = m.read(j), true)) || ...); },
      kMessages);
  if (!known) throw ProtocolError("type", "unknown message type '" + type + "'");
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
  over(into.effects.collimation, patch.effects.collimation);
  over(into.subtraction, patch.subtraction);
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
                  "jpeg_quality", "radiograph", "adaptive", "beam", "effects", "subtraction"});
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
  s.radiograph = read_bool(j, "radiograph");
  s.adaptive = read_bool(j, "adaptive");
  s.jpeg_quality = read_integer(j, "jpeg_quality", 1, 100);
  if (auto b = read_object(j, "beam", beam_fields)) s.beam = *b;
  if (auto e = read_object(j, "effects", effects_fields)) s.effects = *e;
  if (auto m = read_string(j, "subtraction")) s.subtraction = subtraction_from("subtraction", *m);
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
  if (s.jpeg_quality) j["jpeg_quality"] = *s.jpeg_quality;
  if (s.radiograph) j["radiograph"] = *s.radiograph;
  if (s.adaptive) j["adaptive"] = *s.adaptive;
  json beam = json::object(), effects = json::object();
  put_beam(beam, s.beam);
  put_effects(effects, s.effects);
  if (!beam.empty()) j["beam"] = beam;
  if (!effects.empty()) j["effects"] = effects;
  if (s.subtraction) j["subtraction"] = to_string(*s.subtraction);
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
