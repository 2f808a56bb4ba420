// One frame of the simulation: what a session streams, POST /v1/render answers and `fluoro
// render` writes, made by the same functions in the same order, so that the three cannot drift.
// The steps are apart so that a session can run them on its own threads (the render thread
// plans, renders, perhaps in bands, and exposes; an encoder thread develops); render_frame()
// runs them all for a caller with one thread.
//
//   plan_frame   the projection and the full-quality render settings: the tube's beam, the
//                devices (a filling lumen with them), the motion at the frame's phases, boluses
//   (render)     Renderer::render, whole or in bands of rows
//   expose       the pulse's dose and photons, the frame's scatter and the ABC's measure
//   develop      the detector chain (scatter, blur, noise, shutters) and the display window
//
// Nothing here makes a GL call itself: the Renderer does, on the thread that owns its context.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <vector>

#include <glm/glm.hpp>

#include "fluoro/protocol/messages.h"
#include "fluoro/renderer/contrast.h"
#include "fluoro/renderer/detector.h"
#include "fluoro/renderer/devices.h"
#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/image.h"
#include "fluoro/renderer/renderer.h"
#include "fluoro/sim/physiology.h"
#include "fluoro/sim/state.h"

namespace fluoro::sim {

// When a frame is made.
struct FrameTime {
  double t_s = 0;            // seconds since the simulation began: motion, contrast, lumens
  std::uint64_t number = 1;  // the frame's number, from 1: it seeds the noise
};

struct FramePlan {
  Projection projection;
  RenderSettings settings;       // full quality (a session may take a cheaper level)
  Physiology::Frame physiology;  // breathing and the heartbeat; settings.motion is its field
};
// devices: the state's scene with any filling lumen at t_s (a session keeps one per fill), or
// the state's own; boluses: the contrast filling at t_s (they need the material channels).
FramePlan plan_frame(const SessionState& s, glm::dvec3 box_centre, Physiology::Frame physiology,
                     std::shared_ptr<const DeviceScene> devices, std::vector<IodineBolus> boluses,
                     double t_s);

struct Exposed {
  DoseRate pulse;           // one pulse's dose; photons_per_pixel is the frame's n0
  double transmission = 1;  // mean primary exp(-p) over the ABC's area (1 without the ABC)
  ScatterEstimate scatter;  // the frame's scatter-to-primary ratio behind the grid (0: none)
};
// The rendered line integrals' exposure at one pulse of `pulse` (pulse_dose(s), or a cache).
Exposed expose(const SessionState& s, const DoseRate& pulse, const Image& line_integral);

// Recursive temporal filtering (effects.temporal_filter, weight w), as a fluoroscope's image
// processor does it: frame n shows y_n = w y_{n-1} + (1 - w) x_n of the developed line
// integrals (the log domain, which the display windows). Noise that is independent from frame
// to frame falls to sqrt((1 - w) / (1 + w)) of its sigma (0.58 at w = 0.5), and a change (the
// C-arm moving, a bolus arriving) reaches 1 - w^k of its step after k frames: the lag is part
// of the look. Frames may come from several threads and out of order: each is filtered against
// the newest kept before it and kept only when newer. A frame of another size starts afresh.
// Its own mutex is a leaf lock.
class TemporalFilter {
 public:
  void apply(Image& img, double weight, std::uint64_t number);
  // The filter turned off: turned on again, it starts afresh rather than from a stale frame.
  void reset();

 private:
  std::mutex mutex_;
  Image last_;
  std::uint64_t number_ = 0;
};

struct Developed {
  Image image;                          // the line integrals after the detector chain
  double window_lo = 0, window_hi = 0;  // on image: the open field's (both 0: automatic)
};
// The detector chain at the exposure; frame `number`'s noise (seeded by effects.noise_seed
// when set); with effects.temporal_filter, filtered through `history` (null: the first frame
// of a run, which the filter shows as it is: a one-shot render).
Developed develop(Image line_integral, const SessionState& s, const Exposed& e,
                  std::uint64_t number, TemporalFilter* history = nullptr);

// A frame's mean primary transmission exp(-p) over the ABC's measuring area (the centre of the
// open field): what the ABC starts from, computed once a frame.
double central_transmission(const SessionState& s, const Image& line_integral);
// The scatter a frame gets (behind the grid when it is in): the state's fixed scatter_spr, or
// the scatter model's from the frame's line integrals (scatter.h, estimate_scatter: through
// the tube's spectrum, the patient's centre at the isocentre, the open field); none without
// scatter.
ScatterEstimate frame_scatter(const SessionState& s, const Image& line_integral);

// A frame of a simulation at rest from time 0 (no boluses; the breathing and the heartbeat at
// phase t_s / period; lumens filled to t_s): planned, rendered and exposed on the caller's
// thread, which must own r's GL context (the render thread's part of a session's frame); then
// develop() it, on any thread (an encoder's part).
struct Frame {
  FramePlan plan;
  RenderResult render;  // the renderer's line integrals, before the detector chain
  Exposed exposure;
  std::vector<protocol::TipPixel> tips;  // each device's tip, where the motion carries it
};
// adjust (when given) tunes the plan's settings before the render: the command line's step and
// reference attenuation models.
Frame render_frame(Renderer& r, int volume_id, const SessionState& s, glm::dvec3 box_centre,
                   const FrameTime& t, const std::function<void(RenderSettings&)>& adjust = {});
Developed develop(Frame&& f, const SessionState& s, std::uint64_t number,
                  TemporalFilter* history = nullptr);

}  // namespace fluoro::sim
