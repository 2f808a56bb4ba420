// Digital subtraction (DSA) and the roadmap: a mask frame captured at a pose, taken off the
// later frames in the log domain. Encoder threads call apply(); any thread may ask for a new
// mask. Its own mutex guards the mask, the roadmap and the request (a leaf lock: nothing is
// called under it).
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <vector>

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

  // A frame as the subtractor sees it.
  struct Input {
    protocol::Subtraction mode = protocol::Subtraction::off;
    Projection projection;     // the frame's: a mask is only valid at its own
    bool full_quality = true;  // not one of AdaptiveQuality's cheaper levels
    bool noisy = false;        // quantum noise at n0 photons per pixel (the roadmap's floor)
    double n0 = 0;
    Collimation collimation;  // the open field, which DSA's window follows
    // The pixels a device covers now (sim::device_cover; null or empty: none).
    const std::vector<std::uint8_t>* cover = nullptr;
    std::uint64_t take = 0, applied = 0;  // those of the state the frame was rendered from
  };
  struct Shown {
    Image image;
    bool captured = false;  // this frame became the mask
    // The window on the image the subtraction fixes (DSA's; none: the frame's own).
    std::optional<std::array<double, 2>> window;
  };
  // The frame `p` as the mode shows it. A mask is captured on the first frame at a pose (moving
  // the C-arm captures a new one) or when asked for, and only from a full-quality frame: a mask
  // from one of AdaptiveQuality's cheaper frames would leave anatomy in every later
  // subtraction. Until one is captured, DSA shows a blank field and the roadmap the live image
  // alone. The roadmap gathers no opacity under the cover, so a device that moved since the
  // mask stays on top of the vessel map (live) and leaves no trail in it. DSA takes it off with
  // the mask like any anatomy: a device that has not moved cancels, one that moved appears.
  // DSA's window follows the signal from each mask on (detector.h, DsaWindow) over the open
  // field.
  Shown apply(Image p, const Input& in);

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
