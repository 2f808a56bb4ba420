// Scatter as the detector sees it (docs/PHYSICS.md, "Scatter"): a kernel superposition fitted
// to the photon Monte Carlo (monte_carlo.h). Each pixel's column of the patient sends the
// detector A(t) P of scatter, t the water-equivalent thickness its line integral p stands for
// and P = e^-p its primary, spread by a kernel of two Gaussians whose widths grow with the
// patient's thickness and the air gap between the patient and the detector. A column thinner
// than the field's centre sends no more than the centre's own (what it scatters towards the
// centre crosses the thicker body between), and air sends nothing: so a field the body does not
// fill, a dark abdomen beside bright lungs and a patient far from the detector scatter as
// transport says. The scatter-to-primary ratio (SPR) over the ABC's measuring area is read off
// the same image.
// Behind the anti-scatter grid A and the kernel are the grid's own (its geometric acceptance),
// plus the scatter that crosses its lamellae (the grid's published T_s beyond the geometry).
#pragma once

#include <vector>

#include "fluoro/renderer/image.h"
#include "fluoro/renderer/spectrum.h"

namespace fluoro {

// The anti-scatter grid in front of the detector, in place by default as on every
// interventional C-arm: it passes `primary` of the primary beam and `scatter` of the scattered
// photons (IEC 60627's T_p and T_s, measured behind 200 mm of water at a 300 x 300 mm field; a
// 15:1, 80 lines/cm interventional grid). The grid costs dose: the ABC makes up for the primary
// it stops.
struct AntiScatterGrid {
  bool present = true;
  double primary = 0.72, scatter = 0.12;
  double primary_share() const { return present ? primary : 1.0; }
  double scatter_share() const { return present ? scatter : 1.0; }
};

// Lead shutters closing in from each edge: the share of the detector's width (left, right) or
// height (top, bottom) each covers, [0, 0.45]. Behind them the primary beam is stopped; the
// field's area (and so DAP and scatter) shrinks with them.
struct Collimation {
  double left = 0, right = 0, top = 0, bottom = 0;
  bool any() const { return left > 0 || right > 0 || top > 0 || bottom > 0; }
  double open_share() const { return (1 - left - right) * (1 - top - bottom); }
  bool open(int i, int j, int cols, int rows) const;  // pixel (i, j) inside the field
  void validate() const;  // throws std::invalid_argument naming the side
  bool operator==(const Collimation&) const = default;
};

// The scatter's spread at the detector: (1 - wide_share) of it a Gaussian of narrow_mm, the
// rest one of wide_mm (each (0, 2000] mm).
struct ScatterKernel {
  double narrow_mm = 40, wide_mm = 40, wide_share = 0;
  bool operator==(const ScatterKernel&) const = default;
};

// Scatter S = k K * Q over the open field, k such that S / P over the central quarter of the
// field (the ABC's measuring area) is spr; 0 is off. The source Q is the scatter each pixel's
// column sends, by its line integral p (`source`, tabulated in steps of kScatterStepP, past the
// end its last); an empty table: the primary P itself (a fixed ratio's blur of the image).
inline constexpr double kScatterStepP = 0.02;
struct ScatterModel {
  double spr = 0;              // [0, 10], as the detector sees it (behind the grid, if any)
  ScatterKernel kernel;        // a fixed ratio's: one 40 mm Gaussian
  std::vector<double> source;  // each finite and >= 0
  bool operator==(const ScatterModel&) const = default;
};
// The line integral past which a ray has met the body (2.5 mm of water at 80 kVp): air
// scatters nothing.
inline constexpr double kScatterBodyP = 0.05;

// The water thickness (mm) whose photon transmission of spectrum `s` equals `transmission`
// (0, 1]: the patient's water-equivalent thickness. Capped at 1000 mm.
double water_equivalent_mm(const Spectrum& s, double transmission);

// What the model needs of a frame besides its line integrals.
struct ScatterScene {
  double centre_to_detector_mm = 350;  // the patient's centre (the isocentre) to the detector
  double pixel_mm = 1;                 // the detector's pitch
  Collimation collimation;
  AntiScatterGrid grid;
};
// One frame's scatter, from its line integrals rendered through `through` (photon counts):
//  - water_mm: the water-equivalent thickness of the mean transmission over the central
//    quarter, gap_mm the air gap it leaves (the centre's distance less half of it, >= 0): the
//    kernels' widths;
//  - spr_no_grid, spr_grid_geometric: the SPR over the central quarter without the grid and
//    behind the grid's geometry alone (what monte_carlo()'s grid scores);
//  - spr: the frame's, behind the grid when present: spr_grid_geometric plus the lamellae's
//    penetration, (T_s / T_p - the geometric ratio at IEC 60627's reference) spr_no_grid;
//    at most 10 (the detector chain's range);
//  - model: what acquire() applies;
//  - transmission: the mean primary over the central quarter it started from (as
//    central_signal gives it, before any clamping), for the ABC to reuse.
// Throws std::invalid_argument naming the bad input.
struct ScatterEstimate {
  double water_mm = 0, gap_mm = 0, spr_no_grid = 0, spr_grid_geometric = 0, spr = 0;
  double transmission = 1;
  ScatterModel model;
};
ScatterEstimate estimate_scatter(const Image& line_integral, const Spectrum& through,
                                 const ScatterScene& scene);

// The model's SPR over the central quarter of a square field of side field_mm at the detector
// behind a uniform slab of water_mm of water, gap_mm before the detector, without the grid or
// behind its geometry alone (analytic: the kernel's Gaussians integrated over the field).
double slab_spr(double water_mm, double gap_mm, double field_mm, bool grid);

// The scatter image K * Q without the scale k, for a transmission image `primary` (I/I0, 0
// behind the shutters) and its line integrals, on a grid of at most 64 blocks a side,
// bilinearly back to the pixels. pixel_mm: the detector's pitch.
Image scatter_image(const Image& primary, const Image& line_integral, const ScatterModel& m,
                    double pixel_mm);

}  // namespace fluoro
