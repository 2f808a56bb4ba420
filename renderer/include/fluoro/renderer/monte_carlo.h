// A photon Monte Carlo of the X-ray image (docs/PHYSICS.md, "Monte Carlo reference"): the
// transport truth the renderer's scatter model is checked against. CPU, multithreaded, slow by
// design (minutes for 10^7 photons); fluorod never runs it, `fluoro mc` and the tests do.
//
// Photons leave the focal spot towards the collimated field with the tube's spectrum and the
// inverse-square, cos^3 fluence of a point source, and cross the volume by Woodcock (delta)
// tracking over its voxels as they lie (nearest voxel: the volume siddon integrates). Each voxel
// is the renderer's material model (spectrum.h, MaterialModel): soft tissue (ICRP) and cortical
// bone (ICRP) by density. At a collision the interaction is drawn from xraylib's cross sections:
//  - photoelectric absorption ends the photon (the fluorescence of H, C, N, O, P and Ca lies
//    below 4 keV and is absorbed where it is made);
//  - Compton scattering by Klein-Nishina times the incoherent scattering function S(q, Z) / Z
//    (so its total is xraylib's CS_Compt), the photon keeping E / (1 + (E/mc^2)(1 - cos t));
//  - Rayleigh scattering by (1 + cos^2 t) F(q, Z)^2, drawn exactly: q^2 from the form factor's
//    own distribution, then the Thomson factor by rejection.
// A compound's S and F^2 are its atoms' sums (the independent-atom approximation). Photons that
// reach the detector plane are scored by the energy they carry (an ideal energy-integrating
// detector), unscattered ones as primary, the others as scatter, after the anti-scatter grid:
// a focused linear grid passing T_p of the photons along its focus and
// T_p (1 - r |tan phi|) of those at phi to it across its lamellae (septal penetration ignored).
#pragma once

#include <cstdint>
#include <functional>
#include <string>

#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/image.h"
#include "fluoro/renderer/scatter.h"
#include "fluoro/renderer/spectrum.h"
#include "fluoro/renderer/volume.h"

namespace fluoro {

// The grid is scored at the detector alone, so one transport gives the image with and without
// it (McResult::open and ::grid).
struct McGrid {
  double ratio = 15;      // lamella height over the gap between them (an interventional 15:1)
  double primary = 0.72;  // T_p: what the interspacers and the cover pass along the focus
};

// What a photon leaves in its pixel: its energy (an energy-integrating detector, as flat panels
// are) or one count (the renderer's photon transmission, and a photon counter).
enum class McScore { energy, photons };

struct McSettings {
  double photons = 1e6;    // histories, [kMcMinPhotons, kMcMaxPhotons]
  std::uint64_t seed = 1;  // the same seed and photons give the same images to rounding
  int threads = 0;         // 0: every core; never more than the cores
  double field_w_mm = 0;   // the collimated field at the detector plane, centred on it;
  double field_h_mm = 0;   // 0: the whole detector
  McGrid grid;
  McScore score = McScore::energy;
  MaterialModel materials = MaterialModel::from_ct();
};

// The limits, for the refusals (each names its option).
inline constexpr double kMcMinPhotons = 1e3, kMcMaxPhotons = 1e10;
inline constexpr std::size_t kMcMaxVoxels = std::size_t(1) << 30;
inline constexpr int kMcMaxPixels = 1024;  // per side

// Each image in units of the open field's primary at that pixel (the same grid, no patient):
// the primary is the transmission I/I0 of the energy fluence and the scatter is on the same
// scale, so scatter / primary is the SPR. Their standard errors beside them.
struct McTally {
  Image primary, scatter, primary_sigma, scatter_sigma;
};
struct McResult {
  McTally open, grid;  // without the anti-scatter grid, and behind it
  double histories = 0, seconds = 0;
  std::uint64_t interactions = 0;  // real collisions (photoelectric, Compton, Rayleigh)
  std::uint64_t scored = 0;        // photons that reached the detector's pixels
};

// The image of volume `v` seen through projection `p`'s geometry and detector pixels. Throws
// std::invalid_argument naming the setting (photons, the field, the volume's size, an empty
// spectrum, a detector over kMcMaxPixels). `progress`, when given, is called about five times a
// second on the calling thread with the share of the histories done.
McResult monte_carlo(const Volume& v, const Projection& p, const Spectrum& s, const McSettings& m,
                     const std::function<void(double)>& progress = {});

// The Beer-Lambert primary the Monte Carlo's unscattered photons estimate, exactly: per pixel
// the mean over sub x sub rays of sum_E S(E) w(E) exp(-(mu/rho)_t(E) A_t - (mu/rho)_b(E) A_b)
// / sum_E S(E) w(E), A the areal densities of soft tissue and bone along the ray (siddon, the
// voxels as they lie), w(E) = E or 1 by `score`.
Image beer_lambert_primary(const Volume& v, const Projection& p, const Spectrum& s,
                           const MaterialModel& materials, McScore score, int sub = 4);

// The renderer's scatter model (scatter.h) against the Monte Carlo on one view, the field the
// whole detector, both counting photons (the renderer's unit), both totals on the exact
// primary above:
//  - water_mm, gap_mm: the model's water-equivalent thickness and air gap (the volume's centre
//    to the detector less half the thickness);
//  - model_spr: the model's SPR over the central quarter (behind the grid, its geometry alone,
//    which is what the Monte Carlo's grid scores), mc_spr the Monte Carlo's there, frame_spr
//    what a session's frame gets (behind the grid, with the lamellae's penetration);
//  - fit_sigma_mm: the width of one Gaussian of the primary whose scatter, at the Monte Carlo's
//    SPR, fits the Monte Carlo's best (least squares over the image, 10-400 mm); model_kernel
//    the model's own two;
//  - mape, zncc, ssim of the model's total image P + S against the Monte Carlo's (its scatter
//    smoothed by a 1-pixel Gaussian, the kernel smoothing of its noise), and mc_noise, the mean
//    relative standard error of the Monte Carlo's total before smoothing: the floor under MAPE.
struct ScatterCheck {
  bool grid = false;
  double water_mm = 0, gap_mm = 0, model_spr = 0, mc_spr = 0, frame_spr = 0, fit_sigma_mm = 0;
  ScatterKernel model_kernel;
  double mape = 0, zncc = 0, ssim = 0, mc_noise = 0;
  McResult mc;
  Image primary, mc_total, model_total;
};
ScatterCheck check_scatter_model(const Volume& v, const Projection& p, const Spectrum& s,
                                 const McSettings& m, bool grid,
                                 const std::function<void(double)>& progress = {});

// A box of one HU (water is 0) on an anisotropic grid: a slab phantom for scatter checks, its
// centre at the LPS origin.
Volume slab_volume(glm::dvec3 size_mm, glm::dvec3 spacing_mm, std::int16_t hu);

// The scatter-to-primary ratio over the central `share` of the detector (by side): the ratio
// of the scatter's and the primary's means there.
double central_spr(const McTally& t, double share = 0.2);

}  // namespace fluoro
