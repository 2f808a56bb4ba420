// The photon Monte Carlo (monte_carlo.h): its primary is the Beer-Lambert integral of the voxels
// (siddon) within its own statistical error, its scattering angles follow xraylib's differential
// cross sections, its SPR behind water is the published one, and hostile settings are refused.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <numbers>
#include <string>
#include <vector>

#include "fluoro/renderer/attenuation.h"
#include "fluoro/renderer/detector.h"
#include "fluoro/renderer/monte_carlo.h"
#include "fluoro/renderer/phantom.h"
#include "fluoro/renderer/reference.h"
#include "monte_carlo_sampling.h"

#include <xraylib/xraylib.h>

namespace fluoro {
namespace {

Projection view(double primary, int pixels, glm::dvec3 iso, double sid, double sod, double mm) {
  CArmPose pose;
  pose.primary_deg = primary;
  pose.sid_mm = sid;
  pose.sod_mm = sod;
  return Projection::from(pose, Detector{mm, mm, pixels, pixels}, iso);
}

TEST(MonteCarlo, ItsPrimaryIsTheVoxelsLineIntegralWithinItsError) {
  const Phantom ph = Phantom::thorax();
  const Volume v = ph.voxelize(Phantom::grid({64, 64, 60}, glm::dvec3(0.0)));
  const Projection p = view(30, 24, v.grid.box_centre_lps(), 1100, 750, 360);
  McSettings m;
  m.photons = 3e6;
  const McResult r = monte_carlo(v, p, Spectrum::monochromatic(60), m);
  // Its photons land anywhere in a pixel (15 mm): the truth is the transmission averaged over
  // the pixel, here over 8 x 8 siddon rays in each.
  constexpr int kSub = 8;
  const Projection fine = view(30, 24 * kSub, v.grid.box_centre_lps(), 1100, 750, 360);
  const Image line = render_siddon(v, fine, Attenuation::materials(m.materials, 60));
  const int pixels_all = p.detector.cols * p.detector.rows;
  const double n0 = m.photons / pixels_all;  // photons an open pixel gets
  double sum = 0, sum2 = 0, worst = 0, stated = 0;
  int pixels = 0;
  for (int j = 0; j < p.detector.rows; ++j)
    for (int i = 0; i < p.detector.cols; ++i) {
      double truth = 0;
      for (int b = 0; b < kSub; ++b)
        for (int a = 0; a < kSub; ++a)
          truth += std::exp(-line.at(i * kSub + a, j * kSub + b)) / (kSub * kSub);
      // The error due: binomial for the n0 photons an open pixel gets (the estimate's own
      // sigma, from a handful of counts behind the spine, would make low counts look wrong).
      const double due = std::sqrt(truth * (1 - truth) / n0);
      const double z = (r.open.primary.at(i, j) - truth) / due;
      sum += z, sum2 += z * z, worst = std::max(worst, std::abs(z));
      stated += r.open.primary_sigma.at(i, j) / due / pixels_all;
      ++pixels;
    }
  const double mean = sum / pixels, rms = std::sqrt(sum2 / pixels);
  std::printf(
      "%.0f histories in %.1f s: primary against siddon, z mean %.3f, rms %.3f, worst %.2f "
      "over %d pixels; its stated sigma %.3f of the binomial one\n",
      r.histories, r.seconds, mean, rms, worst, pixels, stated);
  EXPECT_LT(std::abs(mean), 4.0 / std::sqrt(pixels));  // a bias shows as a mean z away from 0
  EXPECT_NEAR(rms, 1.0, 0.12);                         // and the errors are the ones it states
  EXPECT_LT(worst, 4.5);
  EXPECT_NEAR(stated, 1.0, 0.05);
}

// xraylib's differential cross section (cm^2/g/sr) of the compound at theta; 0 where its tables
// end (S(q) below q = 0.001/A, where the Monte Carlo takes S as 0).
double dcs(detail::Scatter kind, const char* nist, double kev, double theta) {
  xrl_error* err = nullptr;
  const double v = kind == detail::Scatter::compton ? DCS_Compt_CP(nist, kev, theta, &err)
                                                    : DCS_Rayl_CP(nist, kev, theta, &err);
  if (err) {
    xrl_clear_error(&err);
    return 0.0;
  }
  return v;
}

TEST(MonteCarlo, ItsScatteringAnglesFollowXraylibsCrossSections) {
  // 2e5 draws in 45 bins of 4 degrees against the bins' shares of dsigma/dOmega 2 pi sin(t) dt
  // (40 midpoints a bin): a chi-square per degree of freedom near 1 (above 2 has p < 1e-4).
  constexpr int kDraws = 200000, kBins = 45, kSub = 40;
  const double width = std::numbers::pi / kBins;
  for (const auto kind : {detail::Scatter::compton, detail::Scatter::rayleigh})
    for (const bool bone : {false, true})
      for (const double kev : {30.0, 80.0}) {
        const char* nist = bone ? "Bone, Cortical (ICRP)" : "Tissue, Soft (ICRP)";
        std::vector<double> out_kev;
        const std::vector<double> c = detail::scatter_cosines(kind, bone, kev, kDraws, 7, &out_kev);
        std::vector<double> seen(kBins), due(kBins);
        for (double x : c) seen[std::min(kBins - 1, int(std::acos(x) / width))] += 1;
        double total = 0;
        for (int b = 0; b < kBins; ++b) {
          for (int k = 0; k < kSub; ++k) {
            const double t = (b + (k + 0.5) / kSub) * width;
            due[b] += dcs(kind, nist, kev, t) * std::sin(t) * width / kSub;
          }
          total += due[b];
        }
        double chi2 = 0;
        int dof = -1;
        for (int b = 0; b < kBins; ++b) {
          const double expected = due[b] / total * kDraws;
          if (expected < 5) continue;
          chi2 += (seen[b] - expected) * (seen[b] - expected) / expected;
          ++dof;
        }
        // Compton's energy is the Compton formula's at the drawn angle; Rayleigh keeps it.
        double worst = 0;
        for (std::size_t i = 0; i < c.size(); ++i) {
          const double e =
              kind == detail::Scatter::compton ? kev / (1 + kev / 510.99895 * (1 - c[i])) : kev;
          worst = std::max(worst, std::abs(out_kev[i] - e));
        }
        std::printf("%s in %s at %.0f keV: chi2 / dof %.2f (%d dof), energy off by %.2g keV\n",
                    kind == detail::Scatter::compton ? "Compton" : "Rayleigh", nist, kev,
                    chi2 / dof, dof, worst);
        EXPECT_GT(dof, 10);
        EXPECT_LT(chi2 / dof, 2.0);
        EXPECT_LT(worst, 1e-9);
      }
}

// A 500 mm square water slab across an AP view, its exit face 20 mm before the detector (SID
// 1000 mm, a 300 mm detector of 30 x 30 pixels): the SPR over the field's central quarter.
struct SlabSpr {
  double open, grid;
};
SlabSpr mc_slab_spr(double water_mm, double field_mm, double kvp) {
  const Volume v = slab_volume({500, water_mm, 500}, {25, 5, 25}, 0);
  const Projection p = view(0, 30, {0, 0, 0}, 1000, 1000 - water_mm / 2 - 20, 300);
  McSettings m;
  m.photons = 1e6;
  m.field_w_mm = m.field_h_mm = field_mm;
  TubeSettings t;
  t.kvp = kvp;
  const McResult r = monte_carlo(v, p, Spectrum::tube(t), m);
  const double share = 0.5 * field_mm / 300;
  return {central_spr(r.open, share), central_spr(r.grid, share)};
}

TEST(MonteCarlo, WaterSlabsScatterAsPublished) {
  // The published SPRs without a grid the renderer's model was fitted to (80 kVp, 300 x 300 mm
  // at the detector; docs/PHYSICS.md, "Scatter"): about 1.5 and 4 behind 100 and 200 mm, read
  // off curves to about 20 %. The Monte Carlo scores energy (an energy-integrating detector),
  // which weighs the softer scatter less than a photon or exposure count does.
  const SlabSpr t100 = mc_slab_spr(100, 300, 80), t200 = mc_slab_spr(200, 300, 80);
  const SlabSpr small = mc_slab_spr(200, 100, 80);
  std::printf(
      "SPR 80 kVp, 300 mm field: %.2f behind 100 mm, %.2f behind 200 mm (100 mm field "
      "%.2f); behind the grid %.3f, %.3f (T_s / T_p %.3f, %.3f)\n",
      t100.open, t200.open, small.open, t100.grid, t200.grid, t100.grid / t100.open,
      t200.grid / t200.open);
  EXPECT_NEAR(t100.open, 1.5, 0.25 * 1.5);
  EXPECT_NEAR(t200.open, 4.0, 0.25 * 4.0);
  EXPECT_LT(small.open, 0.6 * t200.open);  // a smaller field scatters less
  // A 15:1 grid's geometric acceptance passes a few per cent of the scatter per primary.
  for (const SlabSpr& s : {t100, t200}) {
    EXPECT_GT(s.grid / s.open, 0.02);
    EXPECT_LT(s.grid / s.open, 0.15);
  }
}

TEST(MonteCarlo, ASlabScattersAlikeInEveryView) {
  // The same 200 mm of water across the beam, seen AP (the slab's thickness along y) and
  // lateral (along x), the same gap and field: the transport and the detector's frame must not
  // depend on the view. Photon counts, 80 kVp, 300 mm field, 10^6 photons (SPR error ~1 %).
  TubeSettings t;
  const Spectrum s = Spectrum::tube(t);
  McSettings m;
  m.photons = 1e6;
  m.score = McScore::photons;
  m.field_w_mm = m.field_h_mm = 300;
  const double sod = 1100 - 100 - 230;
  double spr[2];
  for (int lateral = 0; lateral < 2; ++lateral) {
    const Volume v = lateral ? slab_volume({200, 500, 500}, {5, 25, 25}, 0)
                             : slab_volume({500, 200, 500}, {25, 5, 25}, 0);
    const McResult r = monte_carlo(v, view(lateral ? 90 : 0, 30, {0, 0, 0}, 1100, sod, 300), s, m);
    spr[lateral] = central_spr(r.open, 0.5);
  }
  std::printf("SPR AP %.3f, lateral %.3f\n", spr[0], spr[1]);
  EXPECT_NEAR(spr[1] / spr[0], 1.0, 0.05);
}

TEST(MonteCarlo, TheScatterModelMatchesItOnWaterSlabs) {
  // The scatter model (scatter.h) was fitted to this Monte Carlo; held here against a live run
  // at three corners of the fit (photon counts, 80 kVp, SID 1100, 400 mm detector), without the
  // grid and behind its geometry: within 15 % (the fit's rms is 3-5 %, each run's error ~2 %).
  TubeSettings tube;
  const Spectrum s = Spectrum::tube(tube);
  struct Case {
    double water, gap, field;
  };
  for (const Case k : {Case{100, 20, 300}, Case{200, 230, 100}, Case{300, 120, 400}}) {
    const Volume v = slab_volume({500, k.water, 500}, {25, 5, 25}, 0);
    McSettings m;
    m.photons = 1e6;
    m.score = McScore::photons;
    m.field_w_mm = m.field_h_mm = k.field;
    const McResult r =
        monte_carlo(v, view(0, 40, {0, 0, 0}, 1100, 1100 - k.gap - k.water / 2, 400), s, m);
    const double share = 0.5 * k.field / 400;
    const double open = central_spr(r.open, share), grid = central_spr(r.grid, share);
    const double model = slab_spr(k.water, k.gap, k.field, false),
                 model_grid = slab_spr(k.water, k.gap, k.field, true);
    std::printf(
        "%.0f mm, gap %.0f, field %.0f: SPR MC %.3f, model %.3f; grid MC %.4f, model %.4f\n",
        k.water, k.gap, k.field, open, model, grid, model_grid);
    EXPECT_NEAR(model / open, 1, 0.15);
    EXPECT_NEAR(model_grid / grid, 1, 0.15);
  }
}

TEST(MonteCarlo, TheScatterModelIsCheckedOnTheExactPrimary) {
  // Behind 200 mm of water (80 kVp): the exact polychromatic primary is what the Monte Carlo's
  // unscattered photons count, the model's thickness is the slab's, its SPR is the slab's
  // closed form, and the fitted kernel is a width in range.
  const Volume slab = slab_volume({500, 200, 500}, {25, 5, 25}, 0);
  const Projection p = view(0, 30, {0, 0, 0}, 1000, 1000 - 100 - 20, 300);
  McSettings m;
  m.photons = 2e6;
  const Spectrum s = Spectrum::tube(TubeSettings{});
  const ScatterCheck c = check_scatter_model(slab, p, s, m, false);
  double mc = 0, exact = 0, var = 0;
  for (int j = 10; j < 20; ++j)
    for (int i = 10; i < 20; ++i) {
      mc += c.mc.open.primary.at(i, j), exact += c.primary.at(i, j);
      var += c.mc.open.primary_sigma.at(i, j) * c.mc.open.primary_sigma.at(i, j);
    }
  const double z = (mc - exact) / std::sqrt(var);
  std::printf(
      "slab: water-equivalent %.1f mm, gap %.1f mm, SPR model %.2f, MC %.2f, kernel fitted %.0f "
      "mm; the MC's primary against the exact one z %.2f\n",
      c.water_mm, c.gap_mm, c.model_spr, c.mc_spr, c.fit_sigma_mm, z);
  EXPECT_LT(std::abs(z), 4.0);
  EXPECT_NEAR(c.water_mm, 200, 10);  // ICRP soft tissue at 1 g/cm^3 against water
  EXPECT_NEAR(c.gap_mm, 20, 5);
  EXPECT_NEAR(c.model_spr / slab_spr(c.water_mm, c.gap_mm, 300, false), 1, 0.05);
  EXPECT_NEAR(c.model_spr / c.mc_spr, 1, 0.15);
  EXPECT_NEAR(c.mc_spr, central_spr(c.mc.open, 0.5), 1e-12);
  EXPECT_GE(c.fit_sigma_mm, 10);
  EXPECT_LE(c.fit_sigma_mm, 400);
  // On the phantom, AP, without and behind the grid: PHYSICS.md's figures at 1e7 photons and
  // 128 voxels a side, here at 1e6 and 64.
  const Phantom ph = Phantom::thorax();
  const Volume v = ph.voxelize(Phantom::grid({64, 64, 60}, glm::dvec3(0.0)));
  m.photons = 1e6;
  for (bool grid : {false, true}) {
    const ScatterCheck t =
        check_scatter_model(v, view(0, 32, v.grid.box_centre_lps(), 1100, 750, 400), s, m, grid);
    std::printf("phantom AP%s: SPR model %.3f, MC %.3f; MAPE %.1f %%, ZNCC %.4f, SSIM %.3f\n",
                grid ? ", grid" : "", t.model_spr, t.mc_spr, 100 * t.mape, t.zncc, t.ssim);
    EXPECT_GT(t.zncc, 0.99);
    EXPECT_GT(t.ssim, 0.9);
  }
}

TEST(MonteCarlo, RefusesHostileSettingsNamingThem) {
  const Volume v = slab_volume({100, 100, 100}, {10, 10, 10}, 0);
  const Projection p = view(0, 8, {0, 0, 0}, 1000, 700, 300);
  const Spectrum s = Spectrum::monochromatic(60);
  auto refused = [&](const char* field, auto&& change) {
    McSettings m;
    m.photons = 1e4;
    Volume vv = v;
    Spectrum ss = s;
    Projection pp = p;
    change(m, vv, ss, pp);
    try {
      monte_carlo(vv, pp, ss, m);
      ADD_FAILURE() << field << " was not refused";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
    }
  };
  using S = McSettings;
  refused("photons", [](S& m, Volume&, Spectrum&, Projection&) { m.photons = 1e11; });
  refused("photons", [](S& m, Volume&, Spectrum&, Projection&) { m.photons = NAN; });
  refused("photons", [](S& m, Volume&, Spectrum&, Projection&) { m.photons = 10; });
  refused("spectrum", [](S&, Volume&, Spectrum& sp, Projection&) { sp = Spectrum{}; });
  refused("spectrum", [](S&, Volume&, Spectrum& sp, Projection&) { sp.fluence = {0.0}; });
  refused("spectrum", [](S&, Volume&, Spectrum& sp, Projection&) { sp.fluence = {NAN}; });
  refused("spectrum energy", [](S&, Volume&, Spectrum& sp, Projection&) { sp.kev = {0.1}; });
  refused("volume", [](S&, Volume& vol, Spectrum&, Projection&) { vol.hu.pop_back(); });
  refused("volume", [](S&, Volume& vol, Spectrum&, Projection&) {
    vol.grid.dims = {2048, 2048, 1024};  // 2^32 voxels: refused before any is read
  });
  refused("detector pixels",
          [](S&, Volume&, Spectrum&, Projection& pr) { pr.detector.cols = 4096; });
  refused("field width", [](S& m, Volume&, Spectrum&, Projection&) { m.field_w_mm = 1e6; });
  refused("grid ratio", [](S& m, Volume&, Spectrum&, Projection&) { m.grid.ratio = -1; });
  // An all-air volume is no attack: every photon reaches the detector unscattered.
  McSettings m;
  m.photons = 1e4;
  const McResult air = monte_carlo(slab_volume({100, 100, 100}, {10, 10, 10}, -1024), p, s, m);
  EXPECT_EQ(air.interactions, 0u);
  EXPECT_NEAR(air.open.primary.at(4, 4), 1.0, 5 * air.open.primary_sigma.at(4, 4) + 0.05);
}

}  // namespace
}  // namespace fluoro
