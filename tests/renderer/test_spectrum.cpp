// The polychromatic beam: tube spectra, material attenuation around the iodine K edge, and the
// spectral sum (beam hardening).
#include <gtest/gtest.h>

#include <cmath>
#include <numeric>

#include <xraylib/xraylib.h>

#include "fluoro/renderer/spectrum.h"

namespace fluoro {
namespace {

TEST(Spectrum, IodineAttenuationJumpsAtItsKEdgeAsXraylibSays) {
  xrl_error* err = nullptr;
  const double edge = EdgeEnergy(53, K_SHELL, &err);
  ASSERT_EQ(err, nullptr);
  EXPECT_NEAR(edge, 33.17, 0.01);
  const double below = mass_attenuation(Material::iodine, edge - 0.1);
  const double above = mass_attenuation(Material::iodine, edge + 0.1);
  EXPECT_DOUBLE_EQ(below, CS_Total(53, edge - 0.1, &err));
  EXPECT_DOUBLE_EQ(above, CS_Total(53, edge + 0.1, &err));
  std::printf("iodine mu/rho: %.2f cm^2/g at %.2f keV, %.2f at %.2f keV (x%.2f)\n", below,
              edge - 0.1, above, edge + 0.1, above / below);
  EXPECT_GT(above / below, 4.0);
  EXPECT_LT(above / below, 7.0);
  // Away from edges, bone attenuates more than soft tissue, soft tissue about as air per gram.
  EXPECT_GT(mass_attenuation(Material::bone, 40), mass_attenuation(Material::soft_tissue, 40));
  EXPECT_THROW(mass_attenuation(Material::iodine, 0.5), std::invalid_argument);
}

TEST(Spectrum, TubeSpectraAreNormalisedAndHardenWithFiltration) {
  const Spectrum s80 = Spectrum::tube({80, 2.5, 0.0, 1.0});
  EXPECT_NEAR(std::accumulate(s80.fluence.begin(), s80.fluence.end(), 0.0), 1.0, 1e-12);
  EXPECT_LE(s80.kev.back(), 80.0);
  const Spectrum s80cu = Spectrum::tube({80, 2.5, 0.3, 1.0});
  std::printf("80 kVp mean energy: %.1f keV (2.5 mm Al), %.1f keV (+0.3 mm Cu)\n", s80.mean_kev(),
              s80cu.mean_kev());
  EXPECT_GT(s80cu.mean_kev(), s80.mean_kev() + 3.0);
  EXPECT_GT(s80.mean_kev(), 35.0);
  EXPECT_LT(s80.mean_kev(), 60.0);
  // Tungsten K lines appear above the 69.5 kV edge: the Ka1 bin stands out of the continuum.
  const Spectrum s120 = Spectrum::tube({120, 2.5, 0.0, 1.0});
  const std::size_t ka1 = std::size_t(59.3 - 10.0);
  EXPECT_GT(s120.fluence[ka1], 1.5 * s120.fluence[ka1 - 3]);
  for (const TubeSettings bad :
       {TubeSettings{30, 2.5, 0, 1}, TubeSettings{160, 2.5, 0, 1}, TubeSettings{80, -1, 0, 1},
        TubeSettings{80, 2.5, 5, 1}, TubeSettings{NAN, 2.5, 0, 1}})
    EXPECT_THROW(Spectrum::tube(bad), std::invalid_argument);
  try {
    Spectrum::tube({200, 2.5, 0, 1});
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("kvp"), std::string::npos);
  }
}

TEST(Spectrum, TheSpectralSumHardensTheBeam) {
  const SpectralTable t(Spectrum::tube({80, 2.5, 0.1, 1.0}));
  // The one-pass sum equals the brute-force sum of monochromatic transmissions per bin.
  const std::array<double, 4> areal = {0.001, 15.0, 2.0,
                                       0.05};  // g/cm^2: air, tissue, bone, iodine
  double brute = 0;
  for (std::size_t k = 0; k < t.spectrum().kev.size(); ++k) {
    const double e = t.spectrum().kev[k];
    double p = 0;
    for (std::size_t m = 0; m < 4; ++m) p += mass_attenuation(kMaterials[m], e) * areal[m];
    brute += t.spectrum().fluence[k] * std::exp(-p);
  }
  EXPECT_NEAR(t.transmission(areal), brute, 1e-12 * brute);
  // Beam hardening: the effective attenuation per g/cm^2 of tissue falls with thickness.
  double last = 1e9;
  for (double g : {2.0, 10.0, 20.0, 30.0}) {
    const double mu_eff = -std::log(t.transmission({0, g, 0, 0})) / g;
    EXPECT_LT(mu_eff, last) << g << " g/cm^2";
    last = mu_eff;
  }
  EXPECT_DOUBLE_EQ(t.transmission({0, 0, 0, 0}), 1.0);
}

TEST(Spectrum, TheEffectiveEnergyTableTakesIodineBehindTissue) {
  const Spectrum s = Spectrum::tube({80, 2.5, 0.1, 2.0});
  const SpectralTable t = SpectralTable::effective(s);
  ASSERT_EQ(t.mu_rho().size(), 1u);
  const double hard = SpectralTable::hardened_mean_kev(s, 200);
  std::printf("80 kVp: mean %.1f keV, after 200 mm of soft tissue %.1f keV\n", s.mean_kev(), hard);
  EXPECT_GT(hard, s.mean_kev() + 5);
  EXPECT_NEAR(t.mu_rho()[0][std::size_t(Material::soft_tissue)],
              mass_attenuation(Material::soft_tissue, s.mean_kev()), 1e-12);
  EXPECT_NEAR(t.mu_rho()[0][std::size_t(Material::iodine)],
              mass_attenuation(Material::iodine, hard), 1e-12);
  EXPECT_NEAR(SpectralTable::hardened_mean_kev(s, 0), s.mean_kev(), 1e-9);
}

}  // namespace
}  // namespace fluoro
