// The still-frame key (server/src/session/stills.h): made of the groups a frame is drawn from,
// whole, so every display and effects setting reaches it without a line of its own; the cache
// finds the last frame by it. The patches come from the settings lists (support/settings.h).
#include <gtest/gtest.h>

#include "session/stills.h"
#include "support/settings.h"

namespace fluoro::server {
namespace {

FrameKey key_of(const sim::SessionState& s) {
  const Projection p = Projection::from(s.pose, s.detector, glm::dvec3(0));
  return FrameKey{p, {}, s.display, s.effects, true, false};
}

TEST(Stills, EveryDisplayAndEffectsSettingIsInTheKey) {
  const sim::SessionState base;
  int checked = 0;
  for (const test::FieldPatch& p : test::one_field_patches(base)) {
    if (p.group != "display" && p.group != "effects") continue;
    SCOPED_TRACE(p.path);
    EXPECT_FALSE(key_of(sim::merged(base, p.patch)) == key_of(base));
    ++checked;
  }
  EXPECT_GE(checked, 10);
  // The pose is in it through the projection.
  sim::SessionState turned = base;
  turned.pose.primary_deg = 5;
  EXPECT_FALSE(key_of(turned) == key_of(base));
}

TEST(Stills, TheCacheFindsOnlyTheLastFramesKey) {
  StillCache c;
  const sim::SessionState s;
  EXPECT_FALSE(c.find(key_of(s)));
  auto f = std::make_shared<StillFrame>();
  f->key = key_of(s);
  f->payload = {1, 2, 3};
  c.keep(f);
  EXPECT_EQ(c.find(key_of(s)), f);
  sim::SessionState blurred = s;
  blurred.effects.blur_px = 1;
  EXPECT_FALSE(c.find(key_of(blurred)));
}

}  // namespace
}  // namespace fluoro::server
