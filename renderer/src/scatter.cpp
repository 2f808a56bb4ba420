// The scatter model (scatter.h): its fit to the photon Monte Carlo, the slab's closed form, and
// the superposition a frame runs on a coarse grid.
#include "fluoro/renderer/scatter.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <numbers>
#include <stdexcept>
#include <string>

#include "checks.h"
#include "fluoro/renderer/detector.h"
#include "xrl_call.h"

namespace fluoro {
namespace {

// Fitted to monte_carlo() scoring photons behind water slabs (80 kVp, SID 1100 mm, 400 mm
// detector): thicknesses 50-300 mm, air gaps 20-350 mm, square fields 100-400 mm at the
// detector, 64 slabs each way (docs/PHYSICS.md, "Scatter"; rms 3.2 % without the grid, 4.9 %
// behind it). The amplitude A(t) = a x^gamma e^(delta x), x = t / 100 mm, is the SPR of an
// infinite field; each Gaussian's width is b_t t + b_g gap + c.
struct Fit {
  double a, gamma, delta;
  double narrow_t, narrow_gap, narrow_c;
  double wide_t, wide_gap, wide_c, wide_share;
};
constexpr Fit kOpen = {1.0425, 0.9495, 0.4024, 0.1280, 0.1047, 0.0, 0.2140, 0.6298, 15.095, 0.9421};
constexpr Fit kGrid = {0.0548, 0.9673, 0.4236, 0.1146, 0.0349, 0.0, 0.2879, 0.1560, 17.538, 0.6752};
// Past 400 mm the amplitude is held (the fit's thickest slab is 300 mm; a thicker patient's SPR
// meets its own limit, 10, before that).
constexpr double kThickestFittedMm = 400;
constexpr int kBlocks = 64;   // the coarse grid's side at most
constexpr double kMaxP = 30;  // the source tables' end: a transmission of 1e-13

using detail::positive;

double amplitude(const Fit& f, double water_mm) {
  const double x = std::min(water_mm, kThickestFittedMm) / 100.0;
  return x > 0 ? f.a * std::pow(x, f.gamma) * std::exp(f.delta * x) : 0.0;
}

ScatterKernel kernel(const Fit& f, double water_mm, double gap_mm) {
  return {std::max(1.0, f.narrow_t * water_mm + f.narrow_gap * gap_mm + f.narrow_c),
          std::max(1.0, f.wide_t * water_mm + f.wide_gap * gap_mm + f.wide_c), f.wide_share};
}

// The mean over the central half (by side) of a field of half-side h of a Gaussian's share
// inside the field, in one dimension: the slab's SPR is A times its square, per Gaussian.
double central_share_1d(double h, double sigma) {
  constexpr int n = 32;
  double sum = 0;
  for (int k = 0; k < n; ++k) {
    const double x = ((k + 0.5) / n - 0.5) * h;
    sum += 0.5 * (std::erf((h - x) / (sigma * std::numbers::sqrt2)) -
                  std::erf((-h - x) / (sigma * std::numbers::sqrt2)));
  }
  return sum / n;
}

// What a column sends, A(t) e^-p, by line integral p for one spectrum, with and without the
// grid: the photon transmission of water tabulated by thickness (0.5 mm steps) and inverted. A
// session renders with the same few spectra: kept per thread for the last one seen.
struct Emission {
  std::vector<double> kev, fluence, open, grid;
};
const Emission& emission(const Spectrum& s) {
  thread_local Emission a;
  if (a.kev == s.kev && a.fluence == s.fluence && !a.open.empty()) return a;
  double total = 0;
  for (double f : s.fluence) total += f;
  if (!(total > 0) || !std::isfinite(total))
    throw std::invalid_argument("scatter: the spectrum is empty");
  std::vector<double> mu(s.kev.size());
  for (std::size_t b = 0; b < s.kev.size(); ++b)
    mu[b] = detail::xrl_compound(CS_Total_CP, "Water, Liquid", s.kev[b]) / 10.0;
  constexpr double step = 0.5;
  constexpr int n = 2001;  // to 1000 mm
  std::vector<double> p(n);
  for (int j = 0; j < n; ++j) {
    double t = 0;
    for (std::size_t b = 0; b < mu.size(); ++b) t += s.fluence[b] * std::exp(-mu[b] * j * step);
    p[j] = -std::log(std::max(t / total, 1e-300));
  }
  const int k_max = int(kMaxP / kScatterStepP);
  a.open.assign(std::size_t(k_max) + 1, 0.0);
  a.grid.assign(std::size_t(k_max) + 1, 0.0);
  int j = 0;
  for (int k = 0; k <= k_max; ++k) {
    const double pk = k * kScatterStepP;
    while (j + 2 < n && p[j + 1] < pk) ++j;  // p rises with the thickness
    const double span = p[j + 1] - p[j];
    const double w = span > 0 ? std::clamp((pk - p[j]) / span, 0.0, 1.0) : 0.0;
    const double mm = (j + w) * step;
    a.open[std::size_t(k)] = amplitude(kOpen, mm) * std::exp(-pk);
    a.grid[std::size_t(k)] = amplitude(kGrid, mm) * std::exp(-pk);
  }
  a.kev = s.kev;
  a.fluence = s.fluence;
  return a;
}

double lookup(const std::vector<double>& table, double p) {
  const double x = (p > 0 ? std::min(p, kMaxP + 1) : 0.0) / kScatterStepP;  // NaN: 0
  const std::size_t k = std::size_t(x);
  if (k + 1 >= table.size()) return table.back();
  const double w = x - double(k);
  return table[k] + w * (table[k + 1] - table[k]);
}

// A frame's source table: nothing below the body's line integral, the centre's emission for
// columns thinner than the centre (line integral p_c), each column's own past it.
std::vector<double> source_table(const std::vector<double>& emitted, double p_c) {
  std::vector<double> q(emitted.size());
  const double centre = lookup(emitted, p_c);
  for (std::size_t k = 0; k < q.size(); ++k) {
    const double pk = double(k) * kScatterStepP;
    q[k] = pk < kScatterBodyP ? 0.0 : pk < p_c ? centre : emitted[k];
  }
  return q;
}

// A Gaussian's taps -r..r in units of the image's pixels, normalised over the whole Gaussian
// (to 4 sigma) and then cut at the image's size n: what falls past the image is lost, not
// folded back in (no scatter comes from beyond the field, which the image holds).
std::vector<double> taps(double sigma, int n) {
  const int full = int(std::ceil(4 * sigma)), r = std::min(full, n);
  double sum = 0;
  for (int i = -full; i <= full; ++i) sum += std::exp(-0.5 * i * i / (sigma * sigma));
  std::vector<double> k(2 * std::size_t(r) + 1);
  const auto centre = k.begin() + r;  // tap d at centre[d]
  for (int i = -r; i <= r; ++i) centre[i] = std::exp(-0.5 * i * i / (sigma * sigma)) / sum;
  return k;
}

// Separable Gaussian blur with nothing outside the image.
Image blur_zero(const Image& in, double sigma) {
  const std::vector<double> k = taps(sigma, std::max(in.cols, in.rows));
  const int r = int(k.size() / 2);
  const auto centre = k.begin() + r;
  Image tmp(in.cols, in.rows), out(in.cols, in.rows);
  for (int j = 0; j < in.rows; ++j)
    for (int i = 0; i < in.cols; ++i) {
      double a = 0;
      for (int d = std::max(-r, -i); d <= std::min(r, in.cols - 1 - i); ++d)
        a += centre[d] * in.at(i + d, j);
      tmp.at(i, j) = a;
    }
  for (int j = 0; j < in.rows; ++j)
    for (int i = 0; i < in.cols; ++i) {
      double a = 0;
      for (int d = std::max(-r, -j); d <= std::min(r, in.rows - 1 - j); ++d)
        a += centre[d] * tmp.at(i, j + d);
      out.at(i, j) = a;
    }
  return out;
}

// What blur_zero then central_mean() would give, without the image: each pixel's weight is the
// mean over the central quarter (central_mean's pixels) of its taps, separably.
double central_blurred(const Image& in, double sigma, const Collimation& c) {
  const std::vector<double> k = taps(sigma, std::max(in.cols, in.rows));
  const int r = int(k.size() / 2);
  // The measuring area's pixels along one axis, as central_mean() takes them.
  auto weights = [&](double lo_cut, double hi_cut, int n) {
    const double lo = lo_cut + 0.25 * (1 - lo_cut - hi_cut),
                 hi = 1 - hi_cut - 0.25 * (1 - lo_cut - hi_cut);
    const int a = int(lo * n), b = int(std::ceil(hi * n));
    std::vector<double> w(std::size_t(std::max(n, 0)), 0.0);
    const auto centre = k.begin() + r;  // tap d at centre[d]
    for (int i = 0; i < n; ++i)
      for (int x = std::max(a, i - r); x < std::min(b, i + r + 1); ++x)
        w[std::size_t(i)] += centre[x - i] / double(b - a);
    return w;
  };
  const std::vector<double> wx = weights(c.left, c.right, in.cols),
                            wy = weights(c.top, c.bottom, in.rows);
  double sum = 0;
  for (int j = 0; j < in.rows; ++j) {
    double row = 0;
    for (int i = 0; i < in.cols; ++i) row += wx[std::size_t(i)] * in.at(i, j);
    sum += wy[std::size_t(j)] * row;
  }
  return sum;
}

int block_of(const Image& img) {
  return std::max(1, (std::max(img.cols, img.rows) + kBlocks - 1) / kBlocks);
}

// The kernel applied to a coarse source image whose blocks are f pixels of pixel_mm.
Image spread(const Image& source, const ScatterKernel& k, double block_mm) {
  Image narrow = blur_zero(source, k.narrow_mm / block_mm);
  if (k.wide_share <= 0) return narrow;
  const Image wide = blur_zero(source, k.wide_mm / block_mm);
  for (std::size_t i = 0; i < narrow.px.size(); ++i)
    narrow.px[i] += k.wide_share * (wide.px[i] - narrow.px[i]);
  return narrow;
}

// Block means of f x f pixels of each image `value(i, j)` fills (several at once, one pass),
// from every (f / 4)-th pixel each way: the kernels are many blocks wide, and a frame of
// 1024^2 pixels costs what one of 256^2 does.
template <std::size_t N, class F>
std::array<Image, N> block_means(int cols, int rows, int f, F value) {
  const int cw = (cols + f - 1) / f, ch = (rows + f - 1) / f, step = std::max(1, f / 4);
  auto samples = [&](int n) {  // each block's pixels along one axis, at least its first
    std::vector<int> at;
    for (int a = 0; a < n; a += f) {
      const int b = std::min(a + f, n);
      if (a + step / 2 >= b) at.push_back(a);
      for (int x = a + step / 2; x < b; x += step) at.push_back(x);
    }
    return at;
  };
  const std::vector<int> xs = samples(cols), ys = samples(rows);
  std::array<Image, N> out;
  for (Image& o : out) o = Image(cw, ch);
  std::vector<int> n(std::size_t(cw) * ch, 0);
  std::array<double, N> v{};
  for (int j : ys)
    for (int i : xs) {
      value(i, j, v);
      const std::size_t b = std::size_t(j / f) * cw + std::size_t(i / f);
      for (std::size_t m = 0; m < N; ++m) out[m].px[b] += v[m];
      ++n[b];
    }
  for (Image& o : out)
    for (std::size_t b = 0; b < o.px.size(); ++b) o.px[b] /= n[b];
  return out;
}

void check_model(const ScatterModel& m) {
  if (!std::isfinite(m.spr) || m.spr < 0 || m.spr > 10)
    throw std::invalid_argument("scatter.spr must be within [0, 10]");
  positive("scatter.kernel.narrow_mm", m.kernel.narrow_mm, 2000);
  positive("scatter.kernel.wide_mm", m.kernel.wide_mm, 2000);
  if (!(m.kernel.wide_share >= 0 && m.kernel.wide_share <= 1))
    throw std::invalid_argument("scatter.kernel.wide_share must be within [0, 1]");
  for (double q : m.source)
    if (!std::isfinite(q) || q < 0)
      throw std::invalid_argument("scatter.source must be finite and >= 0");
}

}  // namespace

double slab_spr(double water_mm, double gap_mm, double field_mm, bool grid) {
  if (!std::isfinite(water_mm) || water_mm < 0 || water_mm > 1000)
    throw std::invalid_argument("slab_spr: water_mm must be within [0, 1000]");
  if (!std::isfinite(gap_mm) || gap_mm < 0 || gap_mm > 5000)
    throw std::invalid_argument("slab_spr: gap_mm must be within [0, 5000]");
  positive("slab_spr: field_mm", field_mm, 5000);
  const Fit& f = grid ? kGrid : kOpen;
  const ScatterKernel k = kernel(f, water_mm, gap_mm);
  const double h = 0.5 * field_mm;
  const double narrow = std::pow(central_share_1d(h, k.narrow_mm), 2);
  const double wide = std::pow(central_share_1d(h, k.wide_mm), 2);
  return amplitude(f, water_mm) * (narrow + k.wide_share * (wide - narrow));
}

ScatterEstimate estimate_scatter(const Image& p, const Spectrum& through, const ScatterScene& sc) {
  if (p.px.empty()) throw std::invalid_argument("scatter: the image is empty");
  positive("scatter: centre_to_detector_mm", sc.centre_to_detector_mm, 5000);
  positive("scatter: pixel_mm", sc.pixel_mm, 100);
  sc.collimation.validate();
  if (sc.grid.present) {
    positive("grid.primary", sc.grid.primary, 1);
    positive("grid.scatter", sc.grid.scatter, 1);
  }
  const Emission& emitted = emission(through);
  const Collimation& c = sc.collimation;
  ScatterEstimate e;
  e.transmission = central_signal(p, 1.0, c);
  double transmission = e.transmission;
  if (!(transmission >= 1e-12)) transmission = 1e-12;  // NaN too
  transmission = std::min(transmission, 1.0);
  e.water_mm = water_equivalent_mm(through, transmission);
  e.gap_mm = std::max(0.0, sc.centre_to_detector_mm - 0.5 * e.water_mm);
  const double p_c = -std::log(transmission);
  const std::vector<double> open = source_table(emitted.open, p_c),
                            geometric = source_table(emitted.grid, p_c);
  // The sources over the open field, block by block, both at once.
  const int f = block_of(p);
  const auto [q_open, q_grid] =
      block_means<2>(p.cols, p.rows, f, [&](int i, int j, std::array<double, 2>& v) {
        const double x = p.at(i, j);
        if (!c.open(i, j, p.cols, p.rows) || !std::isfinite(x))
          v = {0.0, 0.0};
        else
          v = {lookup(open, x), lookup(geometric, x)};
      });
  // The scatter is smooth enough to average over the coarse blocks; the primary is not (a
  // block half in air would count it): its mean is the pixels' own.
  const double block_mm = f * sc.pixel_mm;
  auto ratio = [&](const Image& q, const Fit& fit) {
    const ScatterKernel k = kernel(fit, e.water_mm, e.gap_mm);
    const double narrow = central_blurred(q, k.narrow_mm / block_mm, c),
                 wide = central_blurred(q, k.wide_mm / block_mm, c);
    return (narrow + k.wide_share * (wide - narrow)) / transmission;
  };
  e.spr_no_grid = std::min(ratio(q_open, kOpen), 10.0);
  e.spr_grid_geometric = std::min(ratio(q_grid, kGrid), 10.0);
  // What crosses the lamellae: the published T_s / T_p beyond the geometric ratio the model
  // gives at IEC 60627's reference (200 mm of water, a 300 x 300 mm field, 20 mm gap).
  static const double reference = slab_spr(200, 20, 300, true) / slab_spr(200, 20, 300, false);
  const double penetration =
      std::max(0.0, sc.grid.scatter / sc.grid.primary - reference) * e.spr_no_grid;
  e.spr = std::min(sc.grid.present ? e.spr_grid_geometric + penetration : e.spr_no_grid, 10.0);
  e.model.spr = e.spr;
  e.model.kernel = kernel(sc.grid.present ? kGrid : kOpen, e.water_mm, e.gap_mm);
  e.model.source = sc.grid.present ? geometric : open;
  return e;
}

Image scatter_image(const Image& primary, const Image& p, const ScatterModel& m, double pixel_mm) {
  check_model(m);
  positive("pixel_mm", pixel_mm, 100);
  if (primary.cols != p.cols || primary.rows != p.rows)
    throw std::invalid_argument("scatter_image: the primary and the line integrals differ in size");
  const int f = block_of(p);
  const auto [source] =
      block_means<1>(p.cols, p.rows, f, [&](int i, int j, std::array<double, 1>& v) {
        if (m.source.empty())
          v[0] = primary.at(i, j);
        else
          v[0] = primary.at(i, j) > 0 ? lookup(m.source, p.at(i, j)) : 0.0;  // the open field
      });
  Image s = spread(source, m.kernel, f * pixel_mm);
  if (f == 1) return s;
  Image out(p.cols, p.rows);
  const int cw = s.cols, ch = s.rows;
  for (int j = 0; j < p.rows; ++j) {
    const double y = std::clamp((j + 0.5) / f - 0.5, 0.0, double(ch - 1));
    const int y0 = std::min(int(y), std::max(ch - 2, 0)), y1 = std::min(y0 + 1, ch - 1);
    for (int i = 0; i < p.cols; ++i) {
      const double x = std::clamp((i + 0.5) / f - 0.5, 0.0, double(cw - 1));
      const int x0 = std::min(int(x), std::max(cw - 2, 0)), x1 = std::min(x0 + 1, cw - 1);
      const double fx = x - x0, fy = y - y0;
      out.at(i, j) = (1 - fy) * ((1 - fx) * s.at(x0, y0) + fx * s.at(x1, y0)) +
                     fy * ((1 - fx) * s.at(x0, y1) + fx * s.at(x1, y1));
    }
  }
  return out;
}

}  // namespace fluoro
