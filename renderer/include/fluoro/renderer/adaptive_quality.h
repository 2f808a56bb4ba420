// Adaptive quality: holds a session's frame rate while the C-arm moves by choosing a cheaper
// quality level from measured frame times, and returns to full quality on the first frame
// after the motion stops. Pure logic over measured times; the caller renders and reports.
#pragma once

#include <vector>

#include "fluoro/renderer/renderer.h"

namespace fluoro {

class AdaptiveQuality {
 public:
  struct Level {
    double step;            // RenderSettings::step (voxels)
    double rays_per_voxel;  // RenderSettings::rays_per_voxel (0: one ray per pixel)
  };
  // Best first: full quality, then step 1, then fewer rays (docs/BENCHMARKS.md has their
  // measured cost and error).
  static std::vector<Level> default_levels();

  // target_ms: the frame budget (e.g. 1000 / fps, less the encoder's share).
  explicit AdaptiveQuality(double target_ms, std::vector<Level> levels = default_levels());

  // Settings for the next frame: `full` itself when still, a level's step and ray density
  // applied to it while moving.
  RenderSettings next(const RenderSettings& full, bool moving);
  // The measured render time of the frame rendered with the last settings next() returned.
  void report(double render_ms);

  int level() const { return level_; }  // 0 = full quality
  // A new budget (the frame's share of a render thread that more sessions now share); what
  // was measured stays.
  void retarget(double target_ms);
  double target_ms() const { return target_ms_; }

  // The smoothed measured time of each level (ms; < 0: not measured), and a warm start from
  // another controller's: levels this one has not measured take the given times, so a new
  // session on the same scene need not learn from scratch.
  const std::vector<double>& measured() const { return ema_ms_; }
  void seed(const std::vector<double>& measured_ms);

 private:
  double target_ms_;
  std::vector<Level> levels_;
  std::vector<double> ema_ms_;  // smoothed measured time per level (< 0: not measured yet)
  int level_ = 0;
  bool moving_ = false;
};

}  // namespace fluoro
