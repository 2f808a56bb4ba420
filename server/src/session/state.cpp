#include "state.h"

#include <algorithm>
#include <cstdio>
#include <stdexcept>

#include "../errors.h"
#include "beams.h"

namespace fluoro::server {
namespace {

// A renderer or physics refusal as an ApiError naming the setting.
template <class F>
void checked(const char* field, F&& f) {
  try {
    f();
  } catch (const std::invalid_argument& e) {
    throw ApiError(ErrorCode::bad_request, field, e.what());
  }
}

template <class T>
void take(T& into, const std::optional<T>& from) {
  if (from) into = *from;
}

void merge_motion(SessionState& s, const protocol::MotionSetting& m) {
  const auto& r = m.respiration;
  BreathingState& b = s.breathing;
  take(b.on, r.on);
  take(b.hold, r.hold);
  take(b.period_s, r.period_s);
  take(b.amplitude_mm, r.amplitude_mm);
  take(b.shape, r.shape);
  if (r.dome_mm) b.dome_mm = r.dome_mm;
  if (r.spine_mm) b.spine_mm = r.spine_mm;
  const auto& c = m.cardiac;
  HeartState& h = s.heart;
  take(h.on, c.on);
  take(h.rate_bpm, c.rate_bpm);
  take(h.amplitude_mm, c.amplitude_mm);
  if (c.centre_mm)
    h.centre_mm = glm::dvec3((*c.centre_mm)[0], (*c.centre_mm)[1], (*c.centre_mm)[2]);
  if (c.radius_mm) h.radius_mm = c.radius_mm;
  if (b.on && !(b.dome_mm && b.spine_mm))
    throw ApiError(ErrorCode::bad_request, "motion.respiration.dome_mm",
                   "this volume does not say where its diaphragm and spine are: give "
                   "motion.respiration.dome_mm and spine_mm (LPS mm)");
  if (h.on && !(h.centre_mm && h.radius_mm))
    throw ApiError(ErrorCode::bad_request, "motion.cardiac.centre_mm",
                   "this volume does not say where its heart is: give motion.cardiac.centre_mm "
                   "and radius_mm (LPS mm)");
  if (s.moving_patient() && s.method == Method::siddon)
    throw ApiError(ErrorCode::bad_request, "method",
                   "siddon integrates the voxels as they lie and cannot follow patient motion: "
                   "use raymarch, slices or slices-cpu, or turn the motion off");
  // The field at its largest (full inspiration, end-systole) must be one the renderer takes.
  checked("motion", [&] { validate(s.motion(1.0, 1.0)); });
}

}  // namespace

Motion SessionState::motion(double inhale, double contraction) const {
  Motion m;
  if (breathing.on) {
    m.lungs = RespiratoryAnatomy{*breathing.dome_mm, *breathing.spine_mm};
    m.breath_mm = breathing.amplitude_mm;
    m.inhale = inhale;
  }
  if (heart.on) {
    m.heart = CardiacAnatomy{*heart.centre_mm, *heart.radius_mm};
    m.beat_mm = heart.amplitude_mm;
    m.contraction = contraction;
  }
  return m;
}

SessionState merged(SessionState s, const protocol::SessionSpec& spec) {
  const auto& p = spec.pose;
  take(s.pose.primary_deg, p.primary_deg);
  take(s.pose.secondary_deg, p.secondary_deg);
  take(s.pose.sid_mm, p.sid_mm);
  take(s.pose.sod_mm, p.sod_mm);
  if (p.table_mm) s.pose.table_mm = {(*p.table_mm)[0], (*p.table_mm)[1], (*p.table_mm)[2]};
  const auto& d = spec.detector;
  take(s.detector.width_mm, d.width_mm);
  take(s.detector.height_mm, d.height_mm);
  take(s.detector.cols, d.cols);
  take(s.detector.rows, d.rows);
  checked("pose", [&] { validate(s.pose); });  // e.g. SOD no longer below a new SID
  checked("detector", [&] { validate(s.detector); });
  if (std::size_t(s.detector.cols) * std::size_t(s.detector.rows) > std::size_t(4096) * 4096)
    throw ApiError(ErrorCode::bad_request, "detector", "at most 4096 x 4096 pixels per frame");
  if (spec.method) checked("method", [&] { s.method = method_from_string(*spec.method); });
  take(s.fps, spec.fps);
  take(s.format, spec.format);
  take(s.stream, spec.stream);
  take(s.pedal, spec.pedal);
  take(s.record, spec.record);
  take(s.jpeg_quality, spec.jpeg_quality);
  take(s.radiograph, spec.radiograph);
  take(s.adaptive, spec.adaptive);
  const auto& b = spec.beam;
  take(s.tube.kvp, b.kvp);
  take(s.tube.ma, b.ma);
  take(s.tube.pulse_ms, b.pulse_ms);
  take(s.tube.al_mm, b.al_mm);
  take(s.tube.cu_mm, b.cu_mm);
  take(s.tube.polychromatic, b.polychromatic);
  take(s.tube.abc, b.abc);
  // An empty spectrum (too much filtration) is refused here, not at the first frame.
  if (b.kvp || b.al_mm || b.cu_mm) checked("beam", [&] { spectrum(s.tube); });
  if (s.tube.polychromatic && s.method != Method::raymarch)
    throw ApiError(
        ErrorCode::bad_request, "beam.polychromatic",
        std::string("the polychromatic beam renders with method raymarch (this session uses ") +
            to_string(s.method) + ")");
  const auto& fx = spec.effects;
  take(s.noise, fx.noise);
  take(s.blur_px, fx.blur_px);
  take(s.scatter_spr, fx.scatter_spr);
  take(s.scatter, fx.scatter);
  take(s.grid, fx.grid);
  if (fx.collimation) {
    const auto& c = *fx.collimation;
    s.collimation = Collimation{c[0], c[1], c[2], c[3]};
  }
  take(s.subtraction, spec.subtraction);
  merge_motion(s, spec.motion);
  if (spec.devices) {
    s.device_scene = device_scene(*spec.devices);
    s.devices = spec.devices->empty()
                    ? nullptr
                    : std::make_shared<const std::vector<protocol::Device>>(*spec.devices);
    // A lumen keeps its contrast while its catheter is still in the set.
    std::erase_if(s.lumens, [&](const LumenFill& f) {
      return std::none_of(spec.devices->begin(), spec.devices->end(), [&](const auto& d) {
        return d.id == f.id && d.kind == protocol::DeviceKind::catheter;
      });
    });
  }
  return s;
}

const protocol::Device& find_device(const SessionState& s, const std::string& id,
                                    const char* field) {
  std::string known;
  if (s.devices)
    for (const protocol::Device& d : *s.devices) {
      if (d.id == id) return d;
      known += (known.empty() ? "" : ", ") + d.id;
    }
  throw ApiError(ErrorCode::bad_request, field,
                 "this session has no device '" + id +
                     "' (devices: " + (known.empty() ? "none" : known) + ")");
}

Applied apply(const SessionState& s, const protocol::Control& c, glm::ivec3 dims,
              const SessionLimits& limits) {
  Applied a;
  a.state = s;
  if (const auto spec = protocol::as_spec(c.body)) {
    a.state = merged(s, *spec);
    a.retime = a.state.fps != s.fps;
  } else if (const auto* in = std::get_if<protocol::Injection>(&c.body)) {
    if (s.method != Method::raymarch)
      throw ApiError(ErrorCode::bad_request, "method",
                     std::string("contrast renders with method raymarch (this session uses ") +
                         to_string(s.method) + ")");
    a.injection = *in;
  } else if (std::holds_alternative<protocol::Mask>(c.body)) {
    a.mask = true;
  } else if (const auto* dp = std::get_if<protocol::DevicePoints>(&c.body)) {
    const protocol::Device& old = find_device(s, dp->id, "id");
    protocol::check_device_points(dp->points, old.bend_radius_mm(), "points");
    auto next = std::make_shared<std::vector<protocol::Device>>(*s.devices);
    for (protocol::Device& d : *next)
      if (d.id == dp->id) d.points = dp->points;
    try {
      a.state.device_scene = device_scene(*next);
    } catch (const ApiError& e) {  // a coil too long for its helix, say: the points did it
      throw ApiError(e.code(), "points", e.what());
    }
    a.state.devices = std::move(next);
  }
  a.state.last_seq = c.seq;
  ++a.state.applied;
  check_cost(a.state, dims, limits);
  return a;
}

void check_cost(const SessionState& s, glm::ivec3 dims, const SessionLimits& limits) {
  const double rays = double(s.detector.cols) * double(s.detector.rows);
  const bool cpu = s.method == Method::siddon || s.method == Method::cpu_slices;
  // The seed has no step (its slices are the voxels', one a voxel along the main axis): about
  // one sample a voxel, as the slices' default. Its default_step of 0 made every seed session
  // cost infinity, refused at any size.
  const double step = s.method == Method::seed ? 1.0 : default_step(s.method);
  const double samples = s.method == Method::siddon ? double(dims.x) + dims.y + dims.z
                                                    : glm::length(glm::dvec3(dims)) / step;
  const double cost = rays * samples, limit = cpu ? limits.max_cpu_samples : limits.max_samples;
  if (cost > limit) {
    char m[240];
    std::snprintf(m, sizeof m,
                  "%d x %d rays with %s cost %.3g samples per frame on this %dx%dx%d volume, over "
                  "the %.3g limit (--max-%sjob-samples): fewer pixels or another method",
                  s.detector.cols, s.detector.rows, to_string(s.method), cost, dims.x, dims.y,
                  dims.z, limit, cpu ? "cpu-" : "");
    throw ApiError(ErrorCode::bad_request, "detector", m);
  }
}

}  // namespace fluoro::server
