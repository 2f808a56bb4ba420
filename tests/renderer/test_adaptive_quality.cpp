// AdaptiveQuality (renderer/include/fluoro/renderer/adaptive_quality.h): the levels it picks
// against a frame budget, and what a moving frame costs and looks like on llvmpipe.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>

#include "fluoro/renderer/adaptive_quality.h"
#include "support/renderer.h"

namespace fluoro {
namespace {
using test::PhantomScene;

TEST(AdaptiveQuality, HoldsTheBudgetWhileMovingAndRestoresFullQuality) {
  // Given the measured cost of each level, the controller settles on the best level within
  // budget during motion and returns to full quality on the first still frame.
  const std::vector<double> cost = {40, 20, 12, 6, 4};  // ms per level
  AdaptiveQuality q(16.0);
  const RenderSettings full;
  std::vector<int> seen;
  for (int f = 0; f < 20; ++f) {
    q.next(full, true);
    q.report(cost[q.level()]);
    seen.push_back(q.level());
  }
  EXPECT_EQ(seen.back(), 2);  // 12 ms: the best within 16 ms
  EXPECT_EQ(std::count(seen.begin() + 6, seen.end(), 2), 14) << "it holds, no oscillation";
  const RenderSettings still = q.next(full, false);
  EXPECT_EQ(q.level(), 0);
  EXPECT_EQ(still, full);
  // Moving again starts from what it learned.
  q.report(cost[0]);
  q.next(full, true);
  EXPECT_GT(q.level(), 0);
}

TEST(AdaptiveQuality, AWarmStartSkipsTheLevelsKnownToBeOverBudget) {
  const std::vector<double> cost = {40, 20, 12, 6, 4};
  AdaptiveQuality learned(16.0);
  for (int f = 0; f < 20; ++f) {
    learned.next(RenderSettings{}, true);
    learned.report(cost[learned.level()]);
  }
  AdaptiveQuality fresh(16.0);
  fresh.seed(learned.measured());
  fresh.next(RenderSettings{}, false);  // a new session's first, still frame: full quality
  fresh.report(cost[0]);
  fresh.next(RenderSettings{},
             true);  // the first moving frame goes straight to the level that fits
  EXPECT_EQ(fresh.level(), 2);
  EXPECT_THROW(fresh.seed({1.0}), std::invalid_argument);
}

TEST(AdaptiveQuality, MovingFramesRenderCheaperAndSayHow) {
  PhantomScene s({96, 96, 88});
  const Projection p = test::projection(0, 0, 96, s.v->grid.box_centre_lps(), 1100, 750, 400);
  RenderSettings full;
  full.reuse_unchanged = false;
  AdaptiveQuality q(1e-3);  // an impossible budget: it must go to the cheapest level
  RenderResult r;
  for (int f = 0; f < 8; ++f) {
    r = test::renderer().render(s.id, p, q.next(full, true));
    q.report(r.render_ms);
  }
  EXPECT_EQ(q.level(), 4);
  EXPECT_EQ(r.step, 2.0);  // the quality used, with the frame
  EXPECT_LT(r.ray_cols, 96);
  EXPECT_EQ(r.line_integral.cols, 96);  // still a full-size frame
  const RenderResult still = test::renderer().render(s.id, p, q.next(full, false));
  EXPECT_EQ(still.step, default_step(Method::raymarch));
  EXPECT_EQ(still.ray_cols, 96);
}

}  // namespace
}  // namespace fluoro
