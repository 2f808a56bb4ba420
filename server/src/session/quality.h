// AdaptiveQuality per scene (volume, detector, method, beam): cheaper levels while the image
// changes, learnt from each frame's render time; a new session starts from what its neighbours
// measured (QualityMemory). Render thread only.
#pragma once

#include <map>
#include <string>
#include <vector>

#include "fluoro/renderer/adaptive_quality.h"
#include "state.h"

namespace fluoro::server {

using QualityMemory = std::map<std::string, std::vector<double>>;

class SceneQuality {
 public:
  explicit SceneQuality(QualityMemory* memory) : memory_(memory) {}
  // The settings for one frame: `full`, or a cheaper level while `changing`.
  RenderSettings pick(const std::string& volume_id, const SessionState& s,
                      const RenderSettings& full, bool changing);
  void report(double ms);  // the frame's render and readback time

 private:
  QualityMemory* memory_;
  AdaptiveQuality quality_{1000.0 / 30};
  double fps_ = 0;  // the fps and scene quality_ was made for
  std::string scene_;
};

}  // namespace fluoro::server
