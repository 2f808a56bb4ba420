#include "fluoro/renderer/monte_carlo.h"

#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <exception>
#include <mutex>
#include <numbers>
#include <random>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "fluoro/renderer/compare.h"
#include "fluoro/renderer/detector.h"
#include "fluoro/renderer/reference.h"
#include "monte_carlo_sampling.h"
#include "parallel.h"
#include "trilinear.h"
#include "xrl_call.h"

namespace fluoro {
namespace {

constexpr double kMeC2Kev = 510.99895;        // the electron's rest energy
constexpr double kHcKevAngstrom = 12.398420;  // q = (E / hc) sin(theta / 2), 1/Angstrom
constexpr double kMinKev = 1.0, kKevStep = 0.25;
constexpr int kQPoints = 4096;
constexpr std::uint64_t kBatch = 4096;  // histories a batch: its seed is (seed, batch number)

// One material's interaction data: cross sections on an energy grid (mm^-1 per g/cm^3) and its
// atoms' S(q) / Z and cumulative F(q)^2 on a q grid.
struct MaterialData {
  std::vector<double> photo, compton, rayleigh, total;
  std::vector<double> s_over_z;  // at q_k = k dq
  std::vector<double> ff2_cum;   // integral of F^2 d(q^2) from 0 to q_k
};

MaterialData material_data(const char* nist, int energies, double q_max) {
  MaterialData m;
  for (int k = 0; k < energies; ++k) {
    const double e = kMinKev + k * kKevStep;
    // cm^2/g x g/cm^3 = 1/cm; a tenth of it per mm.
    m.photo.push_back(0.1 * detail::xrl_compound(CS_Photo_CP, nist, e));
    m.compton.push_back(0.1 * detail::xrl_compound(CS_Compt_CP, nist, e));
    m.rayleigh.push_back(0.1 * detail::xrl_compound(CS_Rayl_CP, nist, e));
    m.total.push_back(m.photo.back() + m.compton.back() + m.rayleigh.back());
  }
  xrl_error* err = nullptr;
  compoundDataNIST* c = GetCompoundDataNISTByName(nist, &err);
  if (!c) {
    const std::string msg = err ? err->message : "unknown";
    xrl_clear_error(&err);
    throw std::runtime_error(std::string("xraylib: ") + nist + ": " + msg);
  }
  // Atoms per gram (up to Avogadro's number) of each element, and the electrons.
  std::vector<std::pair<int, double>> atoms;
  double electrons = 0;
  for (int i = 0; i < c->nElements; ++i) {
    const int z = c->Elements[i];
    const double n = c->massFractions[i] / detail::xrl_call("A", AtomicWeight, z);
    atoms.emplace_back(z, n);
    electrons += n * z;
  }
  FreeCompoundDataNIST(c);
  const double dq = q_max / (kQPoints - 1);
  double cum = 0, prev_f2 = 0;
  for (int k = 0; k < kQPoints; ++k) {
    const double q = k * dq;
    double s = 0, f2 = 0;
    for (const auto& [z, n] : atoms) {
      // xraylib's S(q) table starts at q = 0.001/A (where S is 2e-5 of Z); 0 below it.
      if (q >= 1e-3) s += n * detail::xrl_call("S", SF_Compt, z, q);
      const double f = q > 0 ? detail::xrl_call("F", FF_Rayl, z, q) : double(z);
      f2 += n * f * f;
    }
    m.s_over_z.push_back(std::clamp(s / electrons, 0.0, 1.0));
    if (k > 0) cum += 0.5 * (f2 + prev_f2) * (q * q - (q - dq) * (q - dq));
    m.ff2_cum.push_back(cum);
    prev_f2 = f2;
  }
  return m;
}

struct Physics {
  std::array<MaterialData, 2> m;  // soft tissue, bone
  std::vector<double> majorant;   // mm^-1, per energy point
  double q_max = 0, dq = 0;
  int energies = 0;
  std::vector<std::array<float, 2>> density;  // per HU + 32768 (clamped to air): g/cm^3

  // Linear interpolation on the energy grid.
  double at(const std::vector<double>& t, double e) const {
    const double x = std::clamp((e - kMinKev) / kKevStep, 0.0, double(energies - 1));
    const int i = std::min(int(x), energies - 2);
    const double f = x - i;
    return t[i] + f * (t[i + 1] - t[i]);
  }
  double s_over_z(int mat, double q) const {
    const double x = std::min(q / dq, double(kQPoints - 1));
    const int i = std::min(int(x), kQPoints - 2);
    const double f = x - i;
    const auto& t = m[mat].s_over_z;
    return t[i] + f * (t[i + 1] - t[i]);
  }
};

Physics physics(const Volume& v, const Spectrum& s, const MaterialModel& mm) {
  Physics ph;
  const double e_max = *std::max_element(s.kev.begin(), s.kev.end()) + 1.0;
  ph.energies = int(std::ceil((e_max - kMinKev) / kKevStep)) + 2;
  ph.q_max = e_max / kHcKevAngstrom;
  ph.dq = ph.q_max / (kQPoints - 1);
  ph.m[0] = material_data("Tissue, Soft (ICRP)", ph.energies, ph.q_max);
  ph.m[1] = material_data("Bone, Cortical (ICRP)", ph.energies, ph.q_max);
  ph.density.resize(65536);
  double max_t = 0, max_b = 0;
  const auto [lo, hi] = v.hu_range();
  for (std::size_t k = 0; k < ph.density.size(); ++k) {
    const int h = int(k) - 32768;
    const auto d = mm.density(std::max<double>(h, kHuAirClamp));
    ph.density[k] = {float(d[0]), float(d[1])};
    if (h >= lo && h <= hi) {
      max_t = std::max(max_t, double(float(d[0])));
      max_b = std::max(max_b, double(float(d[1])));
    }
  }
  for (int k = 0; k < ph.energies; ++k)
    ph.majorant.push_back(max_t * ph.m[0].total[k] + max_b * ph.m[1].total[k]);
  return ph;
}

struct Rng {
  std::mt19937_64 g;
  double operator()() { return double(g() >> 11) * 0x1.0p-53; }  // [0, 1)
};
std::uint64_t splitmix(std::uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

// A unit vector at polar angle acos(cost) from d, its azimuth uniform.
glm::dvec3 deflect(glm::dvec3 d, double cost, Rng& rng) {
  const double sint = std::sqrt(std::max(0.0, 1.0 - cost * cost));
  const double phi = 2.0 * std::numbers::pi * rng();
  // Any two unit vectors perpendicular to d.
  const glm::dvec3 a = std::abs(d.x) < 0.9 ? glm::dvec3(1, 0, 0) : glm::dvec3(0, 1, 0);
  const glm::dvec3 e1 = glm::normalize(glm::cross(d, a)), e2 = glm::cross(d, e1);
  return glm::normalize(cost * d + sint * (std::cos(phi) * e1 + std::sin(phi) * e2));
}

// Klein-Nishina (Geant4's G4KleinNishinaCompton sampling of eps = E'/E), each draw kept with
// probability S(q) / Z: the cosine of the angle; `e` becomes the scattered energy.
double compton(const Physics& ph, int mat, double& e, Rng& rng) {
  const double k = e / kMeC2Kev;
  const double eps0 = 1.0 / (1.0 + 2.0 * k), eps0sq = eps0 * eps0;
  const double alpha1 = -std::log(eps0), alpha2 = alpha1 + 0.5 * (1.0 - eps0sq);
  for (;;) {
    double eps, epssq;
    if (alpha1 > alpha2 * rng()) {
      eps = std::exp(-alpha1 * rng());
      epssq = eps * eps;
    } else {
      epssq = eps0sq + (1.0 - eps0sq) * rng();
      eps = std::sqrt(epssq);
    }
    const double onecost = (1.0 - eps) / (eps * k);
    const double sint2 = onecost * (2.0 - onecost);
    if (1.0 - eps * sint2 / (1.0 + epssq) < rng()) continue;
    const double q = (e / kHcKevAngstrom) * std::sqrt(std::max(0.0, 0.5 * onecost));
    if (rng() >= ph.s_over_z(mat, q)) continue;
    e *= eps;
    return 1.0 - onecost;
  }
}

// Rayleigh: q^2 from F^2's cumulative up to this energy's largest q, then (1 + cos^2) / 2.
double rayleigh(const Physics& ph, int mat, double e, Rng& rng) {
  const auto& cum = ph.m[mat].ff2_cum;
  const double q_top = e / kHcKevAngstrom;
  const double x = std::min(q_top / ph.dq, double(kQPoints - 1));
  const int i = std::min(int(x), kQPoints - 2);
  const double top = cum[i] + (x - i) * (cum[i + 1] - cum[i]);
  for (;;) {
    const double target = rng() * top;
    const int j = int(std::upper_bound(cum.begin(), cum.end(), target) - cum.begin()) - 1;
    const int jj = std::clamp(j, 0, kQPoints - 2);
    const double span = cum[jj + 1] - cum[jj];
    const double f = span > 0 ? (target - cum[jj]) / span : 0.0;
    const double q0 = jj * ph.dq, q1 = (jj + 1) * ph.dq;
    const double q2 = q0 * q0 + f * (q1 * q1 - q0 * q0);
    const double cost = std::clamp(1.0 - 2.0 * q2 / (q_top * q_top), -1.0, 1.0);
    if (2.0 * rng() < 1.0 + cost * cost) return cost;
  }
}

// The ray x + t d (t >= 0, mm) against the volume box in index space: [t0, t1], or false. A
// segment of a kilometre stands for the ray (trilinear.h's clip_to_box takes segments).
bool clip(glm::dvec3 xi, glm::dvec3 di, glm::ivec3 n, double& t0, double& t1) {
  constexpr double kReachMm = 1e6;
  if (!detail::clip_to_box(xi, di * kReachMm, n, t0, t1)) return false;
  t0 *= kReachMm;
  t1 *= kReachMm;
  return true;
}

struct Sums {
  std::vector<double> p, p2, s, s2, pg, pg2, sg, sg2;  // primary, scatter; open and grid
  std::uint64_t interactions = 0, scored = 0;
  explicit Sums(std::size_t n) : p(n), p2(n), s(n), s2(n), pg(n), pg2(n), sg(n), sg2(n) {}
};

void in_range(const char* field, double v, double lo, double hi) {
  if (!std::isfinite(v) || v < lo || v > hi)
    throw std::invalid_argument(std::string(field) + " must be within [" + std::to_string(lo) +
                                ", " + std::to_string(hi) + "] (got " + std::to_string(v) + ")");
}

}  // namespace

McResult monte_carlo(const Volume& v, const Projection& p, const Spectrum& s, const McSettings& m,
                     const std::function<void(double)>& progress) {
  in_range("photons", m.photons, kMcMinPhotons, kMcMaxPhotons);
  if (s.kev.empty() || s.kev.size() != s.fluence.size())
    throw std::invalid_argument("spectrum: it has no energies");
  double total_fluence = 0;
  for (std::size_t k = 0; k < s.kev.size(); ++k) {
    in_range("spectrum energy (keV)", s.kev[k], kMinKev, 500.0);
    in_range("spectrum fluence", s.fluence[k], 0.0, 1e300);
    total_fluence += s.fluence[k];
  }
  if (!(total_fluence > 0)) throw std::invalid_argument("spectrum: it has no photons");
  v.grid.validate();
  if (v.grid.voxel_count() > kMcMaxVoxels || v.hu.size() != v.grid.voxel_count())
    throw std::invalid_argument("volume: at most " + std::to_string(kMcMaxVoxels) +
                                " voxels, and one HU for each");
  validate(p.detector);
  const Detector& det = p.detector;
  if (det.cols > kMcMaxPixels || det.rows > kMcMaxPixels)
    throw std::invalid_argument("detector pixels: at most " + std::to_string(kMcMaxPixels) +
                                " a side for the Monte Carlo");
  const double fw = m.field_w_mm > 0 ? m.field_w_mm : det.width_mm;
  const double fh = m.field_h_mm > 0 ? m.field_h_mm : det.height_mm;
  in_range("field width (mm)", fw, 0.01, det.width_mm);
  in_range("field height (mm)", fh, 0.01, det.height_mm);
  in_range("grid ratio", m.grid.ratio, 0.0, 100.0);
  in_range("grid primary transmission", m.grid.primary, 0.01, 1.0);
  in_range("threads", m.threads, 0, 1024);

  const auto start = std::chrono::steady_clock::now();
  const Physics ph = physics(v, s, m.materials);
  // The spectrum's cumulative, to draw energies.
  std::vector<double> cdf;
  double acc = 0;
  for (double f : s.fluence) cdf.push_back(acc += f / total_fluence);
  const glm::dmat3 to_index = glm::inverse(v.grid.index_to_lps_linear());
  const glm::dvec3 origin = v.grid.origin;
  const glm::ivec3 n = v.grid.dims;
  const glm::dvec3 c = p.detector_centre, nrm = p.d;
  const double pu = det.width_mm / det.cols, pv = det.height_mm / det.rows;
  const std::size_t pixels = std::size_t(det.cols) * det.rows;

  auto history = [&](Rng& rng, Sums& sum) {
    const double u_e = rng();
    double e = s.kev[std::min<std::size_t>(
        std::upper_bound(cdf.begin(), cdf.end(), u_e) - cdf.begin(), cdf.size() - 1)];
    const glm::dvec3 aim = c + (rng() - 0.5) * fw * p.u + (rng() - 0.5) * fh * p.v;
    glm::dvec3 x = p.source, d = glm::normalize(aim - p.source);
    const double cos_theta = glm::dot(d, nrm);
    const double w = cos_theta * cos_theta * cos_theta;  // a point source's fluence per area
    bool scattered = false;
    for (;;) {
      const glm::dvec3 xi = to_index * (x - origin), di = to_index * d;
      double t0, t1;
      bool absorbed = false, moved = false;
      if (clip(xi, di, n, t0, t1)) {
        double t = t0;
        for (;;) {
          const double major = ph.at(ph.majorant, e);
          if (!(major > 0)) break;  // an all-air volume: nothing to meet
          t -= std::log(1.0 - rng()) / major;
          if (t >= t1) break;
          const glm::dvec3 at = xi + t * di;
          const int i = std::clamp(int(std::floor(at.x + 0.5)), 0, n.x - 1);
          const int j = std::clamp(int(std::floor(at.y + 0.5)), 0, n.y - 1);
          const int k = std::clamp(int(std::floor(at.z + 0.5)), 0, n.z - 1);
          const auto rho = ph.density[std::size_t(v.at(i, j, k) + 32768)];
          const double mt = rho[0] * ph.at(ph.m[0].total, e), mb = rho[1] * ph.at(ph.m[1].total, e);
          double r = rng() * major;
          if (r >= mt + mb) continue;  // a virtual collision
          ++sum.interactions;
          const int mat = r < mt ? 0 : 1;
          if (mat == 1) r -= mt;
          const double rh = rho[mat];
          const MaterialData& md = ph.m[mat];
          if (r < rh * ph.at(md.photo, e)) {
            absorbed = true;
          } else {
            r -= rh * ph.at(md.photo, e);
            const double cost = r < rh * ph.at(md.compton, e) ? compton(ph, mat, e, rng)
                                                              : rayleigh(ph, mat, e, rng);
            x += t * d;
            d = deflect(d, cost, rng);
            scattered = moved = true;
            if (e < kMinKev) absorbed = true;
          }
          break;
        }
        if (absorbed) return;
        if (moved) continue;
        x += t1 * d;
      }
      // Out of the volume: on to the detector plane.
      const double towards = glm::dot(d, nrm);
      if (towards <= 0) return;
      const double along = glm::dot(c - x, nrm) / towards;
      if (along < 0) return;
      const glm::dvec3 h = x + along * d;
      const double a = glm::dot(h - c, p.u), b = glm::dot(h - c, p.v);
      const double fi = std::floor(a / pu + det.cols / 2.0),
                   fj = std::floor(b / pv + det.rows / 2.0);
      if (fi < 0 || fj < 0 || fi >= det.cols || fj >= det.rows) return;
      const std::size_t px = std::size_t(fj) * det.cols + std::size_t(fi);
      // The grid's focus at h is the direction from the source; its lamellae run along v, so
      // what it stops is the angle across them (in the plane of u and the normal).
      const glm::dvec3 f = glm::normalize(h - p.source);
      const double tan_phi =
          glm::dot(d, p.u) / glm::dot(d, nrm) - glm::dot(f, p.u) / glm::dot(f, nrm);
      const double pass = m.grid.primary * std::max(0.0, 1.0 - m.grid.ratio * std::abs(tan_phi));
      const double score = w * (m.score == McScore::photons ? 1.0 : e), through = score * pass;
      ++sum.scored;
      if (scattered) {
        sum.s[px] += score, sum.s2[px] += score * score;
        sum.sg[px] += through, sum.sg2[px] += through * through;
      } else {
        sum.p[px] += score, sum.p2[px] += score * score;
        sum.pg[px] += through, sum.pg2[px] += through * through;
      }
      return;
    }
  };

  const auto histories = std::uint64_t(std::llround(m.photons));
  const std::uint64_t batches = (histories + kBatch - 1) / kBatch;
  // More threads than cores buy nothing and each holds its own tallies (8 images).
  const int cores = std::max(1, int(std::thread::hardware_concurrency()));
  const int workers = m.threads > 0 ? std::min(m.threads, cores) : cores;
  std::vector<Sums> sums(std::size_t(workers), Sums{pixels});
  std::atomic<std::uint64_t> next{0}, done{0};
  std::atomic<bool> failed{false};
  std::exception_ptr error;
  std::mutex error_mutex;
  auto work = [&](int t) {
    try {
      for (std::uint64_t b; (b = next.fetch_add(1)) < batches;) {
        Rng rng{std::mt19937_64(splitmix(m.seed ^ splitmix(b)))};
        const std::uint64_t count = std::min(kBatch, histories - b * kBatch);
        for (std::uint64_t h = 0; h < count; ++h) history(rng, sums[std::size_t(t)]);
        done.fetch_add(1);
      }
    } catch (...) {
      std::lock_guard lock(error_mutex);
      if (!error) error = std::current_exception();
      next = batches;
      failed = true;
    }
  };
  {
    std::vector<std::jthread> threads;
    threads.reserve(std::size_t(workers));
    for (int t = 0; t < workers; ++t) threads.emplace_back(work, t);
    while (progress && done.load() < batches && !failed.load()) {
      progress(double(done.load()) / double(batches));
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
    }
  }  // the threads join here
  if (error) std::rethrow_exception(error);
  if (progress) progress(1.0);

  // The open field's primary per pixel: N <E> (1 / A_field) times the pixel's integral of
  // cos^3 (8 x 8 points), times T_p behind the grid.
  double mean_e = 0;
  for (std::size_t k = 0; k < s.kev.size(); ++k) mean_e += s.kev[k] * s.fluence[k] / total_fluence;
  if (m.score == McScore::photons) mean_e = 1.0;
  McResult r;
  r.histories = double(histories);
  for (McTally* t : {&r.open, &r.grid})
    t->primary = t->scatter = t->primary_sigma = t->scatter_sigma = Image(det.cols, det.rows);
  Sums all(pixels);
  for (const Sums& w : sums) {
    for (std::size_t k = 0; k < pixels; ++k) {
      all.p[k] += w.p[k], all.p2[k] += w.p2[k], all.s[k] += w.s[k], all.s2[k] += w.s2[k];
      all.pg[k] += w.pg[k], all.pg2[k] += w.pg2[k], all.sg[k] += w.sg[k], all.sg2[k] += w.sg2[k];
    }
    r.interactions += w.interactions;
    r.scored += w.scored;
  }
  const double nh = double(histories);
  for (int j = 0; j < det.rows; ++j)
    for (int i = 0; i < det.cols; ++i) {
      double cos3 = 0;
      for (int b = 0; b < 8; ++b)
        for (int a = 0; a < 8; ++a) {
          const glm::dvec3 at = p.pixel_centre(i + (a + 0.5) / 8 - 0.5, j + (b + 0.5) / 8 - 0.5);
          const double ct = glm::dot(glm::normalize(at - p.source), nrm);
          cos3 += ct * ct * ct / 64;
        }
      const double open = nh * mean_e * cos3 * (pu * pv) / (fw * fh);
      const std::size_t k = std::size_t(j) * det.cols + i;
      auto put = [&](McTally& t, double unit, double ps, double ps2, double ss, double ss2) {
        auto sigma = [&](double sx, double sx2) {
          return std::sqrt(std::max(0.0, sx2 - sx * sx / nh)) / unit;
        };
        t.primary.at(i, j) = ps / unit;
        t.scatter.at(i, j) = ss / unit;
        t.primary_sigma.at(i, j) = sigma(ps, ps2);
        t.scatter_sigma.at(i, j) = sigma(ss, ss2);
      };
      put(r.open, open, all.p[k], all.p2[k], all.s[k], all.s2[k]);
      put(r.grid, open * m.grid.primary, all.pg[k], all.pg2[k], all.sg[k], all.sg2[k]);
    }
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return r;
}

Image beer_lambert_primary(const Volume& v, const Projection& p, const Spectrum& s,
                           const MaterialModel& materials, McScore score, int sub) {
  if (sub < 1 || sub > 16) throw std::invalid_argument("sub-rays: 1..16 a side");
  // Areal density (g/cm^2) of each material: g/cm^3 along mm, a tenth of it per cm.
  const MuTable tissue(
      [&](double hu) { return 0.1 * materials.density(std::max(hu, -1024.0))[0]; });
  const MuTable bone([&](double hu) { return 0.1 * materials.density(std::max(hu, -1024.0))[1]; });
  std::vector<std::array<double, 3>> bins;  // weight, (mu/rho) tissue, bone
  double total = 0;
  for (std::size_t k = 0; k < s.kev.size(); ++k) {
    const double w = s.fluence[k] * (score == McScore::photons ? 1.0 : s.kev[k]);
    bins.push_back({w, mass_attenuation(Material::soft_tissue, s.kev[k]),
                    mass_attenuation(Material::bone, s.kev[k])});
    total += w;
  }
  Image out(p.detector.cols, p.detector.rows);
  detail::parallel_for(out.rows, [&](int j) {
    for (int i = 0; i < out.cols; ++i) {
      double sum = 0;
      for (int b = 0; b < sub; ++b)
        for (int a = 0; a < sub; ++a) {
          const glm::dvec3 at =
              p.pixel_centre(i + (a + 0.5) / sub - 0.5, j + (b + 0.5) / sub - 0.5);
          const double at_t = siddon_ray(v, tissue, p.source, at);
          const double at_b = siddon_ray(v, bone, p.source, at);
          double t = 0;
          for (const auto& [w, mt, mb] : bins) t += w * std::exp(-mt * at_t - mb * at_b);
          sum += t / total;
        }
      out.at(i, j) = sum / (sub * sub);
    }
  });
  return out;
}

ScatterCheck check_scatter_model(const Volume& v, const Projection& p, const Spectrum& s,
                                 const McSettings& m, bool grid,
                                 const std::function<void(double)>& progress) {
  McSettings whole = m;
  whole.field_w_mm = whole.field_h_mm = 0;  // the field is the detector
  whole.score = McScore::photons;           // the renderer's primary and noise are counts
  ScatterCheck c;
  c.grid = grid;
  c.mc = monte_carlo(v, p, s, whole, progress);
  const McTally& t = grid ? c.mc.grid : c.mc.open;
  c.primary = beer_lambert_primary(v, p, s, m.materials, McScore::photons);
  Image line(c.primary.cols, c.primary.rows);
  for (std::size_t k = 0; k < line.px.size(); ++k) line.px[k] = -std::log(c.primary.px[k]);
  // The model as a session's frame runs it, on the exact primary's line integrals.
  ScatterScene scene;
  scene.centre_to_detector_mm = glm::dot(p.detector_centre - v.grid.box_centre_lps(), p.d);
  scene.pixel_mm = p.detector.width_mm / p.detector.cols;
  scene.grid.present = grid;
  const ScatterEstimate est = estimate_scatter(line, s, scene);
  c.water_mm = est.water_mm;
  c.gap_mm = est.gap_mm;
  // Behind the grid the Monte Carlo scores its geometry alone: so is the model held.
  c.model_spr = grid ? est.spr_grid_geometric : est.spr_no_grid;
  c.frame_spr = est.spr;
  c.model_kernel = est.model.kernel;
  c.mc_spr = central_spr(t, 0.5);
  auto model_total = [&](const ScatterModel& sm) {
    Acquisition a;
    a.scatter = sm;
    Image out = acquire(line, a, scene.pixel_mm, 0);
    for (double& x : out.px) x = std::exp(-x);
    return out;
  };
  const Image smooth = gaussian_blur(t.scatter, 1.0);
  c.mc_total = c.primary;
  double noise = 0;
  for (std::size_t k = 0; k < line.px.size(); ++k) {
    c.mc_total.px[k] += smooth.px[k];
    noise += t.scatter_sigma.px[k] / (c.primary.px[k] + t.scatter.px[k]) / double(line.px.size());
  }
  c.mc_noise = noise;
  double least = std::numeric_limits<double>::infinity();
  for (double sigma = 10; sigma <= 400; sigma += 5) {
    const Image fit = model_total(ScatterModel{c.mc_spr, {sigma, sigma, 0}, {}});
    double e = 0;
    for (std::size_t k = 0; k < fit.px.size(); ++k)
      e += (fit.px[k] - c.mc_total.px[k]) * (fit.px[k] - c.mc_total.px[k]);
    if (e < least) least = e, c.fit_sigma_mm = sigma;
  }
  ScatterModel held = est.model;
  held.spr = c.model_spr;
  c.model_total = model_total(held);
  const auto [lo, hi] = std::minmax_element(c.mc_total.px.begin(), c.mc_total.px.end());
  c.mape = mape(c.model_total, c.mc_total);
  c.zncc = zncc(c.model_total, c.mc_total);
  c.ssim = ssim(c.model_total, c.mc_total, std::max(1e-12, *hi - *lo));
  return c;
}

namespace detail {

std::vector<double> scatter_cosines(Scatter kind, bool bone, double kev, int n, std::uint64_t seed,
                                    std::vector<double>* kev_out) {
  if (!(kev >= kMinKev && kev <= 500) || n < 0)
    throw std::invalid_argument("scatter_cosines: kev in [1, 500], n >= 0");
  Volume v = slab_volume({1, 1, 1}, {1, 1, 1}, 0);
  const Physics ph = physics(v, Spectrum::monochromatic(kev), MaterialModel::from_ct());
  Rng rng{std::mt19937_64(splitmix(seed))};
  const int mat = bone ? 1 : 0;
  std::vector<double> out;
  for (int i = 0; i < n; ++i) {
    double e = kev;
    out.push_back(kind == Scatter::compton ? compton(ph, mat, e, rng) : rayleigh(ph, mat, e, rng));
    if (kev_out) kev_out->push_back(e);
  }
  return out;
}

}  // namespace detail

Volume slab_volume(glm::dvec3 size_mm, glm::dvec3 spacing_mm, std::int16_t hu) {
  Volume v;
  v.name = "slab";
  for (int a = 0; a < 3; ++a) {
    in_range("slab size (mm)", size_mm[a], 1e-3, 5000.0);
    in_range("slab spacing (mm)", spacing_mm[a], 1e-3, size_mm[a]);
    v.grid.dims[a] = std::max(1, int(std::lround(size_mm[a] / spacing_mm[a])));
    v.grid.spacing[a] = size_mm[a] / v.grid.dims[a];
  }
  if (v.grid.voxel_count() > kMcMaxVoxels)
    throw std::invalid_argument("slab: more than " + std::to_string(kMcMaxVoxels) + " voxels");
  v.grid.origin = -0.5 * (glm::dvec3(v.grid.dims) - 1.0) * v.grid.spacing;
  v.hu.assign(v.grid.voxel_count(), hu);
  return v;
}

double central_spr(const McTally& t, double share) {
  in_range("share", share, 1e-3, 1.0);
  const int ci = std::max(1, int(std::lround(t.primary.cols * share)));
  const int cj = std::max(1, int(std::lround(t.primary.rows * share)));
  const int i0 = (t.primary.cols - ci) / 2, j0 = (t.primary.rows - cj) / 2;
  double ps = 0, ss = 0;
  for (int j = j0; j < j0 + cj; ++j)
    for (int i = i0; i < i0 + ci; ++i) ps += t.primary.at(i, j), ss += t.scatter.at(i, j);
  return ps > 0 ? ss / ps : std::numeric_limits<double>::infinity();
}

}  // namespace fluoro
