// The detector and its dose (detector.h): what reaches the image after the line integrals.
// Sections:
//   Blur and scatter ...... acquire (the PSF: compare.h's gaussian_blur; the scatter: scatter.cpp)
//   Windows ............... the shutters' field, the ABC's measuring area, DSA's window
//   Water and the ABC ..... water-equivalent thickness, abc_step
//   Dose .................. air kerma, HVL, the tube's output, dose_per_frame
//   Detection ............. quantum and electronic noise (detect)
#include "fluoro/renderer/detector.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "checks.h"
#include "fluoro/renderer/compare.h"
#include "fluoro/renderer/noise.h"
#include "xrl_call.h"

namespace fluoro {
namespace {

using detail::positive;

constexpr double kJoulePerKev = 1.602176634e-16;

// The ABC curve's knee (abc_step): below it only the thinnest patients take kVp lower; above
// it kVp rises once pulse and copper are spent. Interventional curves hold 70-75 kVp through
// the middle of their range.
constexpr double kAbcKneeKvp = 70.0;

}  // namespace

bool Collimation::open(int i, int j, int cols, int rows) const {
  const double x = (i + 0.5) / cols, y = (j + 0.5) / rows;
  return x >= left && x <= 1 - right && y >= top && y <= 1 - bottom;
}

void Collimation::validate() const {
  for (auto [name, v] :
       {std::pair{"left", left}, {"right", right}, {"top", top}, {"bottom", bottom}})
    if (!std::isfinite(v) || v < 0 || v > 0.45)
      throw std::invalid_argument(std::string("collimation.") + name +
                                  " must be within [0, 0.45] (got " + std::to_string(v) + ")");
}

Image acquire(const Image& p, const Acquisition& a, double pixel_mm, std::uint64_t seed) {
  a.collimation.validate();
  if (!std::isfinite(a.scatter.spr) || a.scatter.spr < 0 || a.scatter.spr > 10)
    throw std::invalid_argument("scatter.spr must be within [0, 10]");
  positive("pixel_mm", pixel_mm, 100);
  Image t(p.cols, p.rows);
  const bool shutters = a.collimation.any();
  for (int j = 0; j < p.rows; ++j)
    for (int i = 0; i < p.cols; ++i)
      t.at(i, j) =
          !shutters || a.collimation.open(i, j, p.cols, p.rows) ? std::exp(-p.at(i, j)) : 0.0;
  if (a.scatter.spr > 0) {
    // Scaled so that S / P over the ABC's measuring area is spr, whatever the kernel loses past
    // the field's edges: the ratio the scatter model (estimate_scatter) gives for the centre.
    const Image s = scatter_image(t, p, a.scatter, pixel_mm);
    const double primary = central_signal(p, 1.0, a.collimation);
    const double blurred = central_mean(s, a.collimation);
    const double k = blurred > 0 ? a.scatter.spr * primary / blurred : a.scatter.spr;
    for (std::size_t i = 0; i < t.px.size(); ++i) t.px[i] += k * s.px[i];
  }
  double floor = 1e-6;
  if (a.noise) {
    t = detect(t, a.photons_per_pixel, a.detector, seed);
    floor = 0.5 / a.photons_per_pixel;
  } else if (a.detector.psf_sigma_px > 0) {
    if (a.detector.psf_sigma_px > 50)
      throw std::invalid_argument("psf_sigma_px must be within [0, 50]");
    t = gaussian_blur(t, a.detector.psf_sigma_px);
  }
  for (double& v : t.px) v = -std::log(std::max(v, floor));
  return t;
}

std::array<double, 2> field_window(const Image& p, const Collimation& c) {
  std::vector<double> hit;
  for (int j = 0; j < p.rows; ++j)
    for (int i = 0; i < p.cols; ++i)
      if (c.open(i, j, p.cols, p.rows) && p.at(i, j) > 0) hit.push_back(p.at(i, j));
  double hi = 1.0;
  if (!hit.empty()) {
    const std::size_t k = std::min(hit.size() - 1, std::size_t(0.995 * hit.size()));
    std::nth_element(hit.begin(), hit.begin() + k, hit.end());
    hi = std::max(hit[k], 1e-3);
  }
  return {0.0, hi};
}

namespace {
// The mean of f(pixel) over the central half of the open field in each direction.
template <class F>
double over_centre(const Image& img, const Collimation& c, F f) {
  const double x0 = c.left + 0.25 * (1 - c.left - c.right),
               x1 = 1 - c.right - 0.25 * (1 - c.left - c.right);
  const double y0 = c.top + 0.25 * (1 - c.top - c.bottom),
               y1 = 1 - c.bottom - 0.25 * (1 - c.top - c.bottom);
  double sum = 0;
  long n = 0;
  for (int j = int(y0 * img.rows); j < int(std::ceil(y1 * img.rows)); ++j)
    for (int i = int(x0 * img.cols); i < int(std::ceil(x1 * img.cols)); ++i) {
      sum += f(img.at(i, j));
      ++n;
    }
  return n ? sum / double(n) : 0.0;
}
}  // namespace

double central_mean(const Image& img, const Collimation& c) {
  return over_centre(img, c, [](double v) { return v; });
}

double central_signal(const Image& p, double n0, const Collimation& c) {
  return n0 * over_centre(p, c, [](double v) { return std::exp(-v); });
}

std::array<double, 2> DsaWindow::update(const Image& dsa, const Collimation& c) {
  // The largest 5 x 5 mean over the open field: a vessel of a few pixels' width counts however
  // small a share of the field it fills, and the mean takes the noise's tail down fivefold.
  const int w = dsa.cols, h = dsa.rows, r = 2;
  std::vector<double> rows(dsa.px.size(), 0.0);
  for (int j = 0; j < h; ++j)
    for (int i = 0; i < w; ++i) {
      double sum = 0;
      for (int d = -r; d <= r; ++d) sum += dsa.at(std::clamp(i + d, 0, w - 1), j);
      rows[std::size_t(j) * w + i] = sum / (2 * r + 1);
    }
  double top = 0;
  for (int j = 0; j < h; ++j)
    for (int i = 0; i < w; ++i) {
      if (!c.open(i, j, w, h)) continue;
      double sum = 0;
      for (int d = -r; d <= r; ++d) sum += rows[std::size_t(std::clamp(j + d, 0, h - 1)) * w + i];
      top = std::max(top, sum / (2 * r + 1));
    }
  if (std::isfinite(top)) hi_ = std::max(hi_, 1.1 * top);
  return {-hi_ / 15.0, hi_};
}

double water_equivalent_mm(const Spectrum& s, double transmission) {
  if (!std::isfinite(transmission) || transmission <= 0 || transmission > 1)
    throw std::invalid_argument("transmission must be within (0, 1] (got " +
                                std::to_string(transmission) + ")");
  // Water's mu (1/mm, xraylib's NIST compound) at the spectrum's energies. A session asks every
  // frame with the same few spectra: kept per thread for the last energy grid seen (the
  // memo's lock and lookups are then not paid every frame).
  thread_local std::vector<double> kev_seen, mu;
  if (kev_seen != s.kev) {
    mu.resize(s.kev.size());
    for (std::size_t b = 0; b < s.kev.size(); ++b)
      mu[b] = detail::xrl_compound(CS_Total_CP, "Water, Liquid", s.kev[b]) / 10.0;
    kev_seen = s.kev;
  }
  auto through = [&](double mm) {
    double t = 0;
    for (std::size_t b = 0; b < mu.size(); ++b) t += s.fluence[b] * std::exp(-mu[b] * mm);
    return t;
  };
  double lo = 0, hi = 1000;
  if (through(hi) >= transmission) return hi;
  for (int k = 0; k < 50; ++k) {  // the transmission falls monotonically with the thickness
    const double mid = 0.5 * (lo + hi);
    (through(mid) > transmission ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

AbcState abc_step(const AbcState& now, double measured, double target, const AbcLimits& l) {
  positive("abc target", target, 1e9);
  if (!std::isfinite(measured) || measured < 0)
    throw std::invalid_argument("abc: the measured signal must be >= 0");
  // Signal ~ mA and pulse width exactly, and ~ kVp^k with k about 3 through a patient (output ~
  // kVp^2 times a transmission that rises with the energy); the ratio is bounded so one odd
  // frame cannot swing the tube.
  const double r = std::clamp(target / std::max(measured, 1e-9), 0.125, 8.0);
  AbcState next = now;
  next.ma = std::clamp(now.ma * r, l.ma_min, l.ma_max);
  const double left = r * now.ma / next.ma;  // what mA could not give
  // The curve, from the thinnest patient to the thickest, in four segments: kVp from its least
  // to the knee, the pulse from its shortest to its longest, copper from the most to none, kVp
  // from the knee to its most. Darker moves the first segment not at its thick end one move
  // on; brighter moves the last segment not at its thin end one move back: the same path both
  // ways, so where the ABC settles does not depend on where it came from (within mA's band).
  const double knee = std::clamp(kAbcKneeKvp, l.kvp_min, l.kvp_max);
  const auto& cu = l.cu_steps_mm;  // ascending
  auto step_less = [&] {           // the wheel's step below the copper now
    double v = cu.front();
    for (double c : cu)
      if (c < now.cu_mm - 1e-9) v = c;
    return v;
  };
  auto step_more = [&] {  // the step above
    for (double c : cu)
      if (c > now.cu_mm + 1e-9) return c;
    return cu.back();
  };
  auto kvp_up = [&](double to) {
    next.kvp = std::min({to, now.kvp * std::cbrt(left), now.kvp + l.kvp_step_max});
  };
  auto kvp_down = [&](double to) {
    next.kvp =
        std::max({to, now.kvp * (left < 0.98 ? std::cbrt(left) : 0.98), now.kvp - l.kvp_step_max});
  };
  if (left > 1.02) {  // dark at the most current
    if (l.dose_capped) {
      // Under the cap a longer pulse or less copper only raises the dose rate; a harder beam
      // gives more image per mGy.
      if (now.kvp < l.kvp_max) kvp_up(l.kvp_max);
    } else if (now.kvp < knee) {
      kvp_up(knee);
    } else if (now.pulse_ms < l.pulse_ms_max) {
      next.pulse_ms = std::min(l.pulse_ms_max, now.pulse_ms * left);
    } else if (now.cu_mm > cu.front() + 1e-9) {
      next.cu_mm = step_less();
    } else if (now.kvp < l.kvp_max) {
      kvp_up(l.kvp_max);
    }
  } else if (left < 0.98 || next.ma < 0.25 * l.ma_max) {
    // Too bright at the least current, or current to spare; mA makes up for each move next
    // frame.
    if (now.kvp > knee) {
      kvp_down(knee);
    } else if (now.cu_mm < cu.back() - 1e-9) {
      next.cu_mm = step_more();  // less skin dose for the same image
    } else if (now.pulse_ms > l.pulse_ms_min) {
      next.pulse_ms = std::max(l.pulse_ms_min, now.pulse_ms * (left < 0.98 ? left : 0.8));
    } else if (now.kvp > l.kvp_min) {
      kvp_down(l.kvp_min);
    }
  }
  next.kvp = std::round(next.kvp);
  return next;
}

namespace {
// Air's mass energy-absorption coefficient, cm^2/g (xraylib).
double air_mu_en(double kev) {
  return detail::xrl_compound(CS_Energy_CP, "Air, Dry (near sea level)", kev);
}

}  // namespace

double kerma_per_fluence(const Spectrum& s) {
  double k = 0;
  for (std::size_t b = 0; b < s.kev.size(); ++b)
    k += s.fluence[b] * s.kev[b] * kJoulePerKev * air_mu_en(s.kev[b]) * 1000.0;  // Gy/(1/cm^2)
  return k;
}

double hvl_mm_al(const Spectrum& s) {
  std::vector<double> weight(s.kev.size()), mu(s.kev.size());  // kerma per bin, Al's mu (1/mm)
  for (std::size_t b = 0; b < s.kev.size(); ++b) {
    const double e = s.kev[b];
    weight[b] = s.fluence[b] * e * air_mu_en(e);
    mu[b] = detail::xrl_call("Al", CS_Total, 13, e) * 2.699 / 10.0;
  }
  auto kerma = [&](double mm) {
    double k = 0;
    for (std::size_t b = 0; b < weight.size(); ++b) k += weight[b] * std::exp(-mu[b] * mm);
    return k;
  };
  const double half = 0.5 * kerma(0);
  double lo = 0, hi = 50;
  if (kerma(hi) > half) throw std::invalid_argument("hvl: over 50 mm Al");
  for (int k = 0; k < 60; ++k) {  // kerma falls monotonically with the thickness
    const double mid = 0.5 * (lo + hi);
    (kerma(mid) > half ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

double tube_output_ugy_per_mas(const TubeSettings& t) {
  TubeSettings reference = t;  // what the 50 uGy/mAs is quoted for: 2.5 mm Al, no copper
  reference.al_mm = 2.5;
  reference.cu_mm = 0;
  const Spectrum filtered = Spectrum::tube(t), open = Spectrum::tube(reference);
  const double ratio = filtered.transmitted * kerma_per_fluence(filtered) /
                       (open.transmitted * kerma_per_fluence(open));
  return 50.0 * (t.kvp / 80.0) * (t.kvp / 80.0) * ratio;
}

DoseRate dose_per_frame(const Spectrum& s, const TubeSettings& t, const Exposure& e, double sid_mm,
                        double sod_mm, double pixel_area_mm2, double field_area_mm2,
                        const DetectorModel& d) {
  positive("ma", e.ma, 1000);
  positive("pulse_ms", e.pulse_ms, 1000);
  if (e.output_ugy_per_mas != 0) positive("output_ugy_per_mas", e.output_ugy_per_mas, 1e4);
  positive("sid_mm", sid_mm, 5000);
  positive("sod_mm", sod_mm, sid_mm);
  positive("pixel_area_mm2", pixel_area_mm2, 1e4);
  positive("field_area_mm2", field_area_mm2, 4e6);
  positive("absorbed_fraction", d.absorbed_fraction, 1);
  if (d.grid.present) positive("grid.primary", d.grid.primary, 1);
  const double mas = e.ma * e.pulse_ms / 1000.0;
  const double y = e.output_ugy_per_mas != 0 ? e.output_ugy_per_mas : tube_output_ugy_per_mas(t);
  auto kerma_ugy_at = [&](double mm) {
    return y * mas * (1000.0 / mm) * (1000.0 / mm);
  };  // inverse square
  DoseRate r;
  const double k_det_gy = kerma_ugy_at(sid_mm) * 1e-6;
  const double photons_per_cm2 = k_det_gy / kerma_per_fluence(s);
  r.photons_per_pixel =
      photons_per_cm2 * pixel_area_mm2 / 100.0 * d.grid.primary_share() * d.absorbed_fraction;
  r.kerma_irp_ugy = kerma_ugy_at(std::max(sod_mm - 150.0, 1.0));
  r.kerma_detector_ugy = k_det_gy * 1e6;
  r.dap_ugy_cm2 = kerma_ugy_at(sid_mm) * field_area_mm2 / 100.0;  // the same at every plane
  return r;
}

Image detect(const Image& t, double n0, const DetectorModel& d, std::uint64_t seed) {
  positive("photons_per_pixel", n0, 1e12);
  if (!std::isfinite(d.electronic_sigma) || d.electronic_sigma < 0)
    throw std::invalid_argument("electronic_sigma must be finite and >= 0");
  if (!std::isfinite(d.psf_sigma_px) || d.psf_sigma_px < 0 || d.psf_sigma_px > 50)
    throw std::invalid_argument("psf_sigma_px must be within [0, 50]");
  Image counts(t.cols, t.rows);
  // Pixel k's noise is a function of (seed, k) alone (noise.h): reproducible, in any order.
  std::vector<double> mean(t.px.size());
  for (std::size_t k = 0; k < t.px.size(); ++k)
    mean[k] = std::isnan(t.px[k]) ? 0.0 : n0 * std::clamp(t.px[k], 0.0, 1.0);
  noise::detector_counts(seed, mean.data(), mean.size(), d.electronic_sigma, counts.px.data());
  if (d.psf_sigma_px > 0) counts = gaussian_blur(counts, d.psf_sigma_px);
  for (double& c : counts.px) c /= n0;
  return counts;
}

}  // namespace fluoro
