#include "fluoro/renderer/detector.h"

#include <algorithm>
#include <cmath>
#include <random>
#include <stdexcept>
#include <string>

#include "xrl_call.h"

namespace fluoro {
namespace {

void positive(const char* field, double v, double hi) {
  if (!std::isfinite(v) || v <= 0 || v > hi)
    throw std::invalid_argument(std::string(field) + " must be within (0, " + std::to_string(hi) + "] (got " +
                                std::to_string(v) + ")");
}

constexpr double kJoulePerKev = 1.602176634e-16;

// Separable Gaussian blur with clamped edges.
Image blur(const Image& in, double sigma) {
  const int r = int(std::ceil(3 * sigma));
  std::vector<double> k(2 * r + 1);
  double sum = 0;
  for (int i = -r; i <= r; ++i) sum += k[i + r] = std::exp(-0.5 * i * i / (sigma * sigma));
  for (double& w : k) w /= sum;
  Image tmp(in.cols, in.rows), out(in.cols, in.rows);
  for (int j = 0; j < in.rows; ++j)
    for (int i = 0; i < in.cols; ++i) {
      double a = 0;
      for (int d = -r; d <= r; ++d) a += k[d + r] * in.at(std::clamp(i + d, 0, in.cols - 1), j);
      tmp.at(i, j) = a;
    }
  for (int j = 0; j < in.rows; ++j)
    for (int i = 0; i < in.cols; ++i) {
      double a = 0;
      for (int d = -r; d <= r; ++d) a += k[d + r] * tmp.at(i, std::clamp(j + d, 0, in.rows - 1));
      out.at(i, j) = a;
    }
  return out;
}

}  // namespace

double kerma_per_fluence(const Spectrum& s) {
  double k = 0;
  for (std::size_t b = 0; b < s.kev.size(); ++b) {
    const double mu_en = detail::xrl_call("air", CS_Energy_CP, "Air, Dry (near sea level)", s.kev[b]);   // cm^2/g
    k += s.fluence[b] * s.kev[b] * kJoulePerKev * mu_en * 1000.0;   // Gy per photon/cm^2
  }
  return k;
}

double tube_output_ugy_per_mas(double kvp) { return 50.0 * (kvp / 80.0) * (kvp / 80.0); }

DoseRate dose_per_frame(const Spectrum& s, double kvp, const Exposure& e, double sid_mm, double sod_mm,
                        double pixel_area_mm2, double field_area_mm2, const DetectorModel& d) {
  positive("ma", e.ma, 1000);
  positive("pulse_ms", e.pulse_ms, 1000);
  if (e.output_ugy_per_mas != 0) positive("output_ugy_per_mas", e.output_ugy_per_mas, 1e4);
  positive("sid_mm", sid_mm, 5000);
  positive("sod_mm", sod_mm, sid_mm);
  positive("pixel_area_mm2", pixel_area_mm2, 1e4);
  positive("field_area_mm2", field_area_mm2, 4e6);
  positive("absorbed_fraction", d.absorbed_fraction, 1);
  const double mas = e.ma * e.pulse_ms / 1000.0;
  const double y = e.output_ugy_per_mas != 0 ? e.output_ugy_per_mas : tube_output_ugy_per_mas(kvp);
  auto kerma_ugy_at = [&](double mm) { return y * mas * (1000.0 / mm) * (1000.0 / mm); };   // inverse square
  DoseRate r;
  const double k_det_gy = kerma_ugy_at(sid_mm) * 1e-6;
  const double photons_per_cm2 = k_det_gy / kerma_per_fluence(s);
  r.photons_per_pixel = photons_per_cm2 * pixel_area_mm2 / 100.0 * d.absorbed_fraction;
  r.kerma_irp_ugy = kerma_ugy_at(std::max(sod_mm - 150.0, 1.0));
  r.dap_ugy_cm2 = kerma_ugy_at(sid_mm) * field_area_mm2 / 100.0;   // the same at every plane
  return r;
}

Image detect(const Image& t, double n0, const DetectorModel& d, std::uint64_t seed) {
  positive("photons_per_pixel", n0, 1e12);
  if (!std::isfinite(d.electronic_sigma) || d.electronic_sigma < 0)
    throw std::invalid_argument("electronic_sigma must be finite and >= 0");
  if (!std::isfinite(d.psf_sigma_px) || d.psf_sigma_px < 0 || d.psf_sigma_px > 50)
    throw std::invalid_argument("psf_sigma_px must be within [0, 50]");
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> electronic(0.0, d.electronic_sigma > 0 ? d.electronic_sigma : 1.0);
  Image counts(t.cols, t.rows);
  for (std::size_t k = 0; k < t.px.size(); ++k) {
    const double mean = n0 * std::clamp(t.px[k], 0.0, 1.0);
    double c = mean > 0 ? double(std::poisson_distribution<long long>(mean)(rng)) : 0.0;
    if (d.electronic_sigma > 0) c += electronic(rng);
    counts.px[k] = c;
  }
  if (d.psf_sigma_px > 0) counts = blur(counts, d.psf_sigma_px);
  for (double& c : counts.px) c /= n0;
  return counts;
}

}  // namespace fluoro
