// The flat-panel detector and the dose a console shows (docs/PHYSICS.md, "Detector and dose";
// groundwork for the contrast-and-realism issue). Turns a transmission image I/I0 into what a
// pulsed fluoroscope measures: quantum (Poisson) noise at the photon count the exposure gives
// each pixel, electronic noise, and the detector's blur. An approximate, documented model.
#pragma once

#include <array>
#include <cstdint>

#include "fluoro/renderer/image.h"
#include "fluoro/renderer/scatter.h"
#include "fluoro/renderer/spectrum.h"

namespace fluoro {

struct Exposure {
  double ma = 10.0;       // tube current, (0, 1000]
  double pulse_ms = 8.0;  // pulse width per frame, (0, 1000]
  // Air kerma the tube gives at 1 m per mAs (uGy). 0: the default model, tube_output_ugy_per_mas.
  double output_ugy_per_mas = 0.0;
};

struct DetectorModel {
  double absorbed_fraction = 0.7;  // photons the scintillator stops (a quantum efficiency)
  double electronic_sigma = 3.0;   // additive noise, in photons per pixel
  double psf_sigma_px = 0.0;       // Gaussian blur (0: none)
  AntiScatterGrid grid;            // photons_per_pixel counts the primary behind it
};

// Air kerma (Gy) per photon per cm^2 of a spectrum: sum_E S(E) E (mu_en/rho)_air(E) (xraylib).
double kerma_per_fluence(const Spectrum& s);
// The first half-value layer of a spectrum, mm of aluminium: the thickness that halves its air
// kerma (narrow beam; xraylib's Al and air). Throws std::invalid_argument past 50 mm.
double hvl_mm_al(const Spectrum& s);
// The default tube output model (Exposure::output_ugy_per_mas == 0): 50 uGy/mAs at 1 m at
// 80 kVp with 2.5 mm Al, scaling as kVp^2 (a typical diagnostic tube; the real value is
// measured per tube), times what further filtration leaves of it: the ratio of the air kermas
// of the filtered spectrum and of the same kVp through 2.5 mm Al alone (0.1 mm Cu at 80 kVp:
// 0.46). Throws as Spectrum::tube does.
double tube_output_ugy_per_mas(const TubeSettings& t);

struct DoseRate {
  double photons_per_pixel = 0;   // unattenuated, through the grid, absorbed, per frame
  double kerma_irp_ugy = 0;       // per frame at the interventional reference point (SOD - 150 mm)
  double kerma_detector_ugy = 0;  // per frame at the detector, unattenuated (what N0 is made of)
  double dap_ugy_cm2 = 0;         // per frame: air kerma times the field area at the detector
};
// `s` is Spectrum::tube(t). Throws std::invalid_argument naming the field.
DoseRate dose_per_frame(const Spectrum& s, const TubeSettings& t, const Exposure& e, double sid_mm,
                        double sod_mm, double pixel_area_mm2, double field_area_mm2,
                        const DetectorModel& d = {});

// What the detector reports for a transmission image (I/I0 per pixel), as an estimate of I/I0:
// counts = Poisson(N0 I/I0) + N(0, sigma_e), blurred by the PSF, divided by N0. Deterministic
// for a seed.
Image detect(const Image& transmission, double photons_per_pixel, const DetectorModel& d,
             std::uint64_t seed);

// The detector side of one frame, each stage off unless set.
struct Acquisition {
  Collimation collimation;
  ScatterModel scatter;
  bool noise = false;            // quantum and electronic noise at photons_per_pixel
  double photons_per_pixel = 0;  // dose_per_frame(): unattenuated, absorbed, per frame
  DetectorModel detector;        // psf_sigma_px > 0 blurs, with or without noise
  bool any() const {
    return collimation.any() || scatter.spr > 0 || noise || detector.psf_sigma_px > 0;
  }
};
// Rendered line integrals p -> the detected ones: I = exp(-p) inside the field (0 behind the
// shutters), plus scatter, then noise and blur, back to p = -ln I with I floored at half a
// photon (or 1e-6 without noise). pixel_mm: the detector pitch, for the scatter blur.
Image acquire(const Image& line_integral, const Acquisition& a, double pixel_mm,
              std::uint64_t seed);

// A display window for p over the open field only (from 0 to its 99.5th percentile of rays that
// met the volume), so shuttered pixels show black without washing the field out.
std::array<double, 2> field_window(const Image& line_integral, const Collimation& c);
// The display window of a DSA image (p - mask) before any iodine has arrived (the noise and
// misregistration floor); DsaWindow widens it to the signal.
inline constexpr std::array<double, 2> kDsaWindow = {-0.02, 0.3};
// The DSA window of a run: from the mask on, it widens to 1.1 x the largest 5 x 5 mean of the
// subtracted signal over the open field, and never narrows until the next mask (so the vessels
// do not flicker as they fill and wash out). lo = -hi / 15: the background light grey.
class DsaWindow {
 public:
  void reset() { hi_ = kDsaWindow[1]; }
  std::array<double, 2> update(const Image& dsa, const Collimation& c);

 private:
  double hi_ = kDsaWindow[1];
};

// Automatic brightness control: holds the mean signal (photons per pixel, before noise) over
// the central quarter of the field at a target as the anatomy in the beam changes, along a
// dose-rate curve of the usual shape (docs/PHYSICS.md, "Automatic brightness control"): mA
// first; when mA runs out, kVp up to the curve's knee (70), a longer pulse, less copper, then
// more kVp; when the image is too bright, or current is to spare, the same path back: kVp down
// to the knee, more copper (a lower skin dose for the same image), a shorter pulse, then kVp
// below the knee. Under the dose-rate cap only kVp is left (a harder beam gives more image per
// mGy).
struct AbcLimits {
  double ma_min = 0.5, ma_max = 50;
  double kvp_min = 60, kvp_max = 120;
  double kvp_step_max = 5;  // kV per frame, so the image does not jump
  double pulse_ms_min = 4, pulse_ms_max = 12;
  std::array<double, 6> cu_steps_mm = {0.0, 0.1, 0.2, 0.3, 0.6, 0.9};  // the filter wheel
  bool dose_capped = false;  // ma_max is the dose-rate cap's, not the tube's
};
struct AbcState {
  double kvp = 80, ma = 10, pulse_ms = 8, cu_mm = 0.1;
  bool operator==(const AbcState&) const = default;
};
// The next frame's tube settings from this frame's, the measured signal and the target: one
// move besides mA per frame, so each is measured before the next. kVp is kept whole (a
// console's steps); copper moves one step of the wheel (from a value between steps, to the
// step on the side it moves to). Throws std::invalid_argument on a bad target.
AbcState abc_step(const AbcState& now, double measured_photons, double target_photons,
                  const AbcLimits& l = {});
// The mean of N0 * exp(-p) over the central quarter of the field (the ABC's measuring area).
double central_signal(const Image& line_integral, double photons_per_pixel, const Collimation& c);
// The plain mean of an image over the same area.
double central_mean(const Image& img, const Collimation& c);

}  // namespace fluoro
