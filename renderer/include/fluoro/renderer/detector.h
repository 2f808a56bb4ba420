// The flat-panel detector and the dose a console shows (docs/PHYSICS.md, "Detector and dose";
// groundwork for the contrast-and-realism issue). Turns a transmission image I/I0 into what a
// pulsed fluoroscope measures: quantum (Poisson) noise at the photon count the exposure gives
// each pixel, electronic noise, and the detector's blur. An approximate, documented model.
#pragma once

#include <cstdint>

#include "fluoro/renderer/image.h"
#include "fluoro/renderer/spectrum.h"

namespace fluoro {

struct Exposure {
  double ma = 10.0;          // tube current, (0, 1000]
  double pulse_ms = 8.0;     // pulse width per frame, (0, 1000]
  // Air kerma the tube gives at 1 m per mAs (uGy). 0: the default model, 50 uGy/mAs at 80 kVp
  // with 2.5 mm Al, scaling as kVp^2 (a typical diagnostic tube; the real value is measured per
  // tube).
  double output_ugy_per_mas = 0.0;
};

struct DetectorModel {
  double absorbed_fraction = 0.7;   // photons the scintillator stops (a quantum efficiency)
  double electronic_sigma = 3.0;    // additive noise, in photons per pixel
  double psf_sigma_px = 0.0;        // Gaussian blur (0: none)
};

// Air kerma (Gy) per photon per cm^2 of a spectrum: sum_E S(E) E (mu_en/rho)_air(E) (xraylib).
double kerma_per_fluence(const Spectrum& s);
// The default tube output model (Exposure::output_ugy_per_mas == 0).
double tube_output_ugy_per_mas(double kvp);

struct DoseRate {
  double photons_per_pixel = 0;   // unattenuated, absorbed, per frame
  double kerma_irp_ugy = 0;       // per frame at the interventional reference point (SOD - 150 mm)
  double dap_ugy_cm2 = 0;         // per frame: air kerma times the field area at the detector
};
// Throws std::invalid_argument naming the field.
DoseRate dose_per_frame(const Spectrum& s, double kvp, const Exposure& e, double sid_mm, double sod_mm,
                        double pixel_area_mm2, double field_area_mm2, const DetectorModel& d = {});

// What the detector reports for a transmission image (I/I0 per pixel), as an estimate of I/I0:
// counts = Poisson(N0 I/I0) + N(0, sigma_e), blurred by the PSF, divided by N0. Deterministic
// for a seed.
Image detect(const Image& transmission, double photons_per_pixel, const DetectorModel& d, std::uint64_t seed);

}  // namespace fluoro
