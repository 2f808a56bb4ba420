// A session's settings on the wire: each group read, written and merged from its one list of
// fields (fluoro/protocol/settings.h), and the session spec made of the groups.
#include "fluoro/protocol/settings.h"

#include <string_view>
#include <vector>

#include "fluoro/protocol/fields.h"
#include "fluoro/protocol/json_text.h"
#include "wire.h"

namespace fluoro::protocol {
namespace {

using nlohmann::json;

template <class E, std::size_t N>
E choose(const rule::Choice<E, N>& c, const char* key, const std::string& name) {
  std::string list;
  for (std::size_t k = 0; k < N; ++k) {
    if (name == c.names[k].second) return c.names[k].first;
    list += std::string(k == 0 ? "" : k + 1 == N ? " or " : ", ") + c.names[k].second;
  }
  throw ProtocolError(key, "must be " + list + " (got '" + printable(name) + "')");
}

template <class E, std::size_t N>
const char* name_of(const rule::Choice<E, N>& c, E v) {
  for (const auto& [e, name] : c.names)
    if (e == v) return name;
  return "?";
}

// Each field of a group from j[name], by its rule.
struct Reading {
  const json& j;
  void operator()(const char* k, const rule::Number& r, std::optional<double>& v) const {
    v = read_number(j, k, r.lo, r.hi, r.lo_open);
  }
  void operator()(const char* k, const rule::Integer& r, std::optional<int>& v) const {
    v = read_integer(j, k, r.lo, r.hi);
  }
  void operator()(const char* k, rule::Flag, std::optional<bool>& v) const { v = read_bool(j, k); }
  template <std::size_t N>
  void operator()(const char* k, const rule::Numbers<N>& r,
                  std::optional<std::array<double, N>>& v) const {
    v = read_numbers<N>(j, k, r.lo, r.hi, r.what, r.reason);
  }
  void operator()(const char* k, rule::Seed, std::optional<std::uint64_t>& v) const {
    auto it = j.find(k);
    if (it == j.end()) return;
    if (!it->is_number_unsigned() || it->get<std::uint64_t>() > rule::kMaxSeed)
      throw ProtocolError(k, "must be a whole number in [0, 2^53 - 1]");
    v = it->get<std::uint64_t>();
  }
  void operator()(const char* k, rule::Name, std::optional<std::string>& v) const {
    v = read_string(j, k);
  }
  template <class E, std::size_t N>
  void operator()(const char* k, const rule::Choice<E, N>& c, std::optional<E>& v) const {
    if (auto s = read_string(j, k)) v = choose(c, k, *s);
  }
};

// Each field that is set into j[name]; with nulls, each unset one as null.
struct Writing {
  json& j;
  bool nulls;
  template <class R, class T>
  void operator()(const char* k, const R& r, const std::optional<T>& v) const {
    if (v)
      j[k] = wire(r, *v);
    else if (nulls)
      j[k] = nullptr;
  }
  template <class R, class T>
  static json wire(const R&, const T& v) {
    return v;
  }
  template <class E, std::size_t N>
  static json wire(const rule::Choice<E, N>& c, E v) {
    return name_of(c, v);
  }
};

struct Names {
  std::vector<std::string_view>& out;
  template <class R, class T>
  void operator()(const char* k, const R&, const T&) const {
    out.emplace_back(k);
  }
};

// A group read from j: unknown fields refused, then each field by its list.
template <class G, class List>
G read_group(const json& j, List list) {
  G g;
  std::vector<std::string_view> names;
  list(Names{names}, g);
  only_fields_of(j, names);
  list(Reading{j}, g);
  return g;
}

// A group written into j[key] (left out when nothing of it is set).
template <class G, class List>
void write_group(json& j, const char* key, const G& g, bool nulls, List list) {
  json o = json::object();
  list(Writing{o, nulls}, g);
  if (!o.empty()) j[key] = o;
}

struct Over {  // a patch's set fields over a spec's
  template <class R, class T>
  void operator()(const char*, const R&, T& into, const T& from) const {
    if (from) into = from;
  }
};

}  // namespace

namespace wire {

Pose read_pose(const json& j) {
  Pose p = read_group<Pose>(j, pose_fields);
  if (p.sid_mm && p.sod_mm && *p.sod_mm >= *p.sid_mm)
    throw ProtocolError("sod_mm", "must be smaller than sid_mm");
  return p;
}
DetectorSetting read_detector(const json& j) {
  return read_group<DetectorSetting>(j, detector_fields);
}
BeamSetting read_beam(const json& j) { return read_group<BeamSetting>(j, beam_fields); }
Effects read_effects(const json& j) { return read_group<Effects>(j, effects_fields); }
MotionSetting read_motion(const json& j) {
  only_fields(j, {"respiration", "cardiac"});
  MotionSetting m;
  if (auto r = read_object(j, "respiration", [](const json& o) {
        return read_group<Respiration>(o, respiration_fields);
      }))
    m.respiration = *r;
  if (auto c = read_object(j, "cardiac",
                           [](const json& o) { return read_group<Cardiac>(o, cardiac_fields); }))
    m.cardiac = *c;
  return m;
}

void write_pose(json& j, const Pose& p, bool nulls) { pose_fields(Writing{j, nulls}, p); }
void write_detector(json& j, const DetectorSetting& d, bool nulls) {
  detector_fields(Writing{j, nulls}, d);
}
void write_beam(json& j, const BeamSetting& b, bool nulls) { beam_fields(Writing{j, nulls}, b); }
void write_effects(json& j, const Effects& e, bool nulls) { effects_fields(Writing{j, nulls}, e); }
void write_motion(json& j, const MotionSetting& m, bool nulls) {
  write_group(j, "respiration", m.respiration, nulls, respiration_fields);
  write_group(j, "cardiac", m.cardiac, nulls, cardiac_fields);
}

Subtraction subtraction_from(const char* key, const std::string& name) {
  return choose(rule::kSubtractions, key, name);
}

}  // namespace wire

PixelFormat pixel_format_from_string(const std::string& f) {
  return choose(rule::kFormats, "format", f);
}
const char* to_string(PixelFormat f) { return name_of(rule::kFormats, f); }
const char* to_string(Subtraction m) { return name_of(rule::kSubtractions, m); }
const char* to_string(StreamMode m) { return name_of(rule::kStreams, m); }

SessionSpec parse_session_spec(const std::string& text) {
  const json j = wire::parse_object(text, "a session");
  std::vector<std::string_view> names = {"volume",  "pose",    "detector", "beam",
                                         "effects", "devices", "motion"};
  SessionSpec s;
  session_fields(Names{names}, s);
  display_fields(Names{names}, s);
  only_fields_of(j, names);
  if (text.size() > kMaxControlBytes && !j.contains("devices"))
    throw wire::too_large(text.size(), kMaxControlBytes, " (a session with devices: 1 MiB)");
  s.volume = read_string(j, "volume");
  if (auto p = read_object(j, "pose", wire::read_pose)) s.pose = *p;
  if (auto d = read_object(j, "detector", wire::read_detector)) s.detector = *d;
  session_fields(Reading{j}, s);
  display_fields(Reading{j}, s);
  if (auto b = read_object(j, "beam", wire::read_beam)) s.beam = *b;
  if (auto e = read_object(j, "effects", wire::read_effects)) s.effects = *e;
  if (j.contains("devices")) s.devices = wire::devices_field(j, "devices");
  if (auto m = read_object(j, "motion", wire::read_motion)) s.motion = *m;
  return s;
}

std::string to_json(const SessionSpec& s, Unset unset) {
  const bool nulls = unset == Unset::null;
  json j = json::object();
  if (s.volume) j["volume"] = *s.volume;
  write_group(j, "pose", s.pose, nulls, pose_fields);
  write_group(j, "detector", s.detector, nulls, detector_fields);
  session_fields(Writing{j, nulls}, s);
  display_fields(Writing{j, nulls}, s);
  write_group(j, "beam", s.beam, nulls, beam_fields);
  write_group(j, "effects", s.effects, nulls, effects_fields);
  if (s.devices) j["devices"] = wire::devices_json(*s.devices);
  json motion = json::object();
  wire::write_motion(motion, s.motion, nulls);
  if (!motion.empty()) j["motion"] = motion;
  return dump(j);
}

SessionSpec merged(SessionSpec into, const SessionSpec& patch) {
  Over over;
  if (patch.volume) into.volume = patch.volume;
  if (patch.devices) into.devices = patch.devices;
  pose_fields(over, into.pose, patch.pose);
  detector_fields(over, into.detector, patch.detector);
  session_fields(over, into, patch);
  display_fields(over, into, patch);
  beam_fields(over, into.beam, patch.beam);
  effects_fields(over, into.effects, patch.effects);
  respiration_fields(over, into.motion.respiration, patch.motion.respiration);
  cardiac_fields(over, into.motion.cardiac, patch.motion.cardiac);
  return into;
}

}  // namespace fluoro::protocol
