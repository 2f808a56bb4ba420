#include "subtractor.h"

#include <algorithm>
#include <cmath>

#include "fluoro/renderer/detector.h"

namespace fluoro::server {

void Subtractor::request_mask(std::uint64_t from_take, std::uint64_t from_applied) {
  std::lock_guard lock(mutex_);
  requested_ = true;
  requested_take_ = std::max(requested_take_, from_take);
  requested_applied_ = std::max(requested_applied_, from_applied);
}

double Subtractor::roadmap_floor(bool noisy, double n0) {
  return noisy ? 4.0 / std::sqrt(std::max(n0 * 0.05, 1.0)) : 0.01;
}

Subtractor::Shown Subtractor::apply(Image p, const Input& in) {
  Shown out;
  if (in.mode == protocol::Subtraction::off) {
    out.image = std::move(p);
    return out;
  }
  std::lock_guard lock(mutex_);
  const bool asked = requested_ && in.take >= requested_take_ && in.applied >= requested_applied_;
  const bool stale = asked || !mask_ || !mask_projection_ ||
                     !(*mask_projection_ == in.projection) || mask_->px.size() != p.px.size();
  if (stale) {
    if (!in.full_quality) {  // the request stays for the first full-quality frame
      if (in.mode == protocol::Subtraction::roadmap) {
        out.image = std::move(p);
      } else {
        out.window = kDsaWindow;
        out.image = Image(p.cols, p.rows);
      }
      return out;
    }
    if (asked) requested_ = false;  // an older frame at a new pose leaves the request
    out.captured = true;
    mask_ = std::make_shared<Image>(p);
    mask_projection_ = in.projection;
    roadmap_ = Image(p.cols, p.rows);
    window_.reset();
  }
  Image dsa = p;
  for (std::size_t k = 0; k < dsa.px.size(); ++k) dsa.px[k] -= mask_->px[k];
  if (in.mode == protocol::Subtraction::dsa) {
    out.window = window_.update(dsa, in.collimation);  // widens only: the vessels do not flicker
    out.image = std::move(dsa);
    return out;
  }
  // Roadmap: the filled vessel tree taken off the live image, so the vessels show white on
  // live fluoroscopy.
  const double floor = roadmap_floor(in.noisy, in.n0);
  const bool devices = in.cover && in.cover->size() == p.px.size();
  for (std::size_t k = 0; k < p.px.size(); ++k) {
    if (dsa.px[k] > floor && !(devices && (*in.cover)[k]))
      roadmap_.px[k] = std::max(roadmap_.px[k], dsa.px[k]);
    p.px[k] -= roadmap_.px[k];
  }
  out.image = std::move(p);
  return out;
}

}  // namespace fluoro::server
