// The renderer's polychromatic beam and iodine contrast on the GPU (renderer.h, Beam and
// Contrast): the one-pass spectral render equals the brute-force sum of one monochromatic
// render per energy bin; the beam hardens; iodine in the phantom's vessels attenuates by
// (mu/rho)_I * concentration * chord, only where the vessels project, from the arrival time
// on, and not after wash-out.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

#include <filesystem>

#include "fluoro/renderer/contrast.h"
#include "fluoro/renderer/detector.h"
#include "fluoro/renderer/image_io.h"
#include "fluoro/renderer/phantom.h"
#include "fluoro/renderer/renderer.h"
#include "fluoro/renderer/spectrum.h"
#include "fluoro/renderer/volume_io.h"
#include "support/renderer.h"

namespace fluoro {
namespace {

RenderSettings fresh() {
  RenderSettings s;
  s.method = Method::raymarch;
  s.reuse_unchanged = false;
  return s;
}

Beam beam(const TubeSettings& t) {
  return Beam{std::make_shared<SpectralTable>(Spectrum::tube(t)), MaterialModel::from_ct()};
}

struct PhantomScene {
  std::shared_ptr<Volume> volume;
  VesselMap vessels;
  int id = 0;
  PhantomScene() {
    const Phantom ph = Phantom::thorax();
    vessels.grid = Phantom::grid({128, 128, 118}, glm::dvec3(0.0));
    volume = std::make_shared<Volume>(ph.voxelize(vessels.grid));
    vessels.label = ph.voxelize_labels(vessels.grid);
    id = test::renderer().add_volume(volume);
  }
  ~PhantomScene() { test::renderer().remove_volume(id); }
};

double at(const Image& img, const Projection& p, glm::dvec3 lps) {
  const glm::dvec2 px = p.project(lps);
  return img.at(int(std::lround(px.x)), int(std::lround(px.y)));
}

TEST(Beam, OnePassEqualsTheSumOfMonochromaticRendersPerBin) {
  const PhantomScene scene;
  Renderer& r = test::renderer();
  for (const double primary : {0.0, 35.0}) {
    const Projection p = test::projection(primary, 10, 128, scene.volume->grid.box_centre_lps());
    RenderSettings poly = fresh();
    poly.beam = beam({80.0, 2.5, 0.1, 2.0});
    const Image one_pass = r.render(scene.id, p, poly).line_integral;
    const Spectrum& sp = poly.beam.table->spectrum();
    Image sum(p.detector.cols, p.detector.rows);
    for (std::size_t k = 0; k < sp.kev.size(); ++k) {
      RenderSettings mono = fresh();
      mono.attenuation = Attenuation::materials(poly.beam.materials, sp.kev[k]);
      const Image pk = r.render(scene.id, p, mono).line_integral;
      for (std::size_t i = 0; i < sum.px.size(); ++i)
        sum.px[i] += sp.fluence[k] * std::exp(-pk.px[i]);
    }
    for (double& v : sum.px) v = -std::log(v);
    const ErrorStats e =
        test::measure("one pass vs " + std::to_string(sp.kev.size()) +
                          " monochromatic renders, primary " + std::to_string(int(primary)),
                      one_pass, sum);
    EXPECT_LT(e.max_abs, 2e-4) << "float tolerance on p up to "
                               << *std::max_element(sum.px.begin(), sum.px.end());
  }
}

TEST(Beam, HardensWithThickness) {
  // Soft tissue slabs 50 and 300 mm thick, rays along k: the effective mu falls with depth.
  Renderer& r = test::renderer();
  RenderSettings poly = fresh();
  poly.beam = beam({80.0, 2.5, 0.0, 1.0});
  double mu_eff[2];
  const int thick[2] = {50, 300};
  for (int t = 0; t < 2; ++t) {
    auto v = test::uniform_volume({64, 64, thick[t]}, glm::dvec3(1.0), 0);
    const int id = r.add_volume(v);
    const Projection p = test::projection(0, 90, 16, v->grid.box_centre_lps(), 1100, 750, 20);
    const Image img = r.render(id, p, poly).line_integral;
    mu_eff[t] = img.at(8, 8) / thick[t];
    r.remove_volume(id);
  }
  const double at_mean =
      mass_attenuation(Material::soft_tissue, poly.beam.table->spectrum().mean_kev()) / 10.0;
  std::printf(
      "effective mu: %.5f /mm through 50 mm, %.5f /mm through 300 mm; mu at the mean energy %.5f "
      "/mm\n",
      mu_eff[0], mu_eff[1], at_mean);
  // The anode's self-filtration (renderer/spectrum.cpp) leaves less to harden: 0.859 (0.84
  // without it).
  EXPECT_LT(mu_eff[1], 0.9 * mu_eff[0]);
  EXPECT_LT(mu_eff[1], at_mean);
}

TEST(Beam, IodineInTheVesselsAttenuatesByConcentrationTimesChord) {
  const PhantomScene scene;
  Renderer& r = test::renderer();
  r.set_vessels(scene.id, scene.vessels);
  ContrastInjection inj;
  inj.tip_lps = {20, 45, 80};  // the descending aorta (label 3), radius 12 mm, along z
  BolusModel m;
  m.flow_speed_mm_s = 5000;  // everywhere at once: the whole tree near its peak together
  const Bolus b(scene.vessels, inj, m);
  const int site = r.add_bolus_site(scene.id, b.distance_mm());
  const double kev = 60;
  RenderSettings s = fresh();
  s.beam =
      Beam{std::make_shared<SpectralTable>(Spectrum::monochromatic(kev)), MaterialModel::from_ct()};
  const Projection p = test::projection(0, 0, 256, scene.volume->grid.box_centre_lps());
  const Image mask = r.render(scene.id, p, s).line_integral;
  s.contrast.time_s = b.tau_peak_s() + b.max_distance_mm() / m.flow_speed_mm_s;
  s.contrast.boluses = {
      IodineBolus{site, 0.0, m.flow_speed_mm_s, b.peak_mg_ml(), b.tau_peak_s(), m.alpha}};
  const Image live = r.render(scene.id, p, s).line_integral;
  Image dsa = live;
  for (std::size_t i = 0; i < dsa.px.size(); ++i) dsa.px[i] -= mask.px[i];

  // One bin: p is linear in the areal densities, so the subtraction is iodine alone.
  const double expected =
      mass_attenuation(Material::iodine, kev) * b.peak_mg_ml() / 1000.0 * 2.4;  // 24 mm chord
  const double centre = at(dsa, p, {20, 45, -20});
  std::printf(
      "iodine through the aorta's centre: %.4f (expected %.4f: %.2f cm^2/g x %.1f mg/ml x 24 mm)\n",
      centre, expected, mass_attenuation(Material::iodine, kev), b.peak_mg_ml());
  EXPECT_NEAR(centre, expected, 0.1 * expected);
  // Nothing where no vessel projects: right of x = -80 mm (patient right) lies no vessel;
  // pixel positions are on the detector, magnified SID / SOD from the vessels' plane.
  const double magnification = 1100.0 / 750.0;
  double outside = 0;
  int counted = 0;
  for (int j = 0; j < dsa.rows; ++j)
    for (int i = 0; i < dsa.cols; ++i) {
      const glm::dvec3 x = p.pixel_centre(i, j);
      if (x.x < -(80 + 5) * magnification) {
        outside = std::max(outside, std::abs(dsa.at(i, j)));
        ++counted;
      }
    }
  std::printf("largest |DSA| over %d pixels where no vessel projects: %.2e\n", counted, outside);
  ASSERT_GT(counted, 1000);
  EXPECT_LT(outside, 1e-6);
  r.remove_bolus_site(scene.id, site);
}

TEST(Beam, TheBolusFillsOnTimeAndWashesOut) {
  const PhantomScene scene;
  Renderer& r = test::renderer();
  r.set_vessels(scene.id, scene.vessels);
  ContrastInjection inj;
  inj.tip_lps = {20, 45, 80};
  inj.start_s = 2.0;
  BolusModel m;  // 150 mm/s
  const Bolus b(scene.vessels, inj, m);
  const int site = r.add_bolus_site(scene.id, b.distance_mm());
  RenderSettings s = fresh();
  s.beam = beam({80.0, 2.5, 0.1, 2.0});
  const Projection p = test::projection(0, 0, 256, scene.volume->grid.box_centre_lps());
  const Image mask = r.render(scene.id, p, s).line_integral;
  s.contrast.boluses = {
      IodineBolus{site, inj.start_s, m.flow_speed_mm_s, b.peak_mg_ml(), b.tau_peak_s(), m.alpha}};
  auto dsa_at = [&](double t, glm::dvec3 x) {
    s.contrast.time_s = t;
    return at(r.render(scene.id, p, s).line_integral, p, x) - at(mask, p, x);
  };
  const glm::dvec3 downstream{20, 45, -70};  // 150 mm down the aorta: arrival at 2 + 1 s
  const double before = dsa_at(2.85, downstream), after = dsa_at(3.6, downstream);
  const double near_early = dsa_at(2.85, {20, 45, 40});  // 40 mm from the tip: filling by then
  std::printf(
      "150 mm downstream: DSA %.4f at 2.85 s, %.4f at 3.6 s; 40 mm downstream at 2.85 s: %.4f\n",
      before, after, near_early);
  EXPECT_EQ(before, 0.0);
  EXPECT_GT(after, 0.05);
  EXPECT_GT(near_early, 0.05);
  s.contrast.time_s = inj.start_s + b.max_distance_mm() / m.flow_speed_mm_s + b.washout_s() + 0.1;
  const Image late = r.render(scene.id, p, s).line_integral;
  double most = 0;
  for (std::size_t i = 0; i < late.px.size(); ++i)
    most = std::max(most, std::abs(late.px[i] - mask.px[i]));
  std::printf("after wash-out (%.2f s): largest |DSA| %.2e\n", s.contrast.time_s, most);
  EXPECT_LT(most, 2e-3 * b.peak_mg_ml() / 50.0);
  r.remove_bolus_site(scene.id, site);
}

TEST(Beam, VesselsGrownInTheRealContrastChestCtFillOnTheGpu) {
  // LIDC-IDRI-0001 was scanned with IV contrast: blood about 377 HU, heart chambers about 390.
  const std::filesystem::path dir =
      std::filesystem::path(test::data_dir()) / "ct" / "chest_ct_lidc_idri_0001";
  if (!std::filesystem::is_directory(dir))
    GTEST_SKIP() << "real CT data absent: " << dir << " (set FLUORO_DATA_DIR)";
  auto ct = std::make_shared<Volume>(load_volume(dir.string()));
  const glm::dvec3 seed{20.3, 60.3, -140.0};  // the descending aorta, beside the spine
  const VesselMap blood = grow_vessels(*ct, seed, 300, 450);
  std::size_t n = 0;
  for (auto l : blood.label) n += l != 0;
  const double ml =
      double(n) * ct->grid.spacing.x * ct->grid.spacing.y * ct->grid.spacing.z / 1000.0;
  std::printf("blood pool grown from the descending aorta (300-450 HU): %zu voxels, %.0f ml\n", n,
              ml);
  EXPECT_GT(ml, 100.0);  // the aorta, the heart's chambers and the great vessels, not the body
  EXPECT_LT(ml, 1000.0);
  Renderer& r = test::renderer();
  const int id = r.add_volume(ct);
  r.set_vessels(id, blood);
  ContrastInjection inj;
  inj.tip_lps = seed;
  inj.rate_ml_s = 15;  // an aortogram
  inj.duration_s = 2;
  BolusModel cardiac;
  cardiac.blood_flow_ml_s = 80;  // the cardiac output the contrast mixes into
  const Bolus b(blood, inj, cardiac);
  const int site = r.add_bolus_site(id, b.distance_mm());
  RenderSettings s = fresh();
  s.beam = beam({80.0, 2.5, 0.1, 2.0});
  const Projection p = test::projection(0, 0, 256, ct->grid.box_centre_lps(), 1100, 750, 400);
  const Image mask = r.render(id, p, s).line_integral;
  s.contrast = Contrast{1.5,
                        {IodineBolus{site, 0.0, b.model().flow_speed_mm_s, b.peak_mg_ml(),
                                     b.tau_peak_s(), b.model().alpha}}};
  const Image live = r.render(id, p, s).line_integral;
  Image dsa = live;
  double peak = 0, lowest = 0;
  for (std::size_t k = 0; k < dsa.px.size(); ++k) {
    dsa.px[k] -= mask.px[k];
    peak = std::max(peak, dsa.px[k]);
    lowest = std::min(lowest, dsa.px[k]);
  }
  std::printf("chest DSA 1.5 s into a 15 ml/s injection: peak %.3f, lowest %.2e\n", peak, lowest);
  EXPECT_GT(peak, 0.3);
  EXPECT_GT(lowest, -1e-4) << "iodine only adds attenuation";
  // The picture, for the docs: build/test-logs/chest-dsa.png.
  std::filesystem::create_directories("test-logs");
  DisplayOptions w;
  w.window_lo = kDsaWindow[0];
  w.window_hi = kDsaWindow[1];
  write_image("test-logs/chest-dsa.png", dsa, Quantity::display, w);
  r.remove_volume(id);
}

TEST(Beam, RefusesWhatItCannotRender) {
  const PhantomScene scene;
  Renderer& r = test::renderer();
  const Projection p = test::projection(0, 0, 32, scene.volume->grid.box_centre_lps());
  RenderSettings s = fresh();
  s.beam = beam({80.0, 2.5, 0.1, 2.0});
  s.method = Method::slices;
  EXPECT_THROW(r.render(scene.id, p, s), std::invalid_argument);
  s.method = Method::raymarch;
  s.contrast.boluses = {IodineBolus{1}};
  EXPECT_THROW(r.render(scene.id, p, s), std::invalid_argument) << "no vessels set";
  VesselMap wrong = scene.vessels;
  wrong.grid.dims.x -= 1;
  EXPECT_THROW(r.set_vessels(scene.id, wrong), std::invalid_argument);
  r.set_vessels(scene.id, scene.vessels);
  EXPECT_THROW(r.render(scene.id, p, s), std::invalid_argument) << "no such site";
}

// set_vessels drops the volume's sites (their fields were over the old box): a frame that still
// names one is refused, not answered with the previous frame's iodine (RenderSettings::
// reuse_unchanged once returned it, as the settings had not changed).
TEST(Beam, NewVesselsRefuseTheOldSitesEvenWhenTheFrameIsUnchanged) {
  const PhantomScene scene;
  Renderer& r = test::renderer();
  r.set_vessels(scene.id, scene.vessels);
  ContrastInjection inj;
  inj.tip_lps = {20, 45, 80};
  const Bolus b(scene.vessels, inj, BolusModel{});
  const int site = r.add_bolus_site(scene.id, b.distance_mm());
  RenderSettings s = fresh();
  s.reuse_unchanged = true;
  s.beam =
      Beam{std::make_shared<SpectralTable>(Spectrum::monochromatic(60)), MaterialModel::from_ct()};
  s.contrast = Contrast{1.0, {IodineBolus{site, 0.0, 150, b.peak_mg_ml(), 1.0, 3.0}}};
  const Projection p = test::projection(0, 0, 32, scene.volume->grid.box_centre_lps());
  EXPECT_FALSE(r.render(scene.id, p, s).reused);
  EXPECT_TRUE(r.render(scene.id, p, s).reused);
  r.set_vessels(scene.id, scene.vessels);
  EXPECT_THROW(r.render(scene.id, p, s), std::invalid_argument)
      << "site " << site << " went with the old vessels";
}

TEST(Beam, RefusalsNameTheSetting) {
  const PhantomScene scene;
  Renderer& r = test::renderer();
  const Projection p = test::projection(0, 0, 32, scene.volume->grid.box_centre_lps());
  auto refused = [&](int id, const Projection& q, const RenderSettings& s) -> InvalidSetting {
    try {
      r.render(id, q, s);
    } catch (const InvalidSetting& e) {
      return e;
    }
    ADD_FAILURE() << "rendered";
    return InvalidSetting("", "");
  };
  RenderSettings s = fresh();
  s.step = 100;
  InvalidSetting e = refused(scene.id, p, s);
  EXPECT_EQ(e.field(), "step");
  EXPECT_STREQ(e.what(), "step must be between 0.01 and 64 voxels");
  EXPECT_EQ(e.reason(), e.what());
  s = fresh();
  s.rays_per_voxel = 17;
  EXPECT_EQ(refused(scene.id, p, s).field(), "rays_per_voxel");
  EXPECT_EQ(refused(scene.id + 1000, p, fresh()).field(), "volume");
  EXPECT_STREQ(refused(scene.id + 1000, p, fresh()).what(),
               ("no volume with id " + std::to_string(scene.id + 1000)).c_str());
  Projection bad = p;
  bad.detector.cols = 0;
  e = refused(scene.id, bad, fresh());
  EXPECT_EQ(e.field(), "detector");
  EXPECT_STREQ(e.what(), "detector-pixels must be between 1 and 8192 on both axes");
  s = fresh();
  s.beam = beam({80.0, 2.5, 0.1, 2.0});
  s.method = Method::slices;
  e = refused(scene.id, p, s);
  EXPECT_EQ(e.field(), "method");
  EXPECT_STREQ(e.what(), "method: a polychromatic beam renders with raymarch only (got slices)");
  EXPECT_EQ(e.reason(), "a polychromatic beam renders with raymarch only (got slices)");
  s = fresh();
  s.contrast.boluses = {IodineBolus{1}};
  e = refused(scene.id, p, s);
  EXPECT_EQ(e.field(), "contrast");
  EXPECT_STREQ(e.what(), "contrast: iodine needs a beam table (RenderSettings::beam)");
  try {
    method_from_string("magic");
    ADD_FAILURE() << "parsed";
  } catch (const InvalidSetting& m) {
    EXPECT_EQ(m.field(), "method");
  }
}

}  // namespace
}  // namespace fluoro
