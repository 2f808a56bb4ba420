// Contrast and realism end to end: DSA, noise, the beam and effects settings, the ABC, vessels
// grown from a seed.
#include "support/daemon.h"

namespace fluoro::test {
namespace {

// Pixels a set of LPS points project to through a frame's 3x4 matrix, each marked with its
// 3x3 neighbourhood (the trilinear reach of a voxel's mask).
std::vector<char> projected(const std::array<double, 12>& m, const std::vector<glm::dvec3>& points,
                            int cols, int rows) {
  std::vector<char> hit(std::size_t(cols) * rows, 0);
  for (const auto& x : points) {
    const double u = m[0] * x.x + m[1] * x.y + m[2] * x.z + m[3],
                 v = m[4] * x.x + m[5] * x.y + m[6] * x.z + m[7],
                 w = m[8] * x.x + m[9] * x.y + m[10] * x.z + m[11];
    const int i = int(std::lround(u / w)), j = int(std::lround(v / w));
    for (int dj = -2; dj <= 2; ++dj)
      for (int di = -2; di <= 2; ++di)
        if (i + di >= 0 && j + dj >= 0 && i + di < cols && j + dj < rows)
          hit[std::size_t(j + dj) * cols + i + di] = 1;
  }
  return hit;
}

TEST(Realism, DsaIsZeroWithoutContrastAndShowsOnlyTheVesselsWithIt) {
  Daemon d({});
  Collector c;
  SessionSpec spec = small_spec(128, 20, protocol::PixelFormat::float32);
  spec.subtraction = protocol::Subtraction::dsa;
  spec.adaptive = false;
  SessionClient s(d.url(), spec, c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 5; }));
  double before = 0;
  {
    std::lock_guard lock(c.mutex);
    for (float v : floats(c.frames.back().payload)) before = std::max(before, double(std::abs(v)));
  }
  std::printf("DSA before contrast: largest |p - mask| %.2e\n", before);
  EXPECT_LT(before, 1e-6);

  const std::size_t mark = c.frame_count();
  s.send(injection(3, 4, 2));  // the descending aorta
  // The vessel voxels of the phantom the daemon builds (its default grid).
  const VolumeGrid grid = Phantom::grid({128, 128, 118}, glm::dvec3(0.0));
  const auto labels = Phantom::thorax().voxelize_labels(grid);
  std::vector<glm::dvec3> vessel_points;
  for (int k = 0; k < grid.dims.z; ++k)
    for (int j = 0; j < grid.dims.y; ++j)
      for (int i = 0; i < grid.dims.x; ++i)
        if (labels[(std::size_t(k) * grid.dims.y + j) * grid.dims.x + i])
          vessel_points.push_back(grid.index_to_lps({i, j, k}));
  double peak = 0;
  std::size_t outside = 0, lit = 0;
  ASSERT_TRUE(c.wait(
      [&] {
        if (c.frames.size() <= mark) return false;
        const auto& f = c.frames.back();
        const auto v = floats(f.payload);
        const auto in = projected(f.header.projection, vessel_points, int(f.header.width),
                                  int(f.header.height));
        double top = 0;
        std::size_t out = 0, on = 0;
        for (std::size_t k = 0; k < v.size(); ++k) {
          top = std::max(top, double(v[k]));
          if (v[k] > 0.01) (in[k] ? on : out)++;
        }
        peak = top;
        outside = out;
        lit = on;
        return top > 0.25;
      },
      15s))
      << "the bolus never opacified the aorta (peak DSA " << peak << ")";
  std::printf(
      "DSA with contrast: peak %.3f, %zu pixels opacified on the projected vessels, %zu off them\n",
      peak, lit, outside);
  EXPECT_GT(lit, 100u);
  EXPECT_EQ(outside, 0u);
  const json state = get_json(d.url(), "/v1/sessions/" + s.session_id());
  EXPECT_EQ(state["active_boluses"], 1);
  EXPECT_EQ(state["injections"][0]["rendered"], true);
}

TEST(Realism, DsaTakesItsMaskFromAFullQualityFrameAfterTheCArmMoves) {
  // Large enough frames that AdaptiveQuality renders cheaper ones while the C-arm moves.
  Daemon d({});
  Collector c;
  SessionSpec spec = small_spec(256, 30, protocol::PixelFormat::float32);
  spec.subtraction = protocol::Subtraction::dsa;
  SessionClient s(d.url(), spec, c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 3; }));
  std::uint64_t last = 0;
  for (int k = 1; k <= 10; ++k) {
    protocol::Pose p;
    p.primary_deg = 3.0 * k;
    last = s.send(p);
    std::this_thread::sleep_for(40ms);
  }
  // At rest again: a few frames later the mask is a full-quality frame at the new pose.
  ASSERT_TRUE(c.wait(
      [&] {
        return std::count_if(c.frames.begin(), c.frames.end(),
                             [&](const auto& f) { return f.header.last_seq >= last; }) >= 6;
      },
      20s));
  double worst = 0;
  {
    std::lock_guard lock(c.mutex);
    for (float v : floats(c.frames.back().payload)) worst = std::max(worst, double(std::abs(v)));
  }
  std::printf("DSA at rest after moving (adaptive quality on): largest |p - mask| %.2e\n", worst);
  EXPECT_LT(worst, 1e-6);
}

TEST(Realism, NoisyDsaWithoutContrastIsZeroWithinTheNoise) {
  Daemon d({});
  Collector c;
  SessionSpec spec = small_spec(128, 20, protocol::PixelFormat::float32);
  spec.subtraction = protocol::Subtraction::dsa;
  spec.effects.noise = true;
  spec.beam.ma = 2;  // a low dose: visible noise
  SessionClient s(d.url(), spec, c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 6; }));
  std::lock_guard lock(c.mutex);
  const auto a = floats(c.frames[c.frames.size() - 1].payload),
             b = floats(c.frames[c.frames.size() - 2].payload);
  // Over the middle of the field (inside the body): mean ~ 0, spread from the noise alone.
  double sum = 0, sq = 0, diff = 0;
  int n = 0;
  for (int j = 32; j < 96; ++j)
    for (int i = 32; i < 96; ++i) {
      const double v = a[std::size_t(j) * 128 + i];
      sum += v;
      sq += v * v;
      diff += std::abs(v - b[std::size_t(j) * 128 + i]);
      ++n;
    }
  const double mean = sum / n, sd = std::sqrt(sq / n - mean * mean);
  std::printf("noisy DSA without contrast: mean %.4f, sd %.4f over %d pixels\n", mean, sd, n);
  EXPECT_LT(std::abs(mean), 4 * sd / std::sqrt(double(n)) + 0.01);
  EXPECT_GT(sd, 0.01) << "noise is on: frames must differ from the mask";
  EXPECT_GT(diff / n, 0.01) << "consecutive noisy frames differ";
}

TEST(Realism, BadBeamEffectAndInjectionSettingsNameTheFieldAndTheSessionKeepsStreaming) {
  Daemon d({});
  Collector c;
  SessionClient s(d.url(), small_spec(64, 20), c.handlers());
  ASSERT_TRUE(c.wait([&] { return !c.frames.empty(); }));
  const std::vector<std::pair<std::string, std::string>> bad = {
      {R"({"type":"inject","seq":201,"tip_mm":[-150,0,0],"rate_ml_s":4,"duration_s":2})", "tip_mm"},
      {R"({"type":"inject","seq":202,"tip_mm":[9000,0,0],"rate_ml_s":4,"duration_s":2})",
       "tip_mm[0]"},
      {R"({"type":"inject","seq":203,"label":3,"tip_mm":[-30,30,-158],"rate_ml_s":4,"duration_s":2})",
       "tip_mm"},
      {R"({"type":"inject","seq":204,"label":3,"rate_ml_s":80,"duration_s":2})", "rate_ml_s"},
      {R"({"type":"inject","seq":205,"label":3,"rate_ml_s":4,"duration_s":2,"concentration_mg_ml":900})",
       "concentration_mg_ml"},
      {R"({"type":"inject","seq":206,"label":77,"rate_ml_s":4,"duration_s":2})", "label"},
      {R"({"type":"beam","seq":207,"kvp":200})", "kvp"},
      {R"({"type":"beam","seq":208,"kvp":30})", "kvp"},
      {R"({"type":"effects","seq":209,"collimation":[0.6,0,0,0]})", "collimation[0]"},
      {R"({"type":"subtraction","seq":210,"mode":"sideways"})", "mode"},
  };
  for (const auto& [msg, field] : bad) {
    s.send_text(msg);
    const std::uint64_t seq = json::parse(msg)["seq"];
    ASSERT_TRUE(c.wait([&] {
      return std::any_of(c.events.begin(), c.events.end(),
                         [&](const auto& e) { return e.type == "error" && e.seq == seq; });
    })) << msg;
    std::lock_guard lock(c.mutex);
    const auto e = std::find_if(c.events.begin(), c.events.end(),
                                [&](const auto& e) { return e.type == "error" && e.seq == seq; });
    EXPECT_EQ(e->field, field) << msg << ": " << e->message;
  }
  // PATCH names the nested field; the polychromatic beam needs raymarch.
  EXPECT_EQ(refusal(http_request(d.url(), "PATCH", "/v1/sessions/" + s.session_id(),
                                 R"({"beam":{"kvp":151}})")),
            (std::pair<int, std::string>{400, "beam.kvp"}));
  EXPECT_EQ(refusal(http_request(d.url(), "PATCH", "/v1/sessions/" + s.session_id(),
                                 R"({"method":"slices","beam":{"polychromatic":true}})")),
            (std::pair<int, std::string>{400, "beam.polychromatic"}));
  const std::size_t n = c.frame_count();
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= n + 5; })) << "the session stopped streaming";
  const json state = get_json(d.url(), "/v1/sessions/" + s.session_id());
  EXPECT_EQ(state["beam"]["kvp"], 80.0);
  EXPECT_EQ(state["injections"].size(), 0u);
}

// The ABC's settings after 2.5 s at a C-arm angle.
json settle_abc(const std::string& url, SessionClient& s, double primary_deg) {
  protocol::Pose p;
  p.primary_deg = primary_deg;
  s.send(p);
  std::this_thread::sleep_for(2500ms);
  return get_json(url, "/v1/sessions/" + s.session_id());
}

void print_abc(const char* what, const json& st) {
  const json& b = st["beam"];
  std::printf(
      "%s: %.0f kVp %.1f mA %.1f ms %.1f mm Cu, %.1f mGy/min (signal/target %.3f), "
      "water-equivalent %.0f mm\n",
      what, b["kvp"].get<double>(), b["ma"].get<double>(), b["pulse_ms"].get<double>(),
      b["cu_mm"].get<double>(), b["dose_rate_mgy_min"].get<double>(),
      b["abc_signal_ratio"].get<double>(),
      st["effects"]["scatter_model"]["water_equivalent_mm"].get<double>());
}

TEST(Realism, AutomaticBrightnessHoldsTheSignalAsTheCArmTurns) {
  Daemon d({});
  Collector c;
  c.keep_payloads = false;
  SessionSpec spec = small_spec(96, 25);
  spec.beam.abc = true;
  spec.adaptive = false;
  SessionClient s(d.url(), spec, c.handlers());
  const json ap = settle_abc(d.url(), s, 0), lateral = settle_abc(d.url(), s, 90);
  print_abc("phantom AP", ap);
  print_abc("phantom lateral", lateral);
  EXPECT_NEAR(ap["beam"]["abc_signal_ratio"].get<double>(), 1.0, 0.1);
  EXPECT_NEAR(lateral["beam"]["abc_signal_ratio"].get<double>(), 1.0, 0.1);
  // The phantom's lateral view crosses both lungs and is thinner in water than its AP view
  // (spine and heart in the measuring field; it has no arms): the dose rate follows.
  const double rate_ap = ap["beam"]["dose_rate_mgy_min"],
               rate_lat = lateral["beam"]["dose_rate_mgy_min"];
  EXPECT_GT(std::abs(std::log(rate_lat / rate_ap)), 0.2) << "the ABC did not react to the anatomy";
}

// A real patient needs more dose lateral than AP (issue 15, item 7): through the chest's width
// rather than its depth. The European reference entrance doses for chest radiographs are
// 0.3 mGy PA and 1.5 mGy lateral (European Guidelines on Quality Criteria for Diagnostic
// Radiographic Images, EUR 16260, 1996): five times, as entrance doses, each at its own
// technique. This CT was taken with the arms raised, and the ABC's measuring area (the central
// quarter of a 300 mm field) sees the mediastinum and lungs either way: its water-equivalent
// thickness is 184 mm AP and 191 mm lateral, and the lateral dose rate 1.15 times the AP one
// (docs/PHYSICS.md). The test holds the order, with a margin.
TEST(Realism, OnTheChestCtTheAbcGivesMoreDoseLateralThanAp) {
  DataRoot data;
  if (!data.have_ct)
    GTEST_SKIP() << "real CT not found under " << data_dir() << "/ct (set FLUORO_DATA_DIR)";
  Daemon d({"--data-root", data.root.string()});
  auto r = http_request(d.url(), "POST", "/v1/volumes", R"({"path":"chest"})");
  ASSERT_EQ(r.status, 201) << r.body;
  Collector c;
  c.keep_payloads = false;
  SessionSpec spec = small_spec(96, 25);
  spec.volume = json::parse(r.body)["id"].get<std::string>();
  spec.beam.abc = true;
  spec.adaptive = false;
  spec.effects.scatter = true;  // the ABC sees the scatter too; its water_equivalent_mm is shown
  SessionClient s(d.url(), spec, c.handlers());
  const json ap = settle_abc(d.url(), s, 0), lateral = settle_abc(d.url(), s, 90);
  print_abc("chest CT AP", ap);
  print_abc("chest CT lateral", lateral);
  EXPECT_NEAR(ap["beam"]["abc_signal_ratio"].get<double>(), 1.0, 0.1);
  EXPECT_NEAR(lateral["beam"]["abc_signal_ratio"].get<double>(), 1.0, 0.1);
  EXPECT_GT(lateral["effects"]["scatter_model"]["water_equivalent_mm"].get<double>(),
            ap["effects"]["scatter_model"]["water_equivalent_mm"].get<double>());
  const double rate_ap = ap["beam"]["dose_rate_mgy_min"],
               rate_lat = lateral["beam"]["dose_rate_mgy_min"];
  std::printf("chest CT: lateral / AP dose rate %.3f\n", rate_lat / rate_ap);
  EXPECT_GT(rate_lat / rate_ap, 1.05);
}

// The bolus mixes into its vessel's flow (issue 15, item 5; the values and their sources in
// tests/renderer/test_contrast.cpp and docs/PHYSICS.md), or the injection's own.
TEST(Realism, ContrastMixesIntoTheVesselsOwnFlow) {
  Daemon d({});
  Collector c;
  c.keep_payloads = false;
  SessionClient s(d.url(), small_spec(64, 20), c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 2; }));
  auto echo = [&](const protocol::Injection& in) {
    const std::uint64_t seq = s.send(in);
    json e;
    EXPECT_TRUE(c.wait([&] {
      for (const auto& ev : c.events)
        if (ev.type == "injection" && ev.seq == seq) {
          e = json::parse(ev.json);
          return true;
        }
      return false;
    }));
    return e;
  };
  protocol::Injection aorta;
  aorta.label = 3;
  aorta.rate_ml_s = 15;
  aorta.duration_s = 2;
  const json a = echo(aorta);
  EXPECT_EQ(a["blood_flow_ml_s"], 60.0);
  EXPECT_EQ(a["blood_flow_from"], "vessel aorta_descending");
  EXPECT_NEAR(a["peak_mg_ml"].get<double>(), 60.0, 1e-9);
  protocol::Injection renal;
  renal.tip_mm = std::array<double, 3>{70, 52, -84};  // in the left renal artery (label 8)
  renal.rate_ml_s = 5;
  renal.duration_s = 2;
  const json b = echo(renal);
  EXPECT_EQ(b["vessel_label"], 8);
  EXPECT_EQ(b["blood_flow_ml_s"], 9.0);
  EXPECT_NEAR(b["peak_mg_ml"].get<double>(), 107.14, 0.01);
  // Two distance fields are prepared at a time: the third waits for them.
  for (int k = 0;
       k < 100 && get_json(d.url(), "/v1/sessions/" + s.session_id())["active_boluses"] != 2; ++k)
    std::this_thread::sleep_for(100ms);
  protocol::Injection own = aorta;
  own.blood_flow_ml_s = 30;
  EXPECT_EQ(echo(own)["blood_flow_from"], "injection");
  std::printf("aorta 15 ml/s: %.1f mgI/ml; renal 5 ml/s: %.1f mgI/ml\n",
              a["peak_mg_ml"].get<double>(), b["peak_mg_ml"].get<double>());
  const json vessels = get_json(d.url(), "/v1/volumes/phantom/vessels")["vessels"];
  ASSERT_EQ(vessels.size(), 10u);
  EXPECT_EQ(vessels[0]["name"], "aorta_ascending");
  EXPECT_EQ(vessels[0]["blood_flow_ml_s"], 80.0);
  EXPECT_EQ(vessels[7]["name"], "renal_left");
  EXPECT_EQ(vessels[7]["blood_flow_ml_s"], 9.0);
  EXPECT_EQ(refusal(http_request(d.url(), "PATCH", "/v1/sessions/" + s.session_id(),
                                 R"({"effects":{"grid":"yes"}})")),
            (std::pair<int, std::string>{400, "effects.grid"}));
  s.send_text(
      R"({"type":"inject","seq":900,"label":3,"rate_ml_s":4,"duration_s":2,"blood_flow_ml_s":0})");
  ASSERT_TRUE(c.wait([&] {
    return std::any_of(c.events.begin(), c.events.end(), [](const auto& e) {
      return e.type == "error" && e.seq == 900 && e.field == "blood_flow_ml_s";
    });
  }));
}

// The scatter model and the grid (issue 15, item 6), end to end: the status shows the
// estimate; the grid takes the SPR to T_s / T_p of it and the ABC, which sees primary and
// scatter, needs less primary dose with the scatter than without it.
TEST(Realism, TheScatterModelFollowsThePatientAndTheGrid) {
  Daemon d({});
  Collector c;
  c.keep_payloads = false;
  SessionSpec spec = small_spec(96, 25);
  spec.adaptive = false;
  spec.beam.abc = true;
  SessionClient s(d.url(), spec, c.handlers());
  const json without = settle_abc(d.url(), s, 0);
  protocol::Effects on;
  on.scatter = true;
  s.send(on);
  const json with = settle_abc(d.url(), s, 0);
  print_abc("phantom AP, no scatter", without);
  print_abc("phantom AP, scatter and grid", with);
  const json m = with["effects"]["scatter_model"];
  std::printf(
      "scatter model: %.0f mm water, %.0f mm air gap, SPR %.2f without the grid, %.3f behind it\n",
      m["water_equivalent_mm"].get<double>(), m["air_gap_mm"].get<double>(),
      m["spr_no_grid"].get<double>(), m["spr"].get<double>());
  EXPECT_EQ(with["effects"]["grid"], true);
  EXPECT_GT(m["water_equivalent_mm"].get<double>(), 100);
  EXPECT_LT(m["water_equivalent_mm"].get<double>(), 400);
  // The isocentre's distance to the detector, less half the thickness.
  const double centre = with["pose"]["sid_mm"].get<double>() - with["pose"]["sod_mm"].get<double>();
  EXPECT_NEAR(m["air_gap_mm"].get<double>(), centre - m["water_equivalent_mm"].get<double>() / 2,
              1e-6);
  // Behind the grid: about the published T_s / T_p (0.17 at IEC 60627's reference), more at
  // this air gap, where the scatter that reaches the grid comes nearer its focus.
  EXPECT_GT(m["spr"].get<double>(), 0.12 * m["spr_no_grid"].get<double>());
  EXPECT_LT(m["spr"].get<double>(), 0.3 * m["spr_no_grid"].get<double>());
  const double spr = m["spr"];
  const double ratio = with["beam"]["dose_rate_mgy_min"].get<double>() /
                       without["beam"]["dose_rate_mgy_min"].get<double>();
  std::printf("dose rate with scatter / without: %.3f (1 / (1 + SPR) = %.3f)\n", ratio,
              1 / (1 + spr));
  EXPECT_NEAR(ratio, 1 / (1 + spr), 0.1);
  protocol::Effects no_grid;
  no_grid.grid = false;
  s.send(no_grid);
  const json bare = settle_abc(d.url(), s, 0);
  const json mb = bare["effects"]["scatter_model"];
  EXPECT_EQ(bare["effects"]["grid"], false);
  EXPECT_NEAR(mb["spr"].get<double>(), mb["spr_no_grid"].get<double>(), 1e-12);
  EXPECT_GT(mb["spr"].get<double>(), 3 * m["spr"].get<double>());
}

TEST(Realism, VesselsGrownFromASeedInAnUploadedContrastCtFillWhenInjected) {
  // A contrast-enhanced CT of the phantom (+300 HU in the lumen), uploaded.
  const VolumeGrid grid = Phantom::grid({128, 128, 118}, glm::dvec3(0.0));
  Volume ct = Phantom::thorax().voxelize(grid);
  const auto labels = Phantom::thorax().voxelize_labels(grid);
  for (std::size_t k = 0; k < ct.hu.size(); ++k)
    if (labels[k]) ct.hu[k] = std::int16_t(ct.hu[k] + 300);
  const fs::path nii = scratch("cta") / "cta.nii";
  write_volume(ct, nii.string());
  std::ifstream in(nii, std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  Daemon d({"--max-upload-mb", "32"});
  auto r = http_request(d.url(), "POST", "/v1/volumes/upload?filename=cta.nii&name=cta", bytes,
                        "application/octet-stream");
  ASSERT_EQ(r.status, 201) << r.body;
  const std::string id = json::parse(r.body)["id"];
  const std::string route = "/v1/volumes/" + id + "/vessels";
  EXPECT_EQ(refusal(http_request(d.url(), "POST", route,
                                 R"({"seed_mm":[0,0,0],"hu_min":250,"hu_max":450})")),
            (std::pair<int, std::string>{400, "seed_mm"}))
      << "the heart's centre is no vessel";
  EXPECT_EQ(refusal(http_request(d.url(), "POST", route,
                                 R"({"seed_mm":[20,45,80],"hu_min":450,"hu_max":250})")),
            (std::pair<int, std::string>{400, "hu_max"}));
  EXPECT_EQ(refusal(http_request(d.url(), "POST", route,
                                 R"({"seed_mm":[20,45],"hu_min":250,"hu_max":450})")),
            (std::pair<int, std::string>{400, "seed_mm"}));
  r = http_request(d.url(), "POST", route, R"({"seed_mm":[20,45,80],"hu_min":250,"hu_max":450})");
  ASSERT_EQ(r.status, 201) << r.body;
  EXPECT_EQ(json::parse(r.body)["labels"], json::array({1}));
  EXPECT_EQ(refusal(http_request(d.url(), "POST", route,
                                 R"({"seed_mm":[20,45,80],"hu_min":250,"hu_max":450})")),
            (std::pair<int, std::string>{409, "id"}));

  Collector c;
  SessionSpec spec = small_spec(96, 20, protocol::PixelFormat::float32);
  spec.volume = id;
  spec.subtraction = protocol::Subtraction::dsa;
  SessionClient s(d.url(), spec, c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 3; }));
  protocol::Injection at_tip = injection(0, 4, 2);
  at_tip.tip_mm = std::array<double, 3>{20, 45, 60};
  s.send(at_tip);
  double peak = 0;
  EXPECT_TRUE(c.wait(
      [&] {
        for (float v : floats(c.frames.back().payload)) peak = std::max(peak, double(v));
        return peak > 0.1;
      },
      15s))
      << "the grown vessels never filled (peak DSA " << peak << ")";
  std::printf("grown vessels, injected at the descending aorta: peak DSA %.3f\n", peak);
}

}  // namespace
}  // namespace fluoro::test
