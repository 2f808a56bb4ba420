#include "fluoro/renderer/attenuation.h"

#include <algorithm>
#include <cmath>
#include <sstream>
#include <stdexcept>

#include "fluoro/renderer/spectrum.h"
#include "xrl_call.h"

namespace fluoro {
namespace {

// Linear attenuation (mm^-1) of a NIST compound at an energy, from xraylib's total cross
// section (cm^2/g) and the compound's nominal density (g/cm^3).
double nist_mu_per_mm(const char* name, double kev) {
  xrl_error* err = nullptr;
  compoundDataNIST* c = GetCompoundDataNISTByName(name, &err);
  if (!c) {
    std::string msg = err ? err->message : "unknown";
    xrl_clear_error(&err);
    throw std::runtime_error(std::string("xraylib: no compound '") + name + "': " + msg);
  }
  const double density = c->density;
  FreeCompoundDataNIST(c);
  return detail::xrl_compound(CS_Total_CP, name, kev) * density / 10.0;  // cm^-1 -> mm^-1
}

void check_kev(double kev, const char* what) {
  if (!std::isfinite(kev) || kev < 1.0 || kev > 500.0)
    throw std::invalid_argument(std::string(what) + " must be between 1 and 500 keV");
}

}  // namespace

Attenuation Attenuation::water_linear(double mu_water_per_mm) {
  if (!std::isfinite(mu_water_per_mm) || mu_water_per_mm <= 0.0 || mu_water_per_mm > 10.0)
    throw std::invalid_argument("mu-water must be a finite value in (0, 10] mm^-1");
  Attenuation a;
  a.mu_water_ = mu_water_per_mm;
  return a;
}

Attenuation Attenuation::water_linear_kev(double kev) {
  check_kev(kev, "kev");
  Attenuation a;
  a.kev_ = kev;
  a.mu_water_ = nist_mu_per_mm("Water, Liquid", kev);
  return a;
}

Attenuation Attenuation::water_bone_kev(double kev, double ct_kev) {
  check_kev(kev, "kev");
  check_kev(ct_kev, "CT effective energy");
  Attenuation a;
  a.model_ = Model::water_bone;
  a.kev_ = kev;
  a.mu_water_ = nist_mu_per_mm("Water, Liquid", kev);
  a.mu_bone_ = nist_mu_per_mm("Bone, Cortical (ICRP)", kev);
  const double w_ct = nist_mu_per_mm("Water, Liquid", ct_kev);
  const double b_ct = nist_mu_per_mm("Bone, Cortical (ICRP)", ct_kev);
  a.hu_bone_ = 1000.0 * (b_ct - w_ct) / w_ct;
  return a;
}

Attenuation Attenuation::materials(const MaterialModel& m, double kev) {
  check_kev(kev, "kev");
  if (!(m.hu_bone > 0) || !(m.rho_tissue > 0) || !(m.rho_bone > 0))
    throw std::invalid_argument("material model: hu_bone and the densities must be positive");
  Attenuation a;
  a.model_ = Model::materials;
  a.kev_ = kev;
  a.hu_bone_ = m.hu_bone;
  a.rho_tissue_ = m.rho_tissue;
  a.rho_bone_ = m.rho_bone;
  a.mu_water_ =
      mass_attenuation(Material::soft_tissue, kev) * m.rho_tissue / 10.0;  // cm^-1 -> mm^-1
  a.mu_bone_ = mass_attenuation(Material::bone, kev) * m.rho_bone / 10.0;
  return a;
}

double Attenuation::mu(double hu) const {
  hu = std::max(hu, double(kLutHuLo));
  if (model_ == Model::materials) {
    const auto d = MaterialModel{hu_bone_, rho_tissue_, rho_bone_}.density(hu);
    return mu_water_ * d[0] / rho_tissue_ + mu_bone_ * d[1] / rho_bone_;
  }
  if (model_ == Model::water_bone && hu > 0.0) {
    const double w = hu / hu_bone_;  // bone fraction of a water-bone mixture (extrapolates)
    return (1.0 - w) * mu_water_ + w * mu_bone_;
  }
  return std::max(0.0, mu_water_ * (1.0 + hu / 1000.0));
}

Attenuation::Pieces Attenuation::pieces() const {
  constexpr double s = 32767.0;  // HU per unit of h
  const double a0 = mu_water_ * s / 1000.0, b0 = mu_water_;
  if (model_ == Model::water_linear) return {a0, b0, a0, b0, 1e30, a0, b0};
  const double a1 = s * (mu_bone_ - mu_water_) / hu_bone_;
  if (model_ == Model::water_bone) return {a0, b0, a1, mu_water_, 1e30, a1, mu_water_};
  return {a0, b0, a1, mu_water_, hu_bone_ / s, s * mu_bone_ / hu_bone_,
          0.0};  // materials: bone alone past hu_bone
}

std::vector<float> Attenuation::lut() const {
  std::vector<float> t(kLutSize);
  for (int i = 0; i < kLutSize; ++i)
    t[i] = float(mu(kLutHuLo + (kLutHuHi - kLutHuLo) * i / (kLutSize - 1)));
  return t;
}

std::string Attenuation::describe() const {
  std::ostringstream s;
  if (model_ == Model::materials)
    s << "soft tissue + bone at " << kev_ << " keV (mu " << mu_water_ << ", " << mu_bone_
      << " mm^-1, bone = " << hu_bone_ << " HU)";
  else if (model_ == Model::water_bone)
    s << "water-bone at " << kev_ << " keV (mu_water " << mu_water_ << ", mu_bone " << mu_bone_
      << " mm^-1, bone = " << hu_bone_ << " HU)";
  else if (kev_ > 0)
    s << "water-linear at " << kev_ << " keV (mu_water " << mu_water_ << " mm^-1)";
  else
    s << "water-linear (mu_water " << mu_water_ << " mm^-1)";
  return s.str();
}

}  // namespace fluoro
