// The detector and dose model: flat-field noise matches the Poisson model at two dose levels,
// blur keeps the mean, dose scales as it must, bad settings are refused naming the field.
#include <gtest/gtest.h>

#include <malloc.h>

#include <cmath>

#include "fluoro/renderer/attenuation.h"
#include "fluoro/renderer/detector.h"

namespace fluoro {
namespace {

std::pair<double, double> mean_var(const Image& im) {
  double m = 0, v = 0;
  for (double p : im.px) m += p;
  m /= double(im.px.size());
  for (double p : im.px) v += (p - m) * (p - m);
  return {m, v / double(im.px.size() - 1)};
}

TEST(Detector, FlatFieldNoiseFollowsThePoissonModelAtTwoDoses) {
  DetectorModel d;
  d.electronic_sigma = 3.0;
  for (double t : {1.0, 0.2})            // an open field and one behind 1.6 attenuation lengths
    for (double n0 : {400.0, 4000.0}) {  // a low and a ten times higher dose
      const Image flat(256, 256, t);
      const auto [m, v] = mean_var(detect(flat, n0, d, 7));
      // Counts ~ Poisson(n0 t) + N(0, sigma_e): the estimate of t has variance (n0 t + sigma^2) /
      // n0^2.
      const double want_v = (n0 * t + d.electronic_sigma * d.electronic_sigma) / (n0 * n0);
      std::printf("T %.1f, N0 %5.0f: mean %.5f (%.1f), variance %.3e (model %.3e, x%.3f)\n", t, n0,
                  m, t, v, want_v, v / want_v);
      EXPECT_NEAR(m, t, 4 * std::sqrt(want_v / flat.px.size()));
      EXPECT_NEAR(v / want_v, 1.0, 0.03);  // 65536 pixels: the estimate's own spread is ~0.6 %
    }
}

TEST(Detector, BlurKeepsTheMeanAndLowersTheVariance) {
  DetectorModel sharp, blurred;
  sharp.electronic_sigma = blurred.electronic_sigma = 0;
  blurred.psf_sigma_px = 1.0;
  const Image flat(128, 128, 0.5);
  const auto [m0, v0] = mean_var(detect(flat, 1000, sharp, 3));
  const auto [m1, v1] = mean_var(detect(flat, 1000, blurred, 3));
  EXPECT_NEAR(m1, m0, 1e-3);
  // White noise through a unit-sum Gaussian of sigma 1 px keeps about 1/(4 pi sigma^2) of its
  // variance.
  EXPECT_NEAR(v1 / v0, 1.0 / (4 * M_PI), 0.02);
}

TEST(Detector, DoseScalesWithCurrentPulseAndDistance) {
  const TubeSettings t{80, 2.5, 0.1, 1.0};
  const Spectrum s = Spectrum::tube(t);
  Exposure e;
  const DoseRate a = dose_per_frame(s, t, e, 1100, 750, 0.3 * 0.3, 300.0 * 300.0);
  std::printf(
      "80 kVp, 10 mA x 8 ms: %.0f photons per 0.3 mm pixel, %.2f uGy at the IRP, %.1f uGy cm^2 per "
      "frame\n",
      a.photons_per_pixel, a.kerma_irp_ugy, a.dap_ugy_cm2);
  EXPECT_GT(a.photons_per_pixel, 50);  // fluoroscopy: hundreds to thousands per pixel
  EXPECT_LT(a.photons_per_pixel, 1e5);
  e.ma = 20;
  const DoseRate b = dose_per_frame(s, t, e, 1100, 750, 0.09, 90000);
  EXPECT_NEAR(b.kerma_irp_ugy / a.kerma_irp_ugy, 2.0, 1e-12);
  EXPECT_NEAR(b.photons_per_pixel / a.photons_per_pixel, 2.0, 1e-12);
  const DoseRate far = dose_per_frame(s, t, Exposure{}, 1300, 750, 0.09, 90000);
  EXPECT_NEAR(far.photons_per_pixel / a.photons_per_pixel, (1100.0 / 1300) * (1100.0 / 1300),
              1e-12);
  EXPECT_NEAR(far.kerma_irp_ugy, a.kerma_irp_ugy,
              1e-12);  // the IRP moves with the source, not the detector
  EXPECT_GT(kerma_per_fluence(s), 0);
  EXPECT_THROW(dose_per_frame(s, t, Exposure{-1, 8, 0}, 1100, 750, 0.09, 9e4),
               std::invalid_argument);
  EXPECT_THROW(dose_per_frame(s, t, Exposure{10, 8, 0}, 1100, 1200, 0.09, 9e4),
               std::invalid_argument);
  EXPECT_THROW(detect(Image(4, 4, 1.0), 0, DetectorModel{}, 1), std::invalid_argument);
}

// The tube's output follows its filtration (issue 15, item 1): 50 uGy/mAs at 1 m is quoted for
// 80 kVp through 2.5 mm Al; 0.1 mm Cu more leaves 0.499 of the air kerma by this spectrum, and
// 0.467 by TASMIP's (Boone and Seibert, Med. Phys. 24 (1997) 1661): 7 % above, as the anode's
// self-filtration that gives the IEC HVLs below hardens the beam the copper sees (without it,
// 0.456).
// xraylib 4.1 leaks about 32 bytes on each compound call with a NIST name; a session's dose
// model made 175 of them, the 5.6 KiB every session left behind (issue 31's churn). The
// physics asks each compound and energy of xraylib once: a thousand sessions' dose models
// (the tube output, the HVL, the water-equivalent thickness) take no heap.
TEST(Detector, TheDoseModelAskedAgainTakesNoMemory) {
  const TubeSettings t{80, 2.5, 0.1, 1.0};
  const Spectrum s = Spectrum::tube(t);
  const auto model = [&] {
    return dose_per_frame(s, t, Exposure{}, 1100, 750, 0.09, 90000).kerma_irp_ugy + hvl_mm_al(s) +
           water_equivalent_mm(s, 0.1);
  };
  const double first = model();
  const std::size_t before = mallinfo2().uordblks;
  for (int i = 0; i < 1000; ++i) ASSERT_EQ(model(), first);
  const double grown = double(mallinfo2().uordblks) - double(before);
  std::printf("heap after 1000 dose models: %+.0f bytes (9 MB when each asked xraylib)\n", grown);
  EXPECT_LT(grown, 64 * 1024);
}

TEST(Detector, TheTubeOutputFollowsTheFiltration) {
  EXPECT_NEAR(tube_output_ugy_per_mas({80, 2.5, 0, 1.0}), 50.0, 1e-9);
  EXPECT_NEAR(tube_output_ugy_per_mas({100, 2.5, 0, 1.0}), 50.0 * 1.5625, 1e-9);  // kVp^2
  const double cu = tube_output_ugy_per_mas({80, 2.5, 0.1, 1.0}) / 50.0;
  const double al = tube_output_ugy_per_mas({80, 4.5, 0, 1.0}) / 50.0;
  std::printf("80 kVp: 0.1 mm Cu leaves %.3f of the output (TASMIP 0.467), 2 mm Al more %.3f\n", cu,
              al);
  EXPECT_NEAR(cu, 0.467, 0.04);
  EXPECT_LT(al, 1.0);
  EXPECT_GT(al, cu);  // 2 mm Al hardens less than 0.1 mm Cu (about 3.5 mm Al equivalent)
  // The bin width does not move it.
  EXPECT_NEAR(tube_output_ugy_per_mas({80, 2.5, 0.1, 0.5}) / 50.0, cu, 2e-3);
  // Photons and dose per frame follow.
  const TubeSettings open{80, 2.5, 0, 1.0}, filtered{80, 2.5, 0.1, 1.0};
  const DoseRate a = dose_per_frame(Spectrum::tube(open), open, {}, 1100, 750, 0.09, 9e4);
  const DoseRate b = dose_per_frame(Spectrum::tube(filtered), filtered, {}, 1100, 750, 0.09, 9e4);
  EXPECT_NEAR(b.kerma_irp_ugy / a.kerma_irp_ugy, cu, 1e-9);
  EXPECT_LT(b.photons_per_pixel / a.photons_per_pixel, 1.0);
}

// Beam quality (issue 15, item 4): the first HVL with 2.5 mm Al against IEC 61267:2005's RQR
// radiation qualities (RQR4 60 kV 2.19, RQR6 80 kV 3.01, RQR8 100 kV 3.97 mm Al), within 5 %;
// at 80 kVp at least the 2.9 mm Al 21 CFR 1020.30(m)(1) asks of fluoroscopes; and the default
// beam (80 kVp, 2.5 mm Al + 0.1 mm Cu) against SpekPy's 4.43-4.55 mm Al, within 5 %.
TEST(Detector, HalfValueLayersMatchPublishedBeamQualities) {
  const double rqr[3][2] = {{60, 2.19}, {80, 3.01}, {100, 3.97}};
  for (const auto& [kvp, want] : rqr) {
    const double hvl = hvl_mm_al(Spectrum::tube({kvp, 2.5, 0, 0.5}));
    std::printf("%.0f kVp, 2.5 mm Al: HVL %.3f mm Al (RQR %.2f, %+.1f %%)\n", kvp, hvl, want,
                100 * (hvl / want - 1));
    EXPECT_NEAR(hvl / want, 1.0, 0.05) << kvp << " kVp";
  }
  EXPECT_GE(hvl_mm_al(Spectrum::tube({80, 2.5, 0, 0.5})), 2.9);
  const double def = hvl_mm_al(Spectrum::tube({80, 2.5, 0.1, 0.5}));
  std::printf("80 kVp, 2.5 mm Al + 0.1 mm Cu: HVL %.3f mm Al (SpekPy 4.43-4.55)\n", def);
  EXPECT_NEAR(def / 4.49, 1.0, 0.05);
  // Copper hardens: more of it, a larger HVL. A monochromatic beam's is ln 2 / mu_Al: at 60 keV
  // NIST XCOM gives Al mu/rho = 0.2778 cm^2/g (density 2.699), 9.245 mm.
  EXPECT_GT(hvl_mm_al(Spectrum::tube({80, 2.5, 0.3, 0.5})), def);
  EXPECT_NEAR(hvl_mm_al(Spectrum::monochromatic(60)), std::log(2.0) / (0.2778 * 2.699 / 10),
              0.01 * 9.245);
}

TEST(Detector, ShuttersStopThePrimaryAndScatterFollowsItsRatio) {
  const Image p(200, 100, 1.0);  // I/I0 = e^-1 everywhere
  Acquisition a;
  a.scatter.spr = 0.5;
  const Image open = acquire(p, a, 1.0, 1);
  // A uniform field: S / P = spr over the measuring area; nothing scatters from beyond the
  // image, so its centre sees a little more than the area's mean and its edges less.
  const double centre = std::exp(-open.at(100, 50)) / std::exp(-1.0) - 1.0;
  std::printf("uniform field: scatter / primary %.4f (spr 0.5)\n", centre);
  EXPECT_GT(centre, 0.5);
  EXPECT_LT(centre, 0.55);
  a.collimation = {0.3, 0.3, 0.0, 0.0};  // a 40 % wide field
  const Image narrow = acquire(p, a, 1.0, 1);
  const double narrow_spr = std::exp(-narrow.at(100, 50)) / std::exp(-1.0) - 1.0;
  std::printf("40 %% field: scatter / primary %.4f at its centre; behind a shutter I/I0 %.4f\n",
              narrow_spr, std::exp(-narrow.at(5, 50)));
  // The ratio is held over the measuring area (the field's size enters through the SPR the
  // scatter model gives, estimate_scatter), so the centre is near it; the edges get less.
  EXPECT_GT(narrow_spr, 0.5);
  EXPECT_LT(narrow_spr, 0.55);
  EXPECT_LT(std::exp(-narrow.at(61, 50)) / std::exp(-1.0) - 1.0, 0.9 * narrow_spr);
  // Behind the shutters only scatter arrives, far less than the field's signal.
  EXPECT_LT(std::exp(-narrow.at(5, 50)), 0.1 * std::exp(-1.0));
  a.scatter.spr = 0;
  const Image dark = acquire(p, a, 1.0, 1);
  EXPECT_NEAR(dark.at(5, 50), -std::log(1e-6), 1e-9);
  EXPECT_NEAR(dark.at(100, 50), 1.0, 1e-12);
  const auto w = field_window(dark, a.collimation);
  EXPECT_NEAR(w[1], 1.0, 1e-12) << "the window ignores the shuttered pixels";
  a.collimation.left = 0.6;
  EXPECT_THROW(acquire(p, a, 1.0, 1), std::invalid_argument);
}

TEST(Detector, AutomaticBrightnessFollowsADoseRateCurve) {
  // A synthetic tube and patient: signal = 100 photons per mA at 8 ms, times (kVp / 80)^3,
  // times what the copper leaves (e^(-1.5 cu_mm)), times the transmission T of the anatomy.
  auto signal = [](const AbcState& s, double t) {
    return 100.0 * s.ma * (s.pulse_ms / 8.0) * std::pow(s.kvp / 80.0, 3) *
           std::exp(-1.5 * s.cu_mm) * t;
  };
  const double target = 1000;
  auto settle = [&](double t, const AbcLimits& l, bool reachable = true) {
    AbcState s;
    for (int frame = 0; frame < 120; ++frame) s = abc_step(s, signal(s, t), target, l);
    std::printf("T %.3f%s: %.0f kVp, %.1f mA, %.1f ms, %.1f mm Cu, signal %.0f (target %.0f)\n", t,
                l.dose_capped ? " (dose capped at 20 mA)" : "", s.kvp, s.ma, s.pulse_ms, s.cu_mm,
                signal(s, t), target);
    if (reachable) EXPECT_NEAR(signal(s, t), target, 0.05 * target);
    const AbcState again = abc_step(s, signal(s, t), target, l);  // settled: no move left
    EXPECT_EQ(again.kvp, s.kvp);
    EXPECT_EQ(again.pulse_ms, s.pulse_ms);
    EXPECT_EQ(again.cu_mm, s.cu_mm);
    EXPECT_NEAR(again.ma, s.ma, 1e-6 * s.ma);
    return s;
  };
  // Thin: current to spare, so kVp comes down toward the curve's knee (70) until mA is back
  // above a quarter of its range.
  const AbcState thin = settle(1.0, {});
  EXPECT_LT(thin.kvp, 80);
  EXPECT_GE(thin.kvp, 70);
  EXPECT_GE(thin.ma, 0.25 * AbcLimits{}.ma_max);
  // Very thin: at the least current, all the copper, the shortest pulse, then a lower kVp.
  const AbcState very_thin = settle(50.0, {});
  EXPECT_DOUBLE_EQ(very_thin.cu_mm, 0.9);
  EXPECT_DOUBLE_EQ(very_thin.pulse_ms, AbcLimits{}.pulse_ms_min);
  EXPECT_LT(very_thin.kvp, 80);
  // Thick: at the most current, a longer pulse, then no copper, then kVp.
  const AbcState thick = settle(0.1, {});
  EXPECT_DOUBLE_EQ(thick.ma, AbcLimits{}.ma_max);
  EXPECT_DOUBLE_EQ(thick.pulse_ms, AbcLimits{}.pulse_ms_max);
  EXPECT_DOUBLE_EQ(thick.cu_mm, 0.0);
  EXPECT_GT(thick.kvp, 80);
  // Under the dose-rate cap, pulse and copper would only raise the dose rate: kVp alone moves.
  AbcLimits capped;
  capped.ma_max = 20;
  capped.dose_capped = true;
  const AbcState held = settle(0.1, capped, false);  // the cap leaves the image dark
  EXPECT_DOUBLE_EQ(held.pulse_ms, 8.0);
  EXPECT_DOUBLE_EQ(held.cu_mm, 0.1);
  EXPECT_DOUBLE_EQ(held.kvp, AbcLimits{}.kvp_max);
  EXPECT_LT(signal(held, 0.1), target);
  // The same path both ways: after the thick patient, the thin one comes back down the curve
  // (kVp to the knee, then copper in) and settles at the dose it settles at from rest, within
  // what mA's band (a quarter to all of its range) leaves open.
  AbcState back = thick;
  for (int frame = 0; frame < 200; ++frame) back = abc_step(back, signal(back, 1.0), target);
  std::printf("thick, then thin: %.0f kVp, %.1f mA, %.1f ms, %.1f mm Cu\n", back.kvp, back.ma,
              back.pulse_ms, back.cu_mm);
  EXPECT_NEAR(signal(back, 1.0), target, 0.05 * target);
  EXPECT_LE(back.kvp, 70);
  auto output = [](const AbcState& s) {  // the tube's output, as the dose rate goes
    return s.ma * s.pulse_ms * std::pow(s.kvp / 80.0, 2) * std::exp(-1.5 * s.cu_mm);
  };
  std::printf("dose, thick then thin / thin from rest: %.3f\n", output(back) / output(thin));
  EXPECT_NEAR(output(back) / output(thin), 1.0, 0.25);
  // A copper value off the wheel moves to the step on the side it moves to.
  AbcState off_wheel;
  off_wheel.kvp = 70;  // at the knee: brighter takes copper in
  off_wheel.cu_mm = 0.33;
  off_wheel.ma = 1;
  EXPECT_DOUBLE_EQ(abc_step(off_wheel, 1000, 1000).cu_mm, 0.6);
  off_wheel.cu_mm = 0.07;
  off_wheel.ma = 50;
  off_wheel.pulse_ms = 12;  // dark at the most current and pulse: copper out
  EXPECT_DOUBLE_EQ(abc_step(off_wheel, 100, 1000).cu_mm, 0.0);
  EXPECT_THROW(abc_step({}, 10, 0), std::invalid_argument);
  EXPECT_EQ(central_signal(Image(8, 8, 0.0), 500, {}), 500);
}

// The anti-scatter grid (issue 15, item 6): the dose's photons are the primary behind it.
TEST(Detector, TheGridStopsPartOfThePrimary) {
  const TubeSettings t{80, 2.5, 0.1, 1.0};
  const Spectrum s = Spectrum::tube(t);
  DetectorModel with, without;
  without.grid.present = false;
  const DoseRate a = dose_per_frame(s, t, Exposure{}, 1100, 750, 0.09, 9e4, with);
  const DoseRate b = dose_per_frame(s, t, Exposure{}, 1100, 750, 0.09, 9e4, without);
  EXPECT_NEAR(a.photons_per_pixel / b.photons_per_pixel, 0.72, 1e-12);
  EXPECT_DOUBLE_EQ(a.kerma_irp_ugy, b.kerma_irp_ugy);  // the patient's dose is the same
}

// The scatter model (scatter.h; docs/PHYSICS.md, "Scatter"), fitted to the photon Monte Carlo
// (test_monte_carlo holds it against a live run). Here: a frame's superposition on a uniform
// slab is the slab's closed form, and the SPR moves with thickness, air gap, field, a body that
// fills half the field, and the grid as transport says.
namespace {
// A uniform slab of `water_mm` filling a square field of `field_mm` on a 400 mm detector of
// 200 pixels (the rest shuttered), its centre `centre_mm` from the detector.
ScatterEstimate slab(double water_mm, double centre_mm, double field_mm, bool grid,
                     bool side_empty = false, int pixels = 200) {
  const Spectrum s = Spectrum::tube({80, 2.5, 0.0, 1.0});
  double through = 0, total = 0;
  for (std::size_t b = 0; b < s.kev.size(); ++b) {
    through +=
        s.fluence[b] * std::exp(-Attenuation::water_linear_kev(s.kev[b]).mu_water() * water_mm);
    total += s.fluence[b];
  }
  Image p(pixels, pixels, -std::log(through / total));
  if (side_empty)  // air over the left side, outside the measuring area
    for (int j = 0; j < p.rows; ++j)
      for (int i = 0; i < p.cols / 4; ++i) p.at(i, j) = 0;
  ScatterScene scene;
  scene.centre_to_detector_mm = centre_mm;
  scene.pixel_mm = 400.0 / pixels;
  const double side = 0.5 * (1 - field_mm / 400);
  scene.collimation = {side, side, side, side};
  scene.grid.present = grid;
  return estimate_scatter(p, s, scene);
}
}  // namespace

TEST(Detector, ScatterFollowsThicknessGapFieldAndGrid) {
  // The frame's superposition on a 64-block grid is the slab's closed form.
  for (double t : {100.0, 200.0, 300.0})
    for (double gap : {20.0, 250.0})
      for (double field : {100.0, 300.0}) {
        const ScatterEstimate e = slab(t, gap + t / 2, field, false);
        std::printf(
            "slab %3.0f mm, gap %3.0f, field %3.0f: SPR %.3f (closed form %.3f), "
            "geometric grid %.4f (%.4f)\n",
            t, gap, field, e.spr, slab_spr(t, gap, field, false), e.spr_grid_geometric,
            slab_spr(t, gap, field, true));
        EXPECT_NEAR(e.water_mm, t, 0.5);
        EXPECT_NEAR(e.gap_mm, gap, 0.5);
        EXPECT_NEAR(e.spr / slab_spr(t, gap, field, false), 1, 0.05);
        EXPECT_NEAR(e.spr_grid_geometric / slab_spr(t, gap, field, true), 1, 0.05);
      }
  // Thicker scatters more, a gap less, a larger field more (the Monte Carlo's figures at 80 kVp
  // in photons: 1.52, 3.81 and 7.10 behind 100, 200, 300 mm at 300 mm and 20 mm; 1.47 at
  // 230 mm; 1.34 at 100 mm).
  EXPECT_NEAR(slab_spr(100, 20, 300, false), 1.52, 0.15 * 1.52);
  EXPECT_NEAR(slab_spr(200, 20, 300, false), 3.81, 0.15 * 3.81);
  EXPECT_NEAR(slab_spr(300, 20, 300, false), 7.10, 0.15 * 7.10);
  EXPECT_NEAR(slab_spr(200, 230, 300, false), 1.47, 0.15 * 1.47);
  EXPECT_NEAR(slab_spr(200, 20, 100, false), 1.34, 0.15 * 1.34);
  // At 1024^2 pixels (blocks of 16, sampled every 4th pixel each way) the same.
  const ScatterEstimate fine = slab(200, 350, 300, true, true, 1024),
                        coarse = slab(200, 350, 300, true, true, 200);
  std::printf("1024^2: SPR %.4f, at 200^2 %.4f\n", fine.spr, coarse.spr);
  EXPECT_NEAR(fine.spr / coarse.spr, 1, 0.02);
  // A body that leaves a quarter of the field: its air scatters nothing, so the centre gets less.
  const ScatterEstimate full = slab(200, 350, 400, false), part = slab(200, 350, 400, false, true);
  std::printf("a quarter of the field air: SPR %.3f, full %.3f\n", part.spr, full.spr);
  EXPECT_LT(part.spr, 0.9 * full.spr);
  EXPECT_GT(part.spr, 0.6 * full.spr);
  // Behind the grid: its geometry, plus the lamellae's penetration that makes up T_s / T_p at
  // IEC 60627's reference (200 mm, 300 mm field, 20 mm gap).
  const ScatterEstimate ref = slab(200, 120, 300, true);
  EXPECT_NEAR(ref.spr / ref.spr_no_grid, 0.12 / 0.72, 0.01);
  EXPECT_LT(ref.spr_grid_geometric, 0.5 * ref.spr);
  EXPECT_DOUBLE_EQ(ref.model.spr, ref.spr);
  EXPECT_EQ(slab(0, 350, 300, false).spr, 0.0);
  // Hostile inputs are named.
  const Spectrum beam = Spectrum::tube({80, 2.5, 0.0, 1.0});
  ScatterScene bad;
  EXPECT_THROW(estimate_scatter(Image{}, beam, bad), std::invalid_argument);
  bad.centre_to_detector_mm = NAN;
  EXPECT_THROW(estimate_scatter(Image(8, 8, 1.0), beam, bad), std::invalid_argument);
  Image nan(8, 8, 1.0);
  nan.at(3, 3) = NAN;
  EXPECT_TRUE(std::isfinite(estimate_scatter(nan, beam, ScatterScene{}).spr));
  EXPECT_THROW(slab_spr(-1, 20, 300, false), std::invalid_argument);
  EXPECT_THROW(slab_spr(NAN, 20, 300, false), std::invalid_argument);
  EXPECT_THROW(slab_spr(200, 20, 0, false), std::invalid_argument);
  // The water-equivalent thickness inverts the spectrum's transmission through water.
  const Spectrum s = Spectrum::tube({80, 2.5, 0.1, 1.0});
  for (double mm : {0.0, 50.0, 200.0, 350.0}) {
    double through = 0;
    for (std::size_t b = 0; b < s.kev.size(); ++b)
      through += s.fluence[b] * std::exp(-Attenuation::water_linear_kev(s.kev[b]).mu_water() * mm);
    EXPECT_NEAR(water_equivalent_mm(s, through), mm, 1e-3) << mm << " mm";
  }
  const Spectrum one = Spectrum::monochromatic(60);
  EXPECT_NEAR(water_equivalent_mm(one, std::exp(-0.0206 * 100)), 100, 1.0);
  EXPECT_THROW(water_equivalent_mm(s, 0), std::invalid_argument);
  EXPECT_THROW(water_equivalent_mm(s, 1.5), std::invalid_argument);
}

// acquire() scales the blurred scatter so the measuring area sees S / P = spr exactly, in a
// small field too, where the blur loses scatter past the field's edges.
TEST(Detector, ScatterRatioHoldsOverTheMeasuringArea) {
  Image p(200, 200, 2.0);
  for (int j = 0; j < 200; ++j)
    for (int i = 0; i < 200; ++i) p.at(i, j) = 1.5 + 0.5 * std::sin(i * 0.05) * std::cos(j * 0.04);
  for (const Collimation c : {Collimation{}, Collimation{0.3, 0.3, 0.35, 0.2}}) {
    Acquisition a;
    a.collimation = c;
    a.scatter.spr = 0.7;
    const Image out = acquire(p, a, 1.0, 1);
    const double total = central_signal(out, 1.0, c), primary = central_signal(p, 1.0, c);
    std::printf("field %.0f %%: S / P over the measuring area %.6f (spr 0.7)\n",
                100 * c.open_share(), total / primary - 1);
    EXPECT_NEAR(total / primary - 1, 0.7, 1e-9);
  }
}

// The DSA window follows the signal (issue 15, item 5): it widens with the iodine, never
// narrows within a run (no flicker as the bolus washes out), and starts again at a new mask.
TEST(Detector, TheDsaWindowFollowsTheSignal) {
  DsaWindow w;
  const Image empty(100, 100, 0.0);
  auto at_start = w.update(empty, {});
  EXPECT_DOUBLE_EQ(at_start[1], kDsaWindow[1]);
  EXPECT_DOUBLE_EQ(at_start[0], -kDsaWindow[1] / 15);
  Image filled(100, 100, 0.0);
  for (int j = 0; j < 100; ++j)
    for (int i = 70; i < 90; ++i) filled.at(i, j) = 2.4;  // 20 % of the field: an aorta
  const auto full = w.update(filled, {});
  EXPECT_NEAR(full[1], 1.1 * 2.4, 1e-12);
  EXPECT_NEAR(full[0], -1.1 * 2.4 / 15, 1e-12);
  EXPECT_EQ(w.update(empty, {}), full) << "washing out does not narrow it";
  // Behind the shutters does not count.
  w.reset();
  const Collimation off_aorta{0.0, 0.35, 0.0, 0.0};  // the open field ends left of it
  EXPECT_DOUBLE_EQ(w.update(filled, off_aorta)[1], kDsaWindow[1]);
  w.reset();
  EXPECT_DOUBLE_EQ(w.update(empty, {})[1], kDsaWindow[1]);
}

}  // namespace
}  // namespace fluoro
