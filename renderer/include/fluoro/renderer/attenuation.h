// HU -> linear attenuation coefficient mu (mm^-1). The renderer applies it on the GPU through a
// lookup texture built from this object, so changing it never re-uploads a volume.
#pragma once

#include <string>
#include <vector>

namespace fluoro {

struct MaterialModel;

class Attenuation {
 public:
  enum class Model {
    water_linear,  // mu = mu_water * (1 + HU/1000), clamped at 0
    water_bone,    // air-water mix below 0 HU, water-bone mix above (bilinear model, xraylib)
    materials,     // MaterialModel's densities at one energy: the monochromatic twin of Beam
  };

  // mu_water in mm^-1 (default 0.0206, water at 60 keV).
  static Attenuation water_linear(double mu_water_per_mm);
  // mu_water from xraylib's "Water, Liquid" at an effective energy in keV.
  static Attenuation water_linear_kev(double kev);
  // Bilinear tissue model: a CT scanner at ct_kev assigns cortical bone (ICRP) a HU; voxels
  // above 0 HU are water-bone mixtures by that scale, rendered at the beam's kev.
  static Attenuation water_bone_kev(double kev, double ct_kev = 70.0);
  // sum over soft tissue and bone of (mu/rho)(kev) * density(HU): one energy bin of the
  // polychromatic beam (spectrum.h), rendered alone.
  static Attenuation materials(const MaterialModel& m, double kev);

  Model model() const { return model_; }
  double mu_water() const { return mu_water_; }  // mm^-1 at the beam energy
  double kev() const { return kev_; }            // 0 when given as mu_water directly
  std::string describe() const;

  // Exact mu for a HU value (after the air clamp); what the CPU references use.
  double mu(double hu) const;

  // Lookup table for the GPU: mu at kLutSize HU values 4 HU apart from kLutHuLo to kLutHuHi.
  // The spacing puts the models' kinks (-1000 and 0 HU) on table entries, so linear
  // interpolation between entries reproduces mu() exactly for the piecewise-linear models.
  static constexpr int kLutSize = 8449;
  static constexpr double kLutHuLo = -1024.0;
  static constexpr double kLutHuHi = 32768.0;
  std::vector<float> lut() const;

  // mu as three linear pieces of the texture's value h = HU / 32767 (mm^-1), for the shader to
  // compute without the table (RenderSettings::linear_mu): h <= 0: max(0, a0 h + b0);
  // 0 < h <= knee: a1 h + b1; above: a2 h + b2. Every model is piecewise linear, so this is
  // mu() exactly (up to float rounding).
  struct Pieces {
    double a0, b0, a1, b1, knee, a2, b2;
  };
  Pieces pieces() const;

  bool operator==(const Attenuation&) const = default;

 private:
  Model model_ = Model::water_linear;
  double mu_water_ = 0.0206;
  double kev_ = 0.0;
  double mu_bone_ = 0.0;  // mm^-1 at the beam energy (water_bone)
  double hu_bone_ = 0.0;  // HU the CT scanner gives cortical bone (water_bone, materials)
  double rho_tissue_ = 0.0, rho_bone_ = 0.0;  // g/cm^3 (materials); mu_water_/mu_bone_ are then
                                              // mu/rho * rho in mm^-1 of the pure material
};

}  // namespace fluoro
