#include "fluoro/protocol/messages.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <initializer_list>

#include "fluoro/protocol/json_text.h"

namespace fluoro::protocol {
namespace {

using nlohmann::json;

void only(const json& j, std::initializer_list<const char*> allowed) {
  for (auto it = j.begin(); it != j.end(); ++it) {
    bool ok = false;
    for (const char* a : allowed) ok = ok || it.key() == a;
    if (!ok) throw ProtocolError(it.key(), "unknown field");
  }
}

std::optional<double> number(const json& j, const char* key, double lo, double hi,
                             bool lo_open = false) {
  auto it = j.find(key);
  if (it == j.end()) return std::nullopt;
  if (!it->is_number()) throw ProtocolError(key, "must be a number");
  const double v = it->get<double>();
  if (!std::isfinite(v)) throw ProtocolError(key, "must be finite");
  if ((lo_open ? v <= lo : v < lo) || v > hi)
    throw ProtocolError(key, "out of range (" + std::string(lo_open ? "(" : "[") +
                                 std::to_string(lo) + ", " + std::to_string(hi) + "])");
  return v;
}

double required(const json& j, const char* key, double lo, double hi, bool lo_open = false) {
  auto v = number(j, key, lo, hi, lo_open);
  if (!v) throw ProtocolError(key, "missing");
  return *v;
}

std::optional<int> integer(const json& j, const char* key, int lo, int hi) {
  auto it = j.find(key);
  if (it == j.end()) return std::nullopt;
  if (!it->is_number_integer()) throw ProtocolError(key, "must be a whole number");
  const auto v = it->get<long long>();
  if (v < lo || v > hi)
    throw ProtocolError(key,
                        "out of range [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
  return int(v);
}

Pose pose_fields(const json& j) {
  Pose p;
  p.primary_deg = number(j, "primary_deg", -180, 180);
  p.secondary_deg = number(j, "secondary_deg", -90, 90);
  p.sid_mm = number(j, "sid_mm", 0, 5000, true);
  p.sod_mm = number(j, "sod_mm", 0, 5000, true);
  if (p.sid_mm && p.sod_mm && *p.sod_mm >= *p.sid_mm)
    throw ProtocolError("sod_mm", "must be smaller than sid_mm");
  if (auto it = j.find("table_mm"); it != j.end()) {
    if (!it->is_array() || it->size() != 3)
      throw ProtocolError("table_mm", "must be an array of 3 numbers (LPS mm)");
    std::array<double, 3> v{};
    for (int k = 0; k < 3; ++k) {
      const json& e = (*it)[k];
      if (!e.is_number() || !std::isfinite(e.get<double>()) || std::abs(e.get<double>()) > 2000)
        throw ProtocolError("table_mm[" + std::to_string(k) + "]",
                            "must be a finite number within +-2000 mm");
      v[k] = e.get<double>();
    }
    p.table_mm = v;
  }
  return p;
}

DetectorSetting detector_fields(const json& j) {
  DetectorSetting d;
  d.width_mm = number(j, "width_mm", 0, 2000, true);
  d.height_mm = number(j, "height_mm", 0, 2000, true);
  d.cols = integer(j, "cols", 1, 8192);
  d.rows = integer(j, "rows", 1, 8192);
  return d;
}

std::optional<bool> boolean(const json& j, const char* key) {
  auto it = j.find(key);
  if (it == j.end()) return std::nullopt;
  if (!it->is_boolean()) throw ProtocolError(key, "must be true or false");
  return it->get<bool>();
}

template <std::size_t N>
std::optional<std::array<double, N>> numbers(const json& j, const char* key, double lo, double hi,
                                             const char* what) {
  auto it = j.find(key);
  if (it == j.end()) return std::nullopt;
  if (!it->is_array() || it->size() != N)
    throw ProtocolError(key,
                        "must be an array of " + std::to_string(N) + " numbers (" + what + ")");
  std::array<double, N> v{};
  for (std::size_t k = 0; k < N; ++k) {
    const json& e = (*it)[k];
    if (!e.is_number() || !std::isfinite(e.get<double>()) || e.get<double>() < lo ||
        e.get<double>() > hi)
      throw ProtocolError(std::string(key) + "[" + std::to_string(k) + "]",
                          "must be a finite number within [" + std::to_string(lo) + ", " +
                              std::to_string(hi) + "]");
    v[k] = e.get<double>();
  }
  return v;
}

BeamSetting beam_fields(const json& j) {
  only(j, {"kvp", "ma", "pulse_ms", "al_mm", "cu_mm", "polychromatic", "abc"});
  BeamSetting b;
  b.kvp = number(j, "kvp", 40, 150);
  b.ma = number(j, "ma", 0, 1000, true);
  b.pulse_ms = number(j, "pulse_ms", 0, 100, true);
  b.al_mm = number(j, "al_mm", 0, 20);
  b.cu_mm = number(j, "cu_mm", 0, 2);
  b.polychromatic = boolean(j, "polychromatic");
  b.abc = boolean(j, "abc");
  return b;
}

Effects effects_fields(const json& j) {
  only(j, {"noise", "blur_px", "scatter_spr", "collimation"});
  Effects e;
  e.noise = boolean(j, "noise");
  e.blur_px = number(j, "blur_px", 0, 10);
  e.scatter_spr = number(j, "scatter_spr", 0, 10);
  e.collimation =
      numbers<4>(j, "collimation", 0, 0.45, "left, right, top, bottom shares of the detector");
  return e;
}

Subtraction subtraction_from(const json& j, const char* key) {
  auto it = j.find(key);
  if (it == j.end()) throw ProtocolError(key, "missing");
  if (!it->is_string()) throw ProtocolError(key, "must be a string");
  const std::string m = it->get<std::string>();
  if (m == "off") return Subtraction::off;
  if (m == "dsa") return Subtraction::dsa;
  if (m == "roadmap") return Subtraction::roadmap;
  throw ProtocolError(key, "must be off, dsa or roadmap (got '" + m + "')");
}

// An optional field goes into the JSON only when it is set.
template <class T>
void put_opt(json& j, const char* key, const std::optional<T>& v) {
  if (v) j[key] = *v;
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

json parse_object(const std::string& text, const char* what) {
  if (text.size() > kMaxControlBytes)
    throw ProtocolError("", "message of " + std::to_string(text.size()) + " bytes exceeds the " +
                                std::to_string(kMaxControlBytes) + "-byte limit");
  json j;
  try {
    j = json::parse(text);
  } catch (const json::exception& e) {  // syntax errors, and numbers beyond double (1e999)
    throw ProtocolError("", std::string("malformed JSON: ") + e.what());
  }
  if (!j.is_object()) throw ProtocolError("", std::string(what) + " must be a JSON object");
  return j;
}

std::string string_field(const json& j, const char* key) {
  auto it = j.find(key);
  if (!it->is_string()) throw ProtocolError(key, "must be a string");
  return it->get<std::string>();
}

// Runs f on the object j[key], prefixing the field of any error with "key.".
template <class F>
auto nested(const json& j, const char* key, F f) {
  const json& o = j.at(key);
  if (!o.is_object()) throw ProtocolError(key, "must be a JSON object");
  try {
    return f(o);
  } catch (const ProtocolError& e) {
    throw ProtocolError(std::string(key) + "." + e.field(), e.reason());
  }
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

}  // namespace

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
  static constexpr const char* names[] = {"pose",        "detector", "pedal", "inject",
                                          "frame_rate",  "format",   "beam",  "effects",
                                          "subtraction", "mask"};
  static_assert(std::size(names) == std::variant_size_v<Body>);
  return names[b.index()];
}

Control parse_control(const std::string& text) {
  const json j = parse_object(text, "a control message");
  auto t = j.find("type");
  if (t == j.end()) throw ProtocolError("type", "missing");
  if (!t->is_string()) throw ProtocolError("type", "must be a string");
  auto s = j.find("seq");
  if (s == j.end()) throw ProtocolError("seq", "missing");
  if (!s->is_number_unsigned()) throw ProtocolError("seq", "must be a non-negative whole number");
  Control c;
  c.seq = s->get<std::uint64_t>();
  const std::string type = t->get<std::string>();
  if (type == "pose") {
    only(j, {"type", "seq", "primary_deg", "secondary_deg", "sid_mm", "sod_mm", "table_mm"});
    c.body = pose_fields(j);
  } else if (type == "detector") {
    only(j, {"type", "seq", "width_mm", "height_mm", "cols", "rows"});
    c.body = detector_fields(j);
  } else if (type == "pedal") {
    only(j, {"type", "seq", "on"});
    auto it = j.find("on");
    if (it == j.end()) throw ProtocolError("on", "missing");
    if (!it->is_boolean()) throw ProtocolError("on", "must be true or false");
    c.body = Pedal{it->get<bool>()};
  } else if (type == "inject") {
    only(j, {"type", "seq", "label", "tip_mm", "rate_ml_s", "duration_s", "concentration_mg_ml"});
    Injection in;
    auto label = integer(j, "label", 1, 255);
    in.tip_mm = numbers<3>(j, "tip_mm", -5000, 5000, "the catheter tip, LPS mm");
    if (!label && !in.tip_mm) throw ProtocolError("label", "missing: give label, tip_mm or both");
    in.label = label.value_or(0);
    in.rate_ml_s = required(j, "rate_ml_s", 0, 50, true);
    in.duration_s = required(j, "duration_s", 0, 60, true);
    in.concentration_mg_ml = number(j, "concentration_mg_ml", 0, 400, true).value_or(300);
    c.body = in;
  } else if (type == "frame_rate") {
    only(j, {"type", "seq", "fps"});
    c.body = FrameRate{required(j, "fps", 1, 60)};
  } else if (type == "beam") {
    json body = j;
    body.erase("type");
    body.erase("seq");
    c.body = beam_fields(body);
  } else if (type == "effects") {
    json body = j;
    body.erase("type");
    body.erase("seq");
    c.body = effects_fields(body);
  } else if (type == "subtraction") {
    only(j, {"type", "seq", "mode"});
    c.body = SubtractionSetting{subtraction_from(j, "mode")};
  } else if (type == "mask") {
    only(j, {"type", "seq"});
    c.body = Mask{};
  } else if (type == "format") {
    only(j, {"type", "seq", "format"});
    auto it = j.find("format");
    if (it == j.end()) throw ProtocolError("format", "missing");
    if (!it->is_string()) throw ProtocolError("format", "must be a string");
    c.body = Format{pixel_format_from_string(it->get<std::string>())};
  } else {
    throw ProtocolError("type", "unknown message type '" + type + "'");
  }
  return c;
}

std::string to_json(const Control& c) {
  json j = {{"type", type_name(c.body)}, {"seq", c.seq}};
  std::visit(
      [&](const auto& b) {
        using T = std::decay_t<decltype(b)>;
        if constexpr (std::is_same_v<T, Pose>) {
          put_pose(j, b);
        } else if constexpr (std::is_same_v<T, DetectorSetting>) {
          put_detector(j, b);
        } else if constexpr (std::is_same_v<T, Pedal>) {
          j["on"] = b.on;
        } else if constexpr (std::is_same_v<T, Injection>) {
          j["label"] = b.label;
          j["rate_ml_s"] = b.rate_ml_s;
          j["duration_s"] = b.duration_s;
          j["concentration_mg_ml"] = b.concentration_mg_ml;
          if (b.tip_mm) j["tip_mm"] = *b.tip_mm;
          if (!b.label) j.erase("label");
        } else if constexpr (std::is_same_v<T, FrameRate>) {
          j["fps"] = b.fps;
        } else if constexpr (std::is_same_v<T, Format>) {
          j["format"] = to_string(b.format);
        } else if constexpr (std::is_same_v<T, BeamSetting>) {
          put_beam(j, b);
        } else if constexpr (std::is_same_v<T, Effects>) {
          put_effects(j, b);
        } else if constexpr (std::is_same_v<T, SubtractionSetting>) {
          j["mode"] = to_string(b.mode);
        }
      },
      c.body);
  return dump(j);
}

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
  only(j, {"volume", "pose", "detector", "method", "fps", "format", "stream", "pedal",
           "jpeg_quality", "radiograph", "adaptive", "beam", "effects", "subtraction"});
  SessionSpec s;
  if (j.contains("volume")) s.volume = string_field(j, "volume");
  if (j.contains("pose"))
    s.pose = nested(j, "pose", [](const json& o) {
      only(o, {"primary_deg", "secondary_deg", "sid_mm", "sod_mm", "table_mm"});
      return pose_fields(o);
    });
  if (j.contains("detector"))
    s.detector = nested(j, "detector", [](const json& o) {
      only(o, {"width_mm", "height_mm", "cols", "rows"});
      return detector_fields(o);
    });
  if (j.contains("method")) s.method = string_field(j, "method");
  s.fps = number(j, "fps", 1, 60);
  if (j.contains("format")) s.format = pixel_format_from_string(string_field(j, "format"));
  if (j.contains("stream")) {
    const std::string m = string_field(j, "stream");
    if (m == "pedal")
      s.stream = StreamMode::pedal;
    else if (m == "continuous")
      s.stream = StreamMode::continuous;
    else
      throw ProtocolError("stream", "must be pedal or continuous (got '" + m + "')");
  }
  for (auto [key, out] : {std::pair{"pedal", &s.pedal}, std::pair{"radiograph", &s.radiograph},
                          std::pair{"adaptive", &s.adaptive}}) {
    if (auto it = j.find(key); it != j.end()) {
      if (!it->is_boolean()) throw ProtocolError(key, "must be true or false");
      *out = it->get<bool>();
    }
  }
  s.jpeg_quality = integer(j, "jpeg_quality", 1, 100);
  if (j.contains("beam")) s.beam = nested(j, "beam", beam_fields);
  if (j.contains("effects")) s.effects = nested(j, "effects", effects_fields);
  if (j.contains("subtraction")) s.subtraction = subtraction_from(j, "subtraction");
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
