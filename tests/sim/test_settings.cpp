// One definition per setting (protocol/settings.h): every field of every list, set alone in a
// spec, reaches the wire (the spec's writer and reader), the merge into the state, and the
// state's way back (spec_of, what a session's description writes). The patches come from the
// lists themselves (support/settings.h), so a setting added to a list is walked here too; the
// still-frame key's side is tests/server/test_stills.cpp.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include "fluoro/protocol/messages.h"
#include "fluoro/renderer/phantom.h"
#include "fluoro/sim/state.h"
#include "support/settings.h"

namespace fluoro::sim {
namespace {

using nlohmann::json;

// The base every patch applies to: the phantom's anatomy, so motion may be turned on.
SessionState base_state() {
  SessionState s;
  const Phantom ph = Phantom::thorax();
  struct {
    std::optional<RespiratoryAnatomy> lungs;
    std::optional<CardiacAnatomy> heart;
  } anatomy{ph.respiratory_anatomy(), ph.cardiac_anatomy()};
  with_anatomy(s, anatomy);
  return s;
}

const json* at(const json& j, const std::string& path) {
  const json* p = &j;
  std::size_t from = 0;
  while (true) {
    const auto dot = path.find('.', from);
    const std::string key = path.substr(from, dot == std::string::npos ? dot : dot - from);
    if (!p->is_object() || !p->contains(key)) return nullptr;
    p = &(*p)[key];
    if (dot == std::string::npos) return p;
    from = dot + 1;
  }
}

std::string slashes(std::string path) {
  for (char& c : path)
    if (c == '.') c = '/';
  return path;
}

TEST(Settings, EverySettingReachesTheWireTheMergeAndTheWayBack) {
  const SessionState base = base_state();
  const auto patches = test::one_field_patches(base);
  // Every list is walked: 5 + 4 + 7 + 3 + 7 + 7 + 7 + 5 fields today, more when one is added.
  EXPECT_GE(patches.size(), 45u);
  const json before = json::parse(protocol::to_json(spec_of(base), protocol::Unset::null));
  for (const test::FieldPatch& p : patches) {
    SCOPED_TRACE(p.path);
    const json sent = json::parse(protocol::to_json(p.patch));
    const json* value = at(sent, p.path);
    ASSERT_TRUE(value) << "the writer left it out: " << sent.dump();
    // The wire: the reader takes back exactly what the writer wrote.
    EXPECT_EQ(protocol::to_json(protocol::parse_session_spec(sent.dump())), sent.dump());
    // The merge, and the way back: the state's spec carries the new value, and only it moved.
    SessionState s;
    ASSERT_NO_THROW(s = merged(base, p.patch));
    const json after = json::parse(protocol::to_json(spec_of(s), protocol::Unset::null));
    const json* got = at(after, p.path);
    ASSERT_TRUE(got) << after.dump();
    EXPECT_EQ(*got, *value);
    EXPECT_NE(*at(before, p.path), *value) << "the patch did not change the setting";
    json expected = before;
    expected[json::json_pointer("/" + slashes(p.path))] = *value;
    EXPECT_EQ(after, expected) << "another setting moved too";
    // The state's spec is a spec that gives the same state again.
    EXPECT_EQ(protocol::to_json(spec_of(merged(SessionState{}, spec_of(s)))),
              protocol::to_json(spec_of(s)));
  }
}

// The writer's null mode: every field of a whole state, the unknown ones as null (the
// description's form), and a spec from the reader otherwise unchanged.
TEST(Settings, AStatesSpecHasEveryFieldAndNullWhereNoneIsKnown) {
  const json j = json::parse(protocol::to_json(spec_of(SessionState{}), protocol::Unset::null));
  EXPECT_TRUE(j["effects"]["noise_seed"].is_null());
  EXPECT_TRUE(j["motion"]["respiration"]["dome_mm"].is_null());
  EXPECT_TRUE(j["motion"]["cardiac"]["centre_mm"].is_null());
  EXPECT_EQ(j["effects"]["grid"], true);
  EXPECT_EQ(j["beam"]["kvp"], 80.0);
  EXPECT_EQ(j["method"], "raymarch");
  EXPECT_EQ(j["format"], "jpeg");
  EXPECT_EQ(j["devices"], json::array());
  const json sparse = json::parse(protocol::to_json(spec_of(SessionState{})));
  EXPECT_FALSE(sparse["effects"].contains("noise_seed"));
}

// The seed is a whole number JSON carries exactly (and JavaScript too): 0 .. 2^53 - 1.
TEST(Settings, TheNoiseSeedIsAWholeNumberBelowTwoToThe53) {
  auto field = [](const std::string& seed) {
    try {
      protocol::parse_session_spec(R"({"effects":{"noise_seed":)" + seed + "}}");
    } catch (const protocol::ProtocolError& e) {
      return e.field();
    }
    return std::string("<accepted>");
  };
  EXPECT_EQ(field("0"), "<accepted>");
  EXPECT_EQ(field("9007199254740991"), "<accepted>");
  EXPECT_EQ(field("9007199254740992"), "effects.noise_seed");
  EXPECT_EQ(field("-1"), "effects.noise_seed");
  EXPECT_EQ(field("1.5"), "effects.noise_seed");
  EXPECT_EQ(field("\"7\""), "effects.noise_seed");
  EXPECT_EQ(field("null"), "effects.noise_seed");
  EXPECT_EQ(field("1e30"), "effects.noise_seed");
}

}  // namespace
}  // namespace fluoro::sim
