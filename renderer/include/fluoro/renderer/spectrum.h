// Polychromatic beam physics (docs/PHYSICS.md, "Polychromatic beam"): a tungsten-anode tube
// spectrum from kVp and filtration, the mass attenuation of the materials a scene separates
// (xraylib), and the spectral sum that turns per-material path lengths into a transmitted
// intensity. The renderer's polychromatic path (renderer.h, Beam) evaluates the same model on the
// GPU; these CPU functions are its reference.
#pragma once

#include <array>
#include <vector>

namespace fluoro {

struct TubeSettings {
  double kvp = 80.0;     // peak tube voltage, [40, 150] kV
  double al_mm = 2.5;    // aluminium filtration (inherent + added), [0, 20] mm
  double cu_mm = 0.1;    // copper filtration, [0, 2] mm
  double bin_kev = 1.0;  // energy bin width, [0.25, 10] keV
};

// Photon fluence per energy bin, normalised to sum 1. Kramers' continuum for a thick tungsten
// target, N(E) ~ (kVp - E) / E per keV, plus the W K lines (Ka2, Ka1, Kb1, from xraylib) above
// the K edge (69.5 kV) with a share of the photons growing as (kVp / E_K - 1)^1.63 (Green and
// Cosslett's scaling), then filtered through 4 um of the anode's own tungsten (its
// self-filtration, matching IEC 61267's HVLs at 60-100 kVp within 4 %), Al and Cu. An
// approximate model: its purpose is the shape (beam hardening, the iodine K edge inside the
// spectrum), not absolute dose.
struct Spectrum {
  std::vector<double> kev;      // bin centres
  std::vector<double> fluence;  // per bin, sums to 1
  // The share of the target's photons (continuum and lines) the filtration lets through: what
  // the normalisation took out, so that two filtrations' outputs can be compared (1 when
  // monochromatic).
  double transmitted = 1.0;
  // Throws std::invalid_argument naming the field (kvp outside 40-150, negative or absurd
  // filtration, a bin width out of range, or a spectrum left empty by the filtration).
  static Spectrum tube(const TubeSettings& t);
  // One bin at one energy: a monochromatic beam (the effective-energy approximation).
  static Spectrum monochromatic(double kev);
  double mean_kev() const;
};

enum class Material { air, soft_tissue, bone, iodine };
inline constexpr std::array<Material, 4> kMaterials = {Material::air, Material::soft_tissue,
                                                       Material::bone, Material::iodine};
const char* to_string(Material m);
// Mass attenuation coefficient mu/rho, cm^2/g (xraylib total cross section: NIST air, ICRU
// soft tissue, ICRP cortical bone, element 53).
double mass_attenuation(Material m, double kev);

// How a voxel's HU splits into materials (g/cm^3 each), the bilinear model of Attenuation's
// water_bone in densities: at or below 0 HU a mixture of water-equivalent soft tissue and air
// (air's own density, 0.1 % of water's, is left out, so -1000 HU is empty), above 0 HU soft
// tissue and cortical bone mixed by f = HU / hu_bone, bone alone past hu_bone. Iodine comes
// from the contrast agent, never from HU.
struct MaterialModel {
  double hu_bone = 1000.0;  // HU the CT scanner gives cortical bone (a multiple of 4, see below)
  double rho_tissue = 1.0;  // g/cm^3 of soft tissue at 0 HU (water-equivalent)
  double rho_bone = 1.85;   // g/cm^3 of cortical bone (ICRP; from_ct reads xraylib's NIST table)
  // hu_bone from mu of water and bone at the CT's effective energy, rounded to 4 HU so the kink
  // falls on an entry of the renderer's HU table (Attenuation::kLutSize spacing).
  static MaterialModel from_ct(double ct_kev = 70.0);
  // Densities of soft tissue and bone (g/cm^3) in a voxel of this HU.
  std::array<double, 2> density(double hu) const;
  bool operator==(const MaterialModel&) const = default;
};

// mu/rho of each material at each bin of a spectrum, computed once per spectrum.
class SpectralTable {
 public:
  explicit SpectralTable(Spectrum s);
  // One bin for the effective-energy mode. Tissue and bone are taken at the spectrum's mean
  // energy. Iodine is taken at the mean energy after `iodine_hardening_mm` of soft tissue: the
  // beam that reaches a vessel is harder than the tube's, and at the tube's mean the iodine
  // signal comes out 1.7x the polychromatic one on the phantom (1.1x after 200 mm;
  // docs/PHYSICS.md).
  static SpectralTable effective(const Spectrum& s, double iodine_hardening_mm = 200.0);
  static double hardened_mean_kev(const Spectrum& s, double soft_tissue_mm);
  const Spectrum& spectrum() const { return spectrum_; }
  const std::vector<std::array<double, 4>>& mu_rho() const { return mu_rho_; }  // cm^2/g, per bin
  // I/I0 of one ray from its areal density (g/cm^2) in each material, kMaterials order:
  // sum_E S(E) exp(-sum_m (mu/rho)_m(E) (rho l)_m). One pass over the bins per pixel, so a
  // frame's cost grows with the bins only here, never in the volume traversal.
  double transmission(const std::array<double, 4>& areal_g_cm2) const;

 private:
  Spectrum spectrum_;
  std::vector<std::array<double, 4>> mu_rho_;  // per bin
};

}  // namespace fluoro
