// A session's contrast (server/src/session/contrast.h): injections checked against the
// volume's vessels and their tips found (the label's mid-vessel voxel, or the given point), the
// flow each mixes into, the bound on distance fields being prepared, the echoes kept; and the
// boluses on the GPU, a session's share of the volume's sites. On the phantom's vessel map, the
// boluses on this process's renderer.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include "errors.h"
#include "session/contrast.h"
#include "support/renderer.h"

namespace fluoro::server {
namespace {

struct PhantomVessels {
  Phantom ph = Phantom::thorax();
  std::shared_ptr<VesselMap> map = std::make_shared<VesselMap>();
  std::vector<int> labels;
  std::map<int, std::string> names;
  PhantomVessels() {
    map->grid = Phantom::grid({64, 64, 60}, glm::dvec3(0));
    map->label = ph.voxelize_labels(map->grid);
    for (const Shape& s : ph.shapes())
      if (s.label > 0 && !names.count(s.label)) {
        labels.push_back(s.label);
        names[s.label] = s.name;
      }
  }
};

protocol::Injection injection(int label) {
  protocol::Injection in;
  in.label = label;
  in.rate_ml_s = 4;
  in.duration_s = 2;
  return in;
}

std::string refused(const std::function<void()>& f) {
  try {
    f();
  } catch (const ApiError& e) {
    return e.field() + " " + to_string(e.code());
  }
  return "<accepted>";
}

TEST(Contrast, AnInjectionFindsItsTipInItsVesselAndTheFlowItMixesInto) {
  const PhantomVessels v;
  Injections inj("phantom", v.labels, v.names, v.map);
  const protocol::Control c{7, injection(v.labels.front())};
  const Injections::Accepted a = inj.accept(c, std::get<protocol::Injection>(c.body), 2.5);
  // The tip is a voxel of its label, near the label's middle.
  const glm::dvec3 f = v.map->grid.lps_to_index(a.injection.tip_lps);
  const glm::ivec3 n = v.map->grid.dims;
  const glm::ivec3 i{int(std::lround(f.x)), int(std::lround(f.y)), int(std::lround(f.z))};
  EXPECT_EQ(v.map->label[(std::size_t(i.z) * n.y + i.y) * n.x + i.x], v.labels.front());
  EXPECT_EQ(a.injection.start_s, 2.5);
  const nlohmann::json echo = nlohmann::json::parse(a.echo);
  EXPECT_EQ(echo["type"], "injection");
  EXPECT_EQ(echo["seq"], 7);
  EXPECT_EQ(echo["vessel_label"], v.labels.front());
  EXPECT_GT(echo["blood_flow_ml_s"].get<double>(), 0);
  // An explicit flow wins; a delay (a lumen filling first) starts the bolus later.
  protocol::Injection own = injection(v.labels.front());
  own.blood_flow_ml_s = 12;
  const auto b = inj.accept({8, own}, own, 3, 0.25);
  EXPECT_EQ(b.model.blood_flow_ml_s, 12);
  EXPECT_EQ(b.injection.start_s, 3.25);
  EXPECT_EQ(inj.echoes().size(), 2u);
}

TEST(Contrast, BadInjectionsAreRefusedByFieldAndPreparingIsBounded) {
  const PhantomVessels v;
  Injections inj("phantom", v.labels, v.names, v.map);
  auto accept = [&](const protocol::Injection& in) {
    return refused([&] { inj.accept({1, in}, in, 0); });
  };
  EXPECT_EQ(accept(injection(99)), "label bad_request");
  protocol::Injection out = injection(0);
  out.tip_mm = std::array<double, 3>{4000, 0, 0};
  EXPECT_EQ(accept(out), "tip_mm bad_request") << "outside the volume";
  const glm::dvec3 corner = v.map->grid.index_to_lps(glm::dvec3(0));
  out.tip_mm = std::array<double, 3>{corner.x, corner.y, corner.z};
  EXPECT_EQ(accept(out), "tip_mm bad_request") << "a corner voxel: outside every vessel";
  // kMaxPreparing distance fields at once; one prepared makes room.
  for (int k = 0; k < kMaxPreparing; ++k) EXPECT_EQ(accept(injection(v.labels[0])), "<accepted>");
  EXPECT_EQ(accept(injection(v.labels[0])), "inject busy");
  inj.prepared();
  EXPECT_EQ(accept(injection(v.labels[0])), "<accepted>");
  // A volume without a map has no vessels to fill.
  Injections none("ct", {}, {}, nullptr);
  protocol::Injection at = injection(0);
  at.tip_mm = std::array<double, 3>{0, 0, 0};
  EXPECT_EQ(refused([&] { none.accept({1, at}, at, 0); }), "label bad_request");
}

TEST(Contrast, ASessionFillsFromItsShareOfTheVolumesSites) {
  test::PhantomScene scene({64, 64, 60});
  const PhantomVessels v;
  Injections inj("phantom", v.labels, v.names, v.map);
  Boluses boluses;
  Renderer& r = test::renderer();
  // Each label's tip is its own site: a session holds kMaxSitesPerSession of them at most.
  for (int k = 0; k < kMaxSitesPerSession; ++k) {
    const auto a = inj.accept({1, injection(v.labels[std::size_t(k)])},
                              injection(v.labels[std::size_t(k)]), 0);
    inj.prepared();
    boluses.add(r, scene.id, *v.map, Bolus(*v.map, a.injection, a.model));
  }
  EXPECT_EQ(boluses.count(), kMaxSitesPerSession);
  EXPECT_EQ(boluses.active(0.5).size(), std::size_t(kMaxSitesPerSession));
  const auto extra = inj.accept({1, injection(v.labels[std::size_t(kMaxSitesPerSession)])},
                                injection(v.labels[std::size_t(kMaxSitesPerSession)]), 0);
  EXPECT_THROW(boluses.add(r, scene.id, *v.map, Bolus(*v.map, extra.injection, extra.model)),
               std::invalid_argument);
  // Washed out, the boluses go and their sites make room.
  EXPECT_TRUE(boluses.active(1e6).empty());
  EXPECT_NO_THROW(boluses.add(r, scene.id, *v.map, Bolus(*v.map, extra.injection, extra.model)));
  boluses.release(r, scene.id);
  EXPECT_EQ(boluses.count(), 0);
}

}  // namespace
}  // namespace fluoro::server
