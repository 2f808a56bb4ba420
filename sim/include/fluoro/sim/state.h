// A simulation's settings and the pure rules that change them: a spec merged on top (a session's
// POST and PATCH, a one-shot render's body, `fluoro render --spec`), a control message applied,
// the cost check. No locks, no threads: the server's session holds the state under its mutex
// and calls these.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <vector>

#include "fluoro/protocol/messages.h"
#include "fluoro/renderer/detector.h"
#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/renderer.h"
#include "fluoro/sim/devices.h"

namespace fluoro::sim {

// Each group of settings has the members its list in protocol/settings.h names, by the same
// names: the lists make the merge (merged) and the way back (spec_of) from them.

// The X-ray tube (docs/PHYSICS.md): its settings, the beam model and the brightness control.
// The spec's "beam".
struct TubeState {
  double kvp = 80, ma = 10, pulse_ms = 8, al_mm = 2.5, cu_mm = 0.1;
  bool polychromatic = false;  // the spectral render; off: one effective energy (the mean)
  bool abc = false;            // automatic brightness control (drives kvp, ma, pulse_ms and cu_mm)
  bool operator==(const TubeState&) const = default;
};

// Detector-side effects (detector.h, Acquisition), each off by default. The spec's "effects".
struct EffectsState {
  bool noise = false;
  double blur_px = 0, scatter_spr = 0;  // scatter_spr > 0: a fixed ratio, not the model's
  bool scatter = false;                 // the scatter model (scatter.h, estimate_scatter)
  bool grid = true;                     // the anti-scatter grid
  Collimation collimation;
  double temporal_filter = 0;  // recursive filtering's weight w (frame.h, TemporalFilter); 0: off
  // Set: the noise of frame n is drawn from (noise_seed, n), the same in a session, a one-shot
  // render and the CLI; unset: from n alone.
  std::optional<std::uint64_t> noise_seed;
  bool operator==(const EffectsState&) const = default;
};

// How a frame is encoded and shown (top-level in a spec).
struct DisplayState {
  protocol::PixelFormat format = protocol::PixelFormat::jpeg;
  int jpeg_quality = 85;
  int video_kbps = 0;       // h264's ceiling (sim/video.h); 0: by the frame's area
  bool radiograph = false;  // dense is white; off: fluoroscopy (dense is dark)
  bool operator==(const DisplayState&) const = default;
};

// Patient motion (motion.h, docs/PHYSICS.md), each off by default. The anatomy comes from the
// volume where it knows it (the phantom) and may be given for any other. The spec's
// "motion.respiration" and "motion.cardiac".
struct BreathingState {
  bool on = false, hold = false;
  double period_s = 4, amplitude_mm = 12;  // a resting adult: 15 breaths a minute
  int shape = 2;                           // n of the sin^2n trace
  std::optional<double> dome_mm, spine_mm;
  std::optional<double> midline_mm;  // unset: 0, the isocentre a centred patient's spine is on
  bool operator==(const BreathingState&) const = default;
};
struct HeartState {
  bool on = false;
  double rate_bpm = 70, amplitude_mm = 8;
  std::optional<glm::dvec3> centre_mm;
  std::optional<double> radius_mm;
  bool operator==(const HeartState&) const = default;
};

struct SessionState {
  CArmPose pose;
  Detector detector{300.0, 300.0, 512, 512};
  Method method = Method::raymarch;
  double fps = 30;
  protocol::StreamMode stream = protocol::StreamMode::continuous;
  bool pedal = false;
  bool record = false;     // keep runs (recorder.h)
  std::uint64_t take = 0;  // the run a recorded frame belongs to (Session::set_state counts)
  bool adaptive = true;    // AdaptiveQuality while the C-arm moves
  DisplayState display;
  TubeState tube;
  EffectsState effects;
  protocol::Subtraction subtraction = protocol::Subtraction::off;
  // The devices as the client sent them and the tubes made from them (devices.h). Shared and
  // immutable: a state copy costs two pointers, and a new scene object is made exactly when the
  // devices change (the renderer compares it by pointer). Null: no devices, no device code.
  std::shared_ptr<const std::vector<protocol::Device>> devices;
  std::shared_ptr<const DeviceScene> device_scene;
  std::vector<LumenFill> lumens;  // catheters an injection went through (the plan adds them)
  std::uint64_t last_seq = 0;     // the last control message applied
  std::uint64_t applied = 0;      // controls applied in all: the server's count (client seqs
                                  // need not increase)
  BreathingState breathing;
  HeartState heart;

  // Frames go out, and the beam is on (the dose and the fluoroscopy time run): always, or while
  // the pedal is down.
  bool streaming() const { return stream == protocol::StreamMode::continuous || pedal; }
  // Frames go into a run.
  bool recording() const { return record && streaming(); }
  bool moving_patient() const { return breathing.on || heart.on; }
  // The renderer's field at these signals (breathing [0, 1], heartbeat [0, 1]).
  Motion motion(double inhale, double contraction) const;
};

// The per-session limits (fluorod's flags; docs/SECURITY.md).
struct SessionLimits {
  double max_samples = 4.3e9;    // rays x samples per GPU frame
  double max_cpu_samples = 3e8;  // rays x voxel crossings per CPU frame
  int max_connections = 8;       // WebSocket + MJPEG subscribers
};

// The settings a spec gives on top of `base` (POST /v1/sessions, PATCH, and the settings
// controls). Throws InvalidSetting (naming the field; a bad_request on the wire) when the result is
// invalid: SOD no longer below a new SID, an unknown method, an empty spectrum, a polychromatic
// beam off raymarch, devices the renderer refuses (too many segments or materials in all), motion
// without its anatomy (a CT that does not come with it), with siddon, or too large a beat for
// the heart.
SessionState merged(SessionState base, const protocol::SessionSpec& spec);

// The state's settings as a spec with every field set (the anatomy and the noise seed only where
// known): merged(SessionState{}, spec_of(s)) gives s's settings back. A session's description
// is this spec on the wire plus its counters.
protocol::SessionSpec spec_of(const SessionState& s);

// The volume's own motion anatomy (VolumeEntry) as the state's defaults, before a spec.
template <class Entry>
void with_anatomy(SessionState& s, const Entry& e) {
  if (e.lungs) {
    s.breathing.dome_mm = e.lungs->dome_mm;
    s.breathing.spine_mm = e.lungs->spine_mm;
    s.breathing.midline_mm = e.lungs->midline_mm;
  }
  if (e.heart) {
    s.heart.centre_mm = e.heart->centre_mm;
    s.heart.radius_mm = e.heart->radius_mm;
  }
}

// The session's device named `id`, or InvalidSetting(field) listing the ones it has.
const protocol::Device& find_device(const SessionState& s, const std::string& id,
                                    const char* field);

// What a control message does: the new state (last_seq set), and the actions it asks for,
// which the conductor carries out (the state holds none of them).
struct Applied {
  SessionState state;
  bool retime = false;                           // the frame rate changed
  bool mask = false;                             // capture a new subtraction mask
  std::optional<protocol::Injection> injection;  // start a bolus (contrast.h checks it)
};
// device_points replaces one device's points (checked against its bend radius; an unknown id
// is refused, field "id"). Throws InvalidSetting as merged() does, and when the new state costs
// more than the limits.
Applied apply(const SessionState& s, const protocol::Control& c, glm::ivec3 dims,
              const SessionLimits& limits);

// Refuses (InvalidSetting, field "detector") a state whose frames cost more than the
// limits on a volume of these dimensions: rays x samples, the samples a ray takes through the
// volume's diagonal at the method's default step (siddon: its voxel crossings).
void check_cost(const SessionState& s, glm::ivec3 dims, const SessionLimits& limits);

}  // namespace fluoro::sim
