#include "fluoro/renderer/spectrum.h"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <stdexcept>
#include <string>

#include "xrl_call.h"

namespace fluoro {
namespace {

double compound_mu_rho(const char* nist_name, double kev) {
  return detail::xrl_compound(CS_Total_CP, nist_name, kev);
}

double element_mu_rho(int z, double kev) {
  return detail::xrl_call("Z=" + std::to_string(z), CS_Total, z, kev);
}

void in_range(const char* field, double v, double lo, double hi) {
  if (!std::isfinite(v) || v < lo || v > hi)
    throw std::invalid_argument(std::string(field) + " must be within [" + std::to_string(lo) +
                                ", " + std::to_string(hi) + "] (got " + std::to_string(v) + ")");
}

constexpr int kTungsten = 74, kAluminium = 13, kCopper = 29;
constexpr double kAlDensity = 2.699, kCuDensity = 8.96, kWDensity = 19.3;  // g/cm^3
// The anode's self-filtration: Kramers' law gives the photons where the electrons make them,
// inside the target; they leave through the tungsten above, microns of it at the anode angle,
// which hardens the beam before any filter. As one inherent-filtration equivalent, 4 um of W:
// with 2.5 mm Al the first HVL is then 2.17 / 2.91 / 3.98 mm Al at 60 / 80 / 100 kVp, against
// IEC 61267's RQR4 / RQR6 / RQR8 2.19 / 3.01 / 3.97 (SpekPy 2.77-2.92 at 80 kVp; without it,
// 1.90 / 2.51 / 3.45). A path growing with the electrons' depth (~kVp^1.67) made 100 kVp 10 %
// too hard.
constexpr double kAnodeTungstenUm = 4.0;

}  // namespace

const char* to_string(Material m) {
  switch (m) {
    case Material::air:
      return "air";
    case Material::soft_tissue:
      return "soft tissue";
    case Material::bone:
      return "bone";
    case Material::iodine:
      return "iodine";
  }
  return "?";
}

double mass_attenuation(Material m, double kev) {
  in_range("kev", kev, 1.0, 500.0);
  switch (m) {
    case Material::air:
      return compound_mu_rho("Air, Dry (near sea level)", kev);
    case Material::soft_tissue:
      return compound_mu_rho("Tissue, Soft (ICRP)", kev);
    case Material::bone:
      return compound_mu_rho("Bone, Cortical (ICRP)", kev);
    case Material::iodine:
      return element_mu_rho(53, kev);
  }
  throw std::invalid_argument("unknown material");
}

Spectrum Spectrum::tube(const TubeSettings& t) {
  in_range("kvp", t.kvp, 40.0, 150.0);
  in_range("al_mm", t.al_mm, 0.0, 20.0);
  in_range("cu_mm", t.cu_mm, 0.0, 2.0);
  in_range("bin_kev", t.bin_kev, 0.25, 10.0);
  Spectrum s;
  // Continuum from 10 keV (below, any filtration removes it) up to the peak.
  for (double lo = 10.0; lo + t.bin_kev <= t.kvp + 1e-9; lo += t.bin_kev) {
    const double e = lo + 0.5 * t.bin_kev;
    s.kev.push_back(e);
    s.fluence.push_back((t.kvp - e) / e * t.bin_kev);
  }
  if (s.kev.empty()) throw std::invalid_argument("bin_kev leaves no energy bin below kvp");
  const double continuum = std::accumulate(s.fluence.begin(), s.fluence.end(), 0.0);
  const double k_edge = detail::xrl_call("W K edge", EdgeEnergy, kTungsten, K_SHELL);
  if (t.kvp > k_edge) {
    // Characteristic share of all photons, ~(kVp/E_K - 1)^1.63 scaled to about 10 % at 100 kVp.
    const double share = 0.1 * std::pow((t.kvp / k_edge - 1.0) / (100.0 / k_edge - 1.0), 1.63);
    const std::array<std::pair<int, double>, 3> lines = {
        {{KA2_LINE, 0.30}, {KA1_LINE, 0.52}, {KB1_LINE, 0.18}}};
    for (const auto& [line, weight] : lines) {
      const double e = detail::xrl_call("W line", LineEnergy, kTungsten, line);
      const std::size_t bin = std::size_t((e - 10.0) / t.bin_kev);
      if (bin < s.fluence.size()) s.fluence[bin] += share * continuum * weight;
    }
  }
  const double produced = std::accumulate(s.fluence.begin(), s.fluence.end(), 0.0);
  const double anode_cm = kAnodeTungstenUm * 1e-4;
  for (std::size_t k = 0; k < s.kev.size(); ++k) {
    const double e = s.kev[k];
    s.fluence[k] *= std::exp(-element_mu_rho(kTungsten, e) * kWDensity * anode_cm -
                             element_mu_rho(kAluminium, e) * kAlDensity * t.al_mm / 10.0 -
                             element_mu_rho(kCopper, e) * kCuDensity * t.cu_mm / 10.0);
  }
  const double total = std::accumulate(s.fluence.begin(), s.fluence.end(), 0.0);
  if (!(total > 1e-300)) throw std::invalid_argument("the filtration leaves an empty spectrum");
  for (double& f : s.fluence) f /= total;
  s.transmitted = total / produced;
  return s;
}

Spectrum Spectrum::monochromatic(double kev) {
  in_range("kev", kev, 1.0, 500.0);
  return Spectrum{{kev}, {1.0}};
}

MaterialModel MaterialModel::from_ct(double ct_kev) {
  in_range("ct_kev", ct_kev, 20.0, 150.0);
  const double w = compound_mu_rho("Water, Liquid", ct_kev);
  const double b = compound_mu_rho("Bone, Cortical (ICRP)", ct_kev);
  MaterialModel m;
  xrl_error* err = nullptr;
  if (compoundDataNIST* c = GetCompoundDataNISTByName("Bone, Cortical (ICRP)", &err)) {
    m.rho_bone = c->density;
    FreeCompoundDataNIST(c);
  } else {
    xrl_clear_error(&err);
  }
  m.hu_bone = 4.0 * std::round(250.0 * (b * m.rho_bone - w) / w);
  return m;
}

std::array<double, 2> MaterialModel::density(double hu) const {
  if (hu <= 0.0) return {rho_tissue * std::max(0.0, 1.0 + hu / 1000.0), 0.0};
  const double f = hu / hu_bone;
  return {rho_tissue * std::max(0.0, 1.0 - f), rho_bone * f};
}

double Spectrum::mean_kev() const {
  double m = 0;
  for (std::size_t k = 0; k < kev.size(); ++k) m += kev[k] * fluence[k];
  return m;
}

SpectralTable::SpectralTable(Spectrum s) : spectrum_(std::move(s)) {
  for (double e : spectrum_.kev) {
    std::array<double, 4> row{};
    for (std::size_t m = 0; m < kMaterials.size(); ++m) row[m] = mass_attenuation(kMaterials[m], e);
    mu_rho_.push_back(row);
  }
}

double SpectralTable::hardened_mean_kev(const Spectrum& s, double mm) {
  in_range("soft_tissue_mm", mm, 0.0, 1000.0);
  double num = 0, den = 0;
  for (std::size_t k = 0; k < s.kev.size(); ++k) {
    const double w =
        s.fluence[k] * std::exp(-mass_attenuation(Material::soft_tissue, s.kev[k]) * mm / 10.0);
    num += w * s.kev[k];
    den += w;
  }
  if (!(den > 0)) throw std::invalid_argument("soft_tissue_mm: nothing of the spectrum passes");
  return num / den;
}

SpectralTable SpectralTable::effective(const Spectrum& s, double iodine_hardening_mm) {
  SpectralTable t(Spectrum::monochromatic(s.mean_kev()));
  t.mu_rho_[0][std::size_t(Material::iodine)] =
      mass_attenuation(Material::iodine, hardened_mean_kev(s, iodine_hardening_mm));
  return t;
}

double SpectralTable::transmission(const std::array<double, 4>& areal) const {
  double sum = 0;
  for (std::size_t k = 0; k < mu_rho_.size(); ++k) {
    double exponent = 0;
    for (std::size_t m = 0; m < 4; ++m) exponent += mu_rho_[k][m] * areal[m];
    sum += spectrum_.fluence[k] * std::exp(-exponent);
  }
  return sum;
}

}  // namespace fluoro
