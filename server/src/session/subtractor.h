// Digital subtraction (DSA) and the roadmap: a mask frame captured at a pose, taken off the
// later frames in the log domain. Encoder threads call apply(); any thread may ask for a new
// mask. Its own mutex guards the mask, the roadmap and the request (a leaf lock: nothing is
// called under it).
#pragma once

#include <memory>
#include <mutex>
#include <optional>
#include <vector>

#include "../encode.h"
#include "fluoro/protocol/messages.h"
#include "fluoro/renderer/detector.h"
#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/image.h"

namespace fluoro::server {

class Subtractor {
 public:
  // The next full-quality frame becomes the mask (of take from_take or later: a DSA run's own
  // mask is never taken from a late frame of the run before), rendered from a state that had
  // applied from_applied controls or more (a frame already rendering when the Mask arrived,
  // from the state before it, is not taken).
  void request_mask(std::uint64_t from_take = 0, std::uint64_t from_applied = 0);

  // The frame `p` (line integrals at `proj`) as the mode shows it; sets o's window where the
  // subtracted image needs a fixed one. A mask is captured on the first frame at a pose
  // (moving the C-arm captures a new one) or when asked for, and only from a full-quality
  // frame: a mask from one of AdaptiveQuality's cheaper frames would leave anatomy in every
  // later subtraction. Until one is captured, DSA shows a blank field and the roadmap the live
  // image alone. noisy: the detector adds quantum noise at n0 photons per pixel.
  // cover (sim::device_cover; empty: none) marks the pixels a device covers now: the roadmap
  // gathers no opacity there, so a device that moved since the mask stays on top of the vessel
  // map (live) and leaves no trail in it. DSA takes it off with the mask like any anatomy: a
  // device that has not moved cancels, one that moved appears.
  // captured (when given) is set when this frame became the mask. take, applied: those of
  // the state the frame was rendered from (sim::SessionState).
  // DSA's window follows the signal from each mask on (detector.h, DsaWindow) over the open
  // field of `c`.
  Image apply(Image p, protocol::Subtraction mode, const Projection& proj, bool full_quality,
              bool noisy, double n0, EncodeOptions& o, const Collimation& c = {},
              const std::vector<std::uint8_t>& cover = {}, bool* captured = nullptr,
              std::uint64_t take = 0, std::uint64_t applied = 0);

  // The roadmap keeps a pixel's opacification only above this (or it would gather the
  // noise's maxima): a few sigma of the subtracted noise.
  static double roadmap_floor(bool noisy, double n0);

 private:
  std::mutex mutex_;
  bool requested_ = false;
  std::uint64_t requested_take_ = 0, requested_applied_ = 0;
  std::shared_ptr<const Image> mask_;
  std::optional<Projection> mask_projection_;
  Image roadmap_;  // per pixel, the most opacified it has been since the mask
  DsaWindow window_;
};

}  // namespace fluoro::server
