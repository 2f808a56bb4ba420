// The detector and dose model: flat-field noise matches the Poisson model at two dose levels,
// blur keeps the mean, dose scales as it must, bad settings are refused naming the field.
#include <gtest/gtest.h>

#include <cmath>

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
  // A uniform field: S / P = spr far from the edges (the blur clamps at the image border).
  const double centre = std::exp(-open.at(100, 50)) / std::exp(-1.0) - 1.0;
  std::printf("uniform field: scatter / primary %.4f (spr 0.5)\n", centre);
  EXPECT_NEAR(centre, 0.5, 0.01);
  a.collimation = {0.3, 0.3, 0.0, 0.0};  // a 40 % wide field
  const Image narrow = acquire(p, a, 1.0, 1);
  const double narrow_spr = std::exp(-narrow.at(100, 50)) / std::exp(-1.0) - 1.0;
  std::printf("40 %% field: scatter / primary %.4f at its centre; behind a shutter I/I0 %.4f\n",
              narrow_spr, std::exp(-narrow.at(5, 50)));
  EXPECT_LT(narrow_spr, 0.9 * centre);  // less irradiated volume, less scatter
  EXPECT_GT(narrow_spr, 0.2);
  // Behind the shutters only scatter arrives, far less than the field's signal.
  EXPECT_LT(std::exp(-narrow.at(5, 50)), 0.05 * std::exp(-1.0));
  a.scatter.spr = 0;
  const Image dark = acquire(p, a, 1.0, 1);
  EXPECT_NEAR(dark.at(5, 50), -std::log(1e-6), 1e-9);
  EXPECT_NEAR(dark.at(100, 50), 1.0, 1e-12);
  const auto w = field_window(dark, a.collimation);
  EXPECT_NEAR(w[1], 1.0, 1e-12) << "the window ignores the shuttered pixels";
  a.collimation.left = 0.6;
  EXPECT_THROW(acquire(p, a, 1.0, 1), std::invalid_argument);
}

TEST(Detector, AutomaticBrightnessHoldsTheSignalThroughThinAndThickAnatomy) {
  // A synthetic tube and patient: signal = 100 photons per mA, times (kVp / 80)^3, times the
  // transmission T of the anatomy in the beam.
  auto signal = [](const AbcState& s, double t) {
    return 100.0 * s.ma * std::pow(s.kvp / 80.0, 3) * t;
  };
  const double target = 1000;
  for (double t : {1.0, 0.1}) {
    AbcState s;
    for (int frame = 0; frame < 60; ++frame) s = abc_step(s, signal(s, t), target);
    std::printf("T %.2f: %.0f kVp, %.1f mA, signal %.0f (target %.0f)\n", t, s.kvp, s.ma,
                signal(s, t), target);
    EXPECT_NEAR(signal(s, t), target, 0.05 * target);
    if (t < 1) {
      EXPECT_GT(s.kvp, 90) << "mA alone cannot: kVp rose";
    } else {
      EXPECT_LE(s.kvp, 80);
    }
  }
  EXPECT_THROW(abc_step({}, 10, 0), std::invalid_argument);
  EXPECT_EQ(central_signal(Image(8, 8, 0.0), 500, {}), 500);
}

}  // namespace
}  // namespace fluoro
