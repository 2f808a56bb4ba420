// A frame after its render: the detector chain, its payloads, and the still-frame cache that
// lets a C-arm that has not moved cost neither a render nor an encode.
#pragma once

#include <cstdint>
#include <memory>
#include <mutex>
#include <vector>

#include "../encode.h"
#include "fluoro/renderer/detector.h"
#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/renderer.h"
#include "state.h"

namespace fluoro::server {

// What a frame's pixels depend on: equal keys give equal payloads. Frames that change with
// time (noise, a bolus, subtraction, the ABC) are never still.
struct FrameKey {
  Projection projection;
  RenderSettings settings;
  protocol::PixelFormat format;
  int jpeg_quality;
  bool radiograph, message, jpeg;
  Collimation collimation;  // the static detector effects
  double blur_px, scatter_spr;
  bool scatter, grid;
  bool operator==(const FrameKey&) const = default;
};
struct StillFrame {
  FrameKey key;
  std::vector<std::uint8_t> payload, jpeg;
};

// The last frame's payloads. The encoders keep, the render thread finds; a leaf mutex.
class StillCache {
 public:
  std::shared_ptr<const StillFrame> find(const FrameKey& k) const;
  void keep(std::shared_ptr<const StillFrame> f);

 private:
  mutable std::mutex mutex_;
  std::shared_ptr<const StillFrame> last_;
};

// The detector chain on a frame's line integrals (noise, blur, scatter at `spr` (0: none),
// shutters: the state's effects at n0 photons per pixel; `number` seeds the noise), and the
// display window the shutters call for.
Image develop(Image p, const SessionState& s, double n0, double spr, std::uint64_t number,
              EncodeOptions& o);

// A frame's mean primary transmission exp(-p) over the ABC's measuring area (the centre of the
// open field): what the scatter model and the ABC both start from, computed once a frame.
double central_transmission(const SessionState& s, const Image& line_integral);

// The scatter-to-primary ratio a frame gets behind the grid: the state's fixed scatter_spr, or
// the scatter model's from the frame's central transmission (its water-equivalent thickness,
// through the tube's spectrum) and the open field's area; 0 without scatter.
ScatterEstimate frame_scatter(const SessionState& s, double transmission);

}  // namespace fluoro::server
