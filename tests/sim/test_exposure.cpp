// The simulation's dose (sim/exposure.h; issue 15): pulses counted on the clock, the tube output
// after its filtration, and the ABC held at the dose-rate cap of 21 CFR 1020.32 (88 mGy/min in
// normal mode, 30 cm from the detector toward the source).
#include <gtest/gtest.h>

#include <cstdio>

#include "fluoro/sim/exposure.h"
#include "fluoro/sim/frame.h"

namespace fluoro::sim {
namespace {

SessionState abc_state(double cu_mm) {
  SessionState s;
  s.fps = 30;
  s.tube.abc = true;
  s.tube.cu_mm = cu_mm;
  s.detector = Detector{300, 300, 64, 64};
  return s;
}

// Runs the ABC over a uniform patient of line integral p until it settles; returns the state.
SessionState settle(ExposureMeter& m, SessionState s, double p) {
  const double transmission = central_transmission(s, Image(64, 64, p));
  for (int k = 0; k < 300; ++k) {
    const auto next = m.brightness(s, transmission, m.rate(s));
    if (!next) break;
    s.tube.kvp = next->kvp;
    s.tube.ma = next->ma;
    s.tube.pulse_ms = next->pulse_ms;
    s.tube.cu_mm = next->cu_mm;
  }
  return s;
}

TEST(Exposure, TheAbcStopsAtTheDoseRateCapAndSaysSo) {
  // A thin patient (p = 3, about 15 cm of water) reaches the detector's target well under it.
  ExposureMeter thin_meter;
  const SessionState thin = settle(thin_meter, abc_state(0.1), 3.0);
  const double thin_rate = dose_rate_mgy_min(thin, thin_meter.rate(thin));
  EXPECT_NEAR(thin_meter.totals().abc_ratio, 1.0, 0.05);
  EXPECT_FALSE(thin_meter.totals().abc_dose_capped);
  // A thick one (p = 8, e^-8 through it) without copper: the ABC would pass 88 mGy/min.
  ExposureMeter thick_meter;
  const SessionState thick = settle(thick_meter, abc_state(0), 8.0);
  const double thick_rate = dose_rate_mgy_min(thick, thick_meter.rate(thick));
  std::printf(
      "thin: %.0f kVp %.1f mA %.1f ms %.1f mm Cu, %.1f mGy/min; thick: %.0f kVp %.1f mA %.1f ms "
      "%.1f mm Cu, %.1f mGy/min, signal %.2f of the target, capped %d\n",
      thin.tube.kvp, thin.tube.ma, thin.tube.pulse_ms, thin.tube.cu_mm, thin_rate, thick.tube.kvp,
      thick.tube.ma, thick.tube.pulse_ms, thick.tube.cu_mm, thick_rate,
      thick_meter.totals().abc_ratio, int(thick_meter.totals().abc_dose_capped));
  EXPECT_LT(thin_rate, 88.0);
  EXPECT_LE(thick_rate, 88.0 * 1.001);
  EXPECT_GT(thick_rate, 0.9 * 88.0);  // it went as far as the cap
  EXPECT_TRUE(thick_meter.totals().abc_dose_capped);
  EXPECT_LT(thick_meter.totals().abc_ratio, 0.98);  // and the image stays darker than asked
  EXPECT_EQ(thick.tube.kvp, 120);                   // kVp went up once mA could not
  EXPECT_DOUBLE_EQ(dose_rate_cap_mgy_min(), 88.0);
}

// The grid costs dose (issue 15, item 6): the ABC holds the detector's own signal, so with the
// grid's T_p = 0.72 in the beam it needs 1 / 0.72 = 1.39 times the dose rate (the Bucky factor
// without scatter).
TEST(Exposure, TheGridCostsTheDoseItStops) {
  SessionState with = abc_state(0.1), without = abc_state(0.1);
  without.effects.grid = false;
  ExposureMeter a, b;
  with = settle(a, with, 4.0);
  without = settle(b, without, 4.0);
  const double rate_with = dose_rate_mgy_min(with, a.rate(with));
  const double rate_without = dose_rate_mgy_min(without, b.rate(without));
  std::printf(
      "grid: %.0f kVp %.1f mA %.1f ms %.1f mm Cu, %.2f mGy/min; none: %.0f kVp %.1f mA "
      "%.1f ms %.1f mm Cu, %.2f mGy/min\n",
      with.tube.kvp, with.tube.ma, with.tube.pulse_ms, with.tube.cu_mm, rate_with, without.tube.kvp,
      without.tube.ma, without.tube.pulse_ms, without.tube.cu_mm, rate_without);
  EXPECT_NEAR(a.totals().abc_ratio, 1.0, 0.03);
  EXPECT_NEAR(b.totals().abc_ratio, 1.0, 0.03);
  EXPECT_NEAR(rate_with / rate_without, 1 / 0.72, 0.05);
}

TEST(Exposure, PulsesAddTheirDose) {
  ExposureMeter m;
  const SessionState s = abc_state(0.1);
  const DoseRate d = m.rate(s);
  const ExposureMeter::Exposed e = m.pulse(s, 30);
  EXPECT_EQ(e.pulses, 30u);
  EXPECT_DOUBLE_EQ(e.air_kerma_ugy, 30 * d.kerma_irp_ugy);
  SessionState recording = s;
  recording.record = true;  // streaming continuously: every pulse goes into a run
  m.pulse(recording, 2);
  EXPECT_EQ(m.totals().pulses, 32u);
  // Beam-on time is a pulse period a pulse; recording pulses are acquisition's.
  EXPECT_NEAR(m.totals().time_s, 32 / s.fps, 1e-12);
  EXPECT_EQ(m.totals().fluoroscopy.pulses, 30u);
  EXPECT_EQ(m.totals().acquisition.pulses, 2u);
  EXPECT_NEAR(m.totals().acquisition.time_s, 2 / s.fps, 1e-12);
  EXPECT_NEAR(m.totals().acquisition.dap_ugy_cm2, 2 * d.dap_ugy_cm2, 1e-9);
  EXPECT_NEAR(m.totals().air_kerma_ugy, 32 * d.kerma_irp_ugy, 1e-9);
  EXPECT_NEAR(m.totals().dap_ugy_cm2, 32 * d.dap_ugy_cm2, 1e-9);
  // The meter's cached rate is the frame function's pulse, to the bit.
  EXPECT_EQ(pulse_dose(s).kerma_irp_ugy, d.kerma_irp_ugy);
  EXPECT_EQ(pulse_dose(s).photons_per_pixel, d.photons_per_pixel);
  // 80 kVp, 2.5 mm Al + 0.1 mm Cu, 10 mA x 8 ms at 30 pulses/s: the output after the copper.
  const double rate = dose_rate_mgy_min(s, d);
  std::printf(
      "default beam at 30 pulses/s: %.2f uGy a pulse at the IRP, %.1f mGy/min at the "
      "1020.32 point\n",
      d.kerma_irp_ugy, rate);
  // The output after the copper x 0.08 mAs x (1000 / 600)^2 at the IRP (SOD 750 - 150).
  const double output = tube_output_ugy_per_mas({80, 2.5, 0.1});
  EXPECT_NEAR(output / 50, 0.499, 0.005);
  EXPECT_NEAR(d.kerma_irp_ugy, output * 0.08 * (1000.0 / 600) * (1000.0 / 600), 1e-9);
  // 30 cm before the detector (SID 1100): 800 mm from the source, 30 pulses a second.
  EXPECT_NEAR(rate, output * 0.08 * (1000.0 / 800) * (1000.0 / 800) * 30 * 60 / 1000, 1e-9);
}

}  // namespace
}  // namespace fluoro::sim
