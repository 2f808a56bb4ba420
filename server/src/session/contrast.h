// A session's contrast: the injections it accepts (io threads) and the boluses they become on
// the GPU (render thread).
#pragma once

#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include <glm/glm.hpp>

#include "fluoro/protocol/messages.h"
#include "fluoro/renderer/contrast.h"
#include "fluoro/renderer/renderer.h"

namespace fluoro::server {

// Injections one session may have queued, and the echoes describe() keeps.
inline constexpr int kMaxPreparing = 2;
inline constexpr std::size_t kKeptInjections = 64;
// The share of a volume's bolus sites one session may hold (others get the rest).
inline constexpr int kMaxSitesPerSession = kMaxBolusSites / 2;

// Io threads (apply): checks an injection against the volume's vessels, finds its tip, bounds
// the distance fields being prepared and keeps the echoes. Its mutex is taken under the
// session's state mutex (lock order: state, then injections), never the other way.
class Injections {
 public:
  // names: the labels' vessel names where known, for their blood flow (contrast.h,
  // resting_blood_flow_ml_s).
  Injections(std::string volume_id, std::vector<int> labels, std::map<int, std::string> names,
             std::shared_ptr<const VesselMap> vessels);

  struct Accepted {
    ContrastInjection injection;
    BolusModel model;  // its blood flow: the injection's, the vessel's, or the default
    std::string echo;  // the "injection" event every subscriber is told
  };
  // Throws ApiError: an unknown label, a tip outside the volume or its vessel (field "label" or
  // "tip_mm"), or kMaxPreparing being prepared already (busy, "inject"). The bolus starts
  // delay_s after t_s (the time a catheter's lumen takes to fill: the echo's lumen_fill_s).
  Accepted accept(const protocol::Control& c, const protocol::Injection& in, double t_s,
                  double delay_s = 0);
  void prepared();  // a distance field is done, or failed

  std::vector<std::string> echoes() const;  // the last kKeptInjections accepted (JSON)
  // The contrast given into each vessel label (0: a volume without labels), since the session
  // began: what the injector delivered once it accepted, whether or not the bolus rendered.
  struct Given {
    int label = 0;
    std::string vessel;  // the label's name, where the volume has one
    int injections = 0;
    double ml = 0, iodine_mg = 0;
  };
  std::vector<Given> given() const;  // by label
  const std::shared_ptr<const VesselMap>& vessels() const { return vessels_; }

 private:
  // Under mutex_: the tip and the label it lies in.
  std::pair<glm::dvec3, int> tip(const protocol::Injection& in);

  const std::string volume_id_;
  const std::vector<int> labels_;
  const std::map<int, std::string> names_;
  const std::shared_ptr<const VesselMap> vessels_;  // null: the volume has none
  mutable std::mutex mutex_;
  std::map<int, glm::dvec3> label_entry_;  // the injection point of each label (computed once)
  int preparing_ = 0;
  std::vector<std::string> echoes_;
  std::map<int, Given> given_;  // at most one a label of the volume's
};

// Render thread only: the distance-field sites this session holds on its volume's texture and
// the boluses filling from them.
class Boluses {
 public:
  // Throws std::invalid_argument when kMaxBoluses overlap already, or the session holds its
  // share of sites (sites no bolus uses any more make room first).
  void add(Renderer& r, int gl_id, const VesselMap& vessels, const Bolus& b);
  // The boluses still filling at t_s (session seconds); washed-out ones are dropped.
  std::vector<IodineBolus> active(double t_s);
  int count() const { return int(boluses_.size()); }
  void release(Renderer& r, int gl_id);  // frees the sites (the volume may be gone already)

 private:
  struct Active {
    IodineBolus gpu;
    double end_s;  // the bolus has washed out of every voxel
  };
  struct Site {
    int id;
    glm::ivec3 tip;  // voxel
  };
  std::vector<Active> boluses_;
  std::vector<Site> sites_;
};

}  // namespace fluoro::server
