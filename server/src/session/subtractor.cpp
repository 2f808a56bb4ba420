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

Image Subtractor::apply(Image p, protocol::Subtraction mode, const Projection& proj,
                        bool full_quality, bool noisy, double n0, EncodeOptions& o,
                        const Collimation& c, const std::vector<std::uint8_t>& cover,
                        bool* captured, std::uint64_t take, std::uint64_t applied) {
  if (mode == protocol::Subtraction::off) return p;
  std::lock_guard lock(mutex_);
  const bool asked = requested_ && take >= requested_take_ && applied >= requested_applied_;
  const bool stale = asked || !mask_ || !mask_projection_ || !(*mask_projection_ == proj) ||
                     mask_->px.size() != p.px.size();
  if (stale) {
    if (!full_quality) {  // the request stays for the first full-quality frame
      if (mode == protocol::Subtraction::roadmap) return p;
      o.window_lo = kDsaWindow[0];
      o.window_hi = kDsaWindow[1];
      return Image(p.cols, p.rows);
    }
    if (asked) requested_ = false;  // an older frame at a new pose leaves the request
    if (captured) *captured = true;
    mask_ = std::make_shared<Image>(p);
    mask_projection_ = proj;
    roadmap_ = Image(p.cols, p.rows);
    window_.reset();
  }
  Image dsa = p;
  for (std::size_t k = 0; k < dsa.px.size(); ++k) dsa.px[k] -= mask_->px[k];
  if (mode == protocol::Subtraction::dsa) {
    const auto w = window_.update(dsa, c);  // widens only: the vessels do not flicker
    o.window_lo = w[0];
    o.window_hi = w[1];
    return dsa;
  }
  // Roadmap: the filled vessel tree taken off the live image, so the vessels show white on
  // live fluoroscopy.
  const double floor = roadmap_floor(noisy, n0);
  const bool devices = cover.size() == p.px.size();
  for (std::size_t k = 0; k < p.px.size(); ++k) {
    if (dsa.px[k] > floor && !(devices && cover[k]))
      roadmap_.px[k] = std::max(roadmap_.px[k], dsa.px[k]);
    p.px[k] -= roadmap_.px[k];
  }
  return p;
}

}  // namespace fluoro::server
