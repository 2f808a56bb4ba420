// The tube's spectra and tables, made once and shared (sim/beams.h): the same tube gives the
// same objects, the render settings take the beam the state asks for.
#include <gtest/gtest.h>

#include "fluoro/sim/beams.h"

namespace fluoro::sim {
namespace {

TEST(Beams, ATubeIsComputedOnceAndShared) {
  TubeState t;
  const auto a = spectrum(t), b = spectrum(t);
  EXPECT_EQ(a.get(), b.get()) << "the same tube: the same spectrum object";
  TubeState harder = t;
  harder.kvp = 100;
  EXPECT_NE(spectrum(harder).get(), a.get());
  EXPECT_GT(spectrum(harder)->mean_kev(), a->mean_kev());
  // The effective-energy table has one bin; the polychromatic one a bin per 2 keV.
  const auto one = spectral_table(t);
  TubeState poly = t;
  poly.polychromatic = true;
  const auto many = spectral_table(poly);
  EXPECT_EQ(one->mu_rho().size(), 1u);
  EXPECT_GT(many->mu_rho().size(), 30u);
  EXPECT_EQ(spectral_table(poly).get(), many.get());
}

TEST(Beams, TheSettingsTakeTheStatesBeam) {
  SessionState s;
  const RenderSettings mono = beam_settings(s);
  EXPECT_FALSE(mono.beam.table) << "effective energy: the HU table, no spectral channels";
  EXPECT_NEAR(mono.attenuation.kev(), spectrum(s.tube)->mean_kev(), 1e-12);
  s.tube.polychromatic = true;
  const RenderSettings poly = beam_settings(s);
  ASSERT_TRUE(poly.beam.table);
  EXPECT_EQ(poly.beam.table.get(), spectral_table(s.tube).get());
  s.method = Method::slices;
  EXPECT_EQ(beam_settings(s).method, Method::slices);
}

}  // namespace
}  // namespace fluoro::sim
