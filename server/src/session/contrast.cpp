#include "contrast.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "../errors.h"
#include "fluoro/protocol/json_text.h"

namespace fluoro::server {
using nlohmann::json;

Injections::Injections(std::string volume_id, std::vector<int> labels,
                       std::map<int, std::string> names, std::shared_ptr<const VesselMap> vessels)
    : volume_id_(std::move(volume_id)),
      labels_(std::move(labels)),
      names_(std::move(names)),
      vessels_(std::move(vessels)) {}

Injections::Accepted Injections::accept(const protocol::Control& c, const protocol::Injection& in,
                                        double t_s, double delay_s) {
  if (in.label && std::find(labels_.begin(), labels_.end(), in.label) == labels_.end()) {
    std::string known;
    for (int l : labels_) known += (known.empty() ? "" : ", ") + std::to_string(l);
    throw ApiError(ErrorCode::bad_request, "label",
                   "volume '" + volume_id_ + "' has no vessel label " + std::to_string(in.label) +
                       " (labels: " + (known.empty() ? "none" : known) + ")");
  }
  std::lock_guard lock(mutex_);
  const auto [at, label] = tip(in);
  // The flow the contrast mixes into: the injection's, else its vessel's resting flow.
  BolusModel model;
  std::string flow_from = "injection";
  if (in.blood_flow_ml_s) {
    model.blood_flow_ml_s = *in.blood_flow_ml_s;
  } else if (const auto n = names_.find(label);
             n != names_.end() && resting_blood_flow_ml_s(n->second) > 0) {
    model.blood_flow_ml_s = resting_blood_flow_ml_s(n->second);
    flow_from = "vessel " + n->second;
  } else {
    flow_from = "default: the vessel's flow is not known";
  }
  if (preparing_ >= kMaxPreparing)
    throw ApiError(ErrorCode::busy, "inject",
                   "this session has " + std::to_string(kMaxPreparing) +
                       " injections being prepared; wait for their 'injection' events");
  json j = json::parse(protocol::to_json(c));
  j["type"] = "injection";
  j["t_s"] = t_s;
  j["tip_mm"] = {at.x, at.y, at.z};
  j["rendered"] = true;
  if (in.device) j["lumen_fill_s"] = delay_s;
  const ContrastInjection injection{at, in.rate_ml_s, in.duration_s, in.concentration_mg_ml,
                                    t_s + delay_s};
  j["vessel_label"] = label;
  j["blood_flow_ml_s"] = model.blood_flow_ml_s;
  j["blood_flow_from"] = flow_from;
  j["peak_mg_ml"] = diluted_mg_ml(injection, model.blood_flow_ml_s);
  Accepted a{injection, model, protocol::dump(j)};
  ++preparing_;
  Given& g = given_[label];
  g.label = label;
  if (const auto n = names_.find(label); n != names_.end()) g.vessel = n->second;
  ++g.injections;
  g.ml += in.rate_ml_s * in.duration_s;
  g.iodine_mg += in.rate_ml_s * in.duration_s * in.concentration_mg_ml;
  echoes_.push_back(a.echo);
  if (echoes_.size() > kKeptInjections) echoes_.erase(echoes_.begin());
  return a;
}

std::vector<Injections::Given> Injections::given() const {
  std::lock_guard lock(mutex_);
  std::vector<Given> out;
  for (const auto& [label, g] : given_) out.push_back(g);
  return out;
}

void Injections::prepared() {
  std::lock_guard lock(mutex_);
  --preparing_;
}

std::vector<std::string> Injections::echoes() const {
  std::lock_guard lock(mutex_);
  return echoes_;
}

std::pair<glm::dvec3, int> Injections::tip(const protocol::Injection& in) {
  if (!vessels_)
    throw ApiError(
        ErrorCode::bad_request, "label",
        "volume '" + volume_id_ + "' has no vessel map: load it with a label volume (labels)");
  const VesselMap& m = *vessels_;
  const glm::ivec3 n = m.grid.dims;
  auto index = [&](glm::ivec3 v) { return (std::size_t(v.z) * n.y + v.y) * n.x + v.x; };
  if (in.tip_mm) {
    const glm::dvec3 tip{(*in.tip_mm)[0], (*in.tip_mm)[1], (*in.tip_mm)[2]};
    const glm::dvec3 f = m.grid.lps_to_index(tip);
    const glm::ivec3 v{int(std::lround(f.x)), int(std::lround(f.y)), int(std::lround(f.z))};
    char where[96];
    std::snprintf(where, sizeof where, "(%.1f, %.1f, %.1f) mm", tip.x, tip.y, tip.z);
    if (glm::any(glm::lessThan(v, glm::ivec3(0))) || glm::any(glm::greaterThanEqual(v, n)))
      throw ApiError(ErrorCode::bad_request, "tip_mm",
                     std::string(where) + " is outside the volume");
    const int l = m.label[index(v)];
    if (l == 0)
      throw ApiError(ErrorCode::bad_request, "tip_mm",
                     std::string(where) + " is outside every vessel");
    if (in.label && l != in.label)
      throw ApiError(ErrorCode::bad_request, "tip_mm",
                     std::string(where) + " lies in vessel " + std::to_string(l) +
                         ", not in label " + std::to_string(in.label));
    return {tip, l};
  }
  // A label alone: its voxel nearest the label's centroid (mid-vessel), computed once.
  if (auto it = label_entry_.find(in.label); it != label_entry_.end())
    return {it->second, in.label};
  glm::dvec3 sum(0.0);
  std::size_t count = 0;
  for (int k = 0; k < n.z; ++k)
    for (int j = 0; j < n.y; ++j)
      for (int i = 0; i < n.x; ++i)
        if (m.label[index({i, j, k})] == in.label) {
          sum += glm::dvec3(i, j, k);
          ++count;
        }
  if (!count)
    throw ApiError(ErrorCode::bad_request, "label",
                   "label " + std::to_string(in.label) + " has no voxel");
  const glm::dvec3 c = sum / double(count);
  glm::ivec3 best{0};
  double best_d = 1e300;
  for (int k = 0; k < n.z; ++k)
    for (int j = 0; j < n.y; ++j)
      for (int i = 0; i < n.x; ++i)
        if (m.label[index({i, j, k})] == in.label) {
          const glm::dvec3 d = (glm::dvec3(i, j, k) - c) * m.grid.spacing;
          if (glm::dot(d, d) < best_d) {
            best_d = glm::dot(d, d);
            best = {i, j, k};
          }
        }
  return {label_entry_[in.label] = m.grid.index_to_lps(glm::dvec3(best)), in.label};
}

void Boluses::add(Renderer& r, int gl, const VesselMap& vessels, const Bolus& b) {
  if (boluses_.size() >= std::size_t(kMaxBoluses))
    throw std::invalid_argument("at most " + std::to_string(kMaxBoluses) +
                                " injections may overlap; wait for one to wash out");
  if (!r.has_vessels(gl)) r.set_vessels(gl, vessels);
  const glm::dvec3 f = vessels.grid.lps_to_index(b.injection().tip_lps);
  const glm::ivec3 tip{int(std::lround(f.x)), int(std::lround(f.y)), int(std::lround(f.z))};
  auto site =
      std::find_if(sites_.begin(), sites_.end(), [&](const Site& x) { return x.tip == tip; });
  if (site == sites_.end()) {
    std::erase_if(sites_, [&](const Site& x) {
      const bool unused = std::none_of(boluses_.begin(), boluses_.end(),
                                       [&](const Active& a) { return a.gpu.site == x.id; });
      if (unused) r.remove_bolus_site(gl, x.id);
      return unused;
    });
    if (int(sites_.size()) >= kMaxSitesPerSession)
      throw std::invalid_argument("a session may fill from at most " +
                                  std::to_string(kMaxSitesPerSession) +
                                  " injection sites at once; wait for a bolus to wash out");
    sites_.push_back({r.add_bolus_site(gl, b.distance_mm()), tip});
    site = sites_.end() - 1;
  }
  const ContrastInjection& in = b.injection();
  const BolusModel& m = b.model();
  boluses_.push_back({IodineBolus{site->id, in.start_s, m.flow_speed_mm_s, b.peak_mg_ml(),
                                  b.tau_peak_s(), m.alpha},
                      in.start_s + b.max_distance_mm() / m.flow_speed_mm_s + b.washout_s()});
}

std::vector<IodineBolus> Boluses::active(double t_s) {
  std::erase_if(boluses_, [&](const Active& b) { return b.end_s < t_s; });
  std::vector<IodineBolus> out;
  for (const Active& b : boluses_) out.push_back(b.gpu);
  return out;
}

void Boluses::release(Renderer& r, int gl) {
  for (const Site& x : sites_) {
    try {
      r.remove_bolus_site(gl, x.id);
    } catch (const std::exception&) {  // the volume is gone already: nothing to free
    }
  }
  sites_.clear();
  boluses_.clear();
}

}  // namespace fluoro::server
