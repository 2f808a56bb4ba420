// The last frame's payloads, kept so that a C-arm that has not moved costs neither a render nor
// an encode (but h264's, whose stream needs every picture).
#pragma once

#include <cstdint>
#include <memory>
#include <mutex>
#include <vector>

#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/renderer.h"
#include "fluoro/sim/state.h"

namespace fluoro::server {

// What a frame's pixels depend on: equal keys give equal payloads. Made of the groups a frame is
// drawn from, whole, so that a new setting in one of them is in the key by itself. Frames that
// change with time (noise, a bolus, subtraction, the ABC) are never still.
struct FrameKey {
  Projection projection;
  RenderSettings settings;
  sim::DisplayState display;
  sim::EffectsState effects;
  bool message = false, jpeg = false;  // what the viewers want (Viewers::Wants)
  bool operator==(const FrameKey&) const = default;
};
struct StillFrame {
  FrameKey key;
  std::vector<std::uint8_t> payload, jpeg;
  // h264: the display picture, encoded again each frame (a repeated picture is a few bytes of
  // skipped macroblocks, and the session's encoder must see every frame it sends).
  std::vector<std::uint8_t> grey;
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

}  // namespace fluoro::server
