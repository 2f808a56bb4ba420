#include "fluoro/renderer/contrast.h"

#include "fluoro/renderer/renderer.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <queue>
#include <stdexcept>
#include <string>

namespace fluoro {
namespace {

void in_range(const char* field, double v, double lo, double hi) {
  if (!std::isfinite(v) || v <= lo || v > hi)
    throw std::invalid_argument(std::string(field) + " must be within (" + std::to_string(lo) +
                                ", " + std::to_string(hi) + "] (got " + std::to_string(v) + ")");
}

}  // namespace

double resting_blood_flow_ml_s(std::string_view vessel) {
  // Resting adult means; the sources are in docs/PHYSICS.md ("Contrast bolus", the flow table).
  // The aorta loses each branch's flow on the way: 80 - 10 = 70 past the brachiocephalic trunk,
  // 70 - 6 - 4 = 60 past the left carotid and subclavian.
  struct Entry {
    std::string_view name;
    double ml_s;
  };
  static constexpr Entry kTable[] = {
      {"aorta_ascending", 80.0},  // the cardiac output, 5 L/min, less ~4 % to the coronaries
      {"aorta_arch", 70.0},      {"aorta_descending", 60.0},
      {"brachiocephalic", 10.0},  // a common carotid plus a subclavian
      {"carotid_left", 6.0},      // common carotid, 6.0 +- 1.3 ml/s (Holdsworth 1999)
      {"subclavian_left", 4.0},   // a vertebral artery and an arm at rest
      {"renal_left", 9.0},       {"renal_right", 9.0},  // 1.1 L/min for both kidneys
      {"iliac_left", 8.0},       {"iliac_right", 8.0},  // half the infrarenal aorta at rest
  };
  for (const Entry& e : kTable)
    if (e.name == vessel) return e.ml_s;
  return 0.0;
}

VesselMap grow_vessels(const Volume& v, glm::dvec3 seed_lps, double lo, double hi,
                       std::size_t max_voxels) {
  v.grid.validate();
  if (!std::isfinite(lo) || !std::isfinite(hi) || hi <= lo)
    throw InvalidSetting("hu_max", "hu_max: must be finite and above hu_min");
  const glm::ivec3 n = v.grid.dims;
  const glm::dvec3 f = v.grid.lps_to_index(seed_lps);
  const glm::ivec3 s{int(std::lround(f.x)), int(std::lround(f.y)), int(std::lround(f.z))};
  if (glm::any(glm::lessThan(s, glm::ivec3(0))) || glm::any(glm::greaterThanEqual(s, n)))
    throw InvalidSetting("seed_mm", "seed_mm: the seed is outside the volume");
  auto at = [&](int i, int j, int k) { return (std::size_t(k) * n.y + j) * n.x + i; };
  auto inside = [&](std::size_t x) { return v.hu[x] >= lo && v.hu[x] <= hi; };
  if (!inside(at(s.x, s.y, s.z)))
    throw InvalidSetting("seed_mm", "seed_mm: the seed's voxel is " +
                                        std::to_string(v.hu[at(s.x, s.y, s.z)]) +
                                        " HU, outside the window");
  VesselMap m;
  m.grid = v.grid;
  m.label.assign(v.grid.voxel_count(), 0);
  std::vector<glm::ivec3> stack = {s};
  m.label[at(s.x, s.y, s.z)] = 1;
  std::size_t count = 1;
  const glm::ivec3 steps[6] = {{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}, {0, 0, -1}};
  while (!stack.empty()) {
    const glm::ivec3 c = stack.back();
    stack.pop_back();
    for (const glm::ivec3& d : steps) {
      const glm::ivec3 q = c + d;
      if (glm::any(glm::lessThan(q, glm::ivec3(0))) || glm::any(glm::greaterThanEqual(q, n)))
        continue;
      const std::size_t x = at(q.x, q.y, q.z);
      if (m.label[x] || !inside(x)) continue;
      m.label[x] = 1;
      if (++count > max_voxels)
        throw InvalidSetting("hu_min", "hu_min: the region grew past " +
                                           std::to_string(max_voxels) +
                                           " voxels (it leaks into the tissue): narrow the window");
      stack.push_back(q);
    }
  }
  return m;
}

Bolus::Bolus(const VesselMap& vessels, const ContrastInjection& inj, const BolusModel& model)
    : injection_(inj), model_(model) {
  vessels.grid.validate();
  if (vessels.label.size() != vessels.grid.voxel_count())
    throw std::invalid_argument("labels: " + std::to_string(vessels.label.size()) +
                                " voxels for a grid of " +
                                std::to_string(vessels.grid.voxel_count()));
  in_range("rate_ml_s", inj.rate_ml_s, 0, 50);
  in_range("duration_s", inj.duration_s, 0, 60);
  in_range("concentration_mg_ml", inj.concentration_mg_ml, 0, 400);
  if (!std::isfinite(inj.start_s) || inj.start_s < 0)
    throw std::invalid_argument("start_s must be finite and >= 0");
  in_range("flow_speed_mm_s", model.flow_speed_mm_s, 0, 5000);
  in_range("blood_flow_ml_s", model.blood_flow_ml_s, 0, 500);
  in_range("alpha", model.alpha, 0, 20);

  const glm::ivec3 n = vessels.grid.dims;
  const glm::dvec3 idx = vessels.grid.lps_to_index(inj.tip_lps);
  const glm::ivec3 tip{int(std::lround(idx.x)), int(std::lround(idx.y)), int(std::lround(idx.z))};
  auto at = [&](int i, int j, int k) { return (std::size_t(k) * n.y + j) * n.x + i; };
  auto where = [&] {
    return "(" + std::to_string(inj.tip_lps.x) + ", " + std::to_string(inj.tip_lps.y) + ", " +
           std::to_string(inj.tip_lps.z) + ") mm";
  };
  if (glm::any(glm::lessThan(tip, glm::ivec3(0))) || glm::any(glm::greaterThanEqual(tip, n)))
    throw std::invalid_argument("tip: " + where() + " is outside the volume");
  if (vessels.label[at(tip.x, tip.y, tip.z)] == 0)
    throw std::invalid_argument("tip: " + where() + " is outside every vessel");

  // Dijkstra over the 26-neighbourhood inside the vessels, edges weighted by their length in
  // mm (anisotropic voxels included). Within ~8 % of the true geodesic (the 26-neighbour
  // metric's error), below a voxel's uncertainty in the arrival time at these flow speeds.
  constexpr float inf = std::numeric_limits<float>::infinity();
  distance_.assign(vessels.label.size(), inf);
  const glm::dvec3 sp = vessels.grid.spacing;
  using Item = std::pair<float, std::size_t>;
  std::priority_queue<Item, std::vector<Item>, std::greater<>> queue;
  distance_[at(tip.x, tip.y, tip.z)] = 0.0f;
  queue.push({0.0f, at(tip.x, tip.y, tip.z)});
  while (!queue.empty()) {
    const auto [d, v] = queue.top();
    queue.pop();
    if (d > distance_[v]) continue;
    const int i = int(v % n.x), j = int((v / n.x) % n.y), k = int(v / (std::size_t(n.x) * n.y));
    for (int dk = -1; dk <= 1; ++dk)
      for (int dj = -1; dj <= 1; ++dj)
        for (int di = -1; di <= 1; ++di) {
          const int a = i + di, b = j + dj, c = k + dk;
          if ((di | dj | dk) == 0 || a < 0 || b < 0 || c < 0 || a >= n.x || b >= n.y || c >= n.z)
            continue;
          const std::size_t w = at(a, b, c);
          if (!vessels.label[w]) continue;
          const float nd = d + float(glm::length(glm::dvec3(di, dj, dk) * sp));
          if (nd < distance_[w]) {
            distance_[w] = nd;
            queue.push({nd, w});
          }
        }
  }
  // g(tau) = (tau / tau_peak)^alpha * exp(alpha - tau / beta), tau_peak = alpha * beta: peak 1 at
  // half the injection's duration.
  beta_ = 0.5 * inj.duration_s / model.alpha;
  peak_ = diluted_mg_ml(inj, model.blood_flow_ml_s);
}

double Bolus::arrival_s(std::size_t voxel) const {
  return injection_.start_s + double(distance_.at(voxel)) / model_.flow_speed_mm_s;
}

double Bolus::curve(double tau) const {
  if (!(tau > 0)) return 0.0;
  const double peak_tau = model_.alpha * beta_;
  return peak_ * std::pow(tau / peak_tau, model_.alpha) * std::exp(model_.alpha - tau / beta_);
}

double Bolus::concentration(std::size_t voxel, double t_s) const {
  const double a = arrival_s(voxel);
  return std::isfinite(a) ? curve(t_s - a) : 0.0;
}

double Bolus::max_distance_mm() const {
  double m = 0;
  for (float d : distance_)
    if (std::isfinite(d)) m = std::max(m, double(d));
  return m;
}

double Bolus::washout_s() const {
  // Past the peak g falls monotonically: step until it stays under 1e-3.
  double tau = model_.alpha * beta_;
  while (curve(tau) >= 1e-3 * peak_) tau += 0.01 * beta_;
  return tau;
}

}  // namespace fluoro
