#include "session.h"

#include <cmath>

#include <boost/asio/post.hpp>

#include "../errors.h"
#include "../log.h"
#include "../metrics.h"
#include "../render_service.h"
#include "fluoro/protocol/json_text.h"
#include "fluoro/sim/frame.h"

namespace fluoro::server {
namespace asio = boost::asio;
using nlohmann::json;

namespace {

std::uint64_t micros(Session::Clock::time_point t) {
  return std::uint64_t(
      std::chrono::duration_cast<std::chrono::microseconds>(t.time_since_epoch()).count());
}
std::uint32_t micros(Session::Clock::duration d) {
  return std::uint32_t(std::chrono::duration_cast<std::chrono::microseconds>(d).count());
}
double seconds(Session::Clock::duration d) { return std::chrono::duration<double>(d).count(); }

}  // namespace

// One frame from its plan to its message. Made and filled on the render thread, then moved to
// an encoder thread, which alone touches it from then on.
struct Session::Frame {
  sim::SessionState s;  // the latest state when the render started
  Viewers::Wants wants;
  Clock::time_point t0, t1;  // render start and end
  Clock::duration busy{};    // the render thread's time on it (a banded frame's waits excluded)
  Projection projection;
  RenderSettings settings;
  bool full_quality = true;  // not one of AdaptiveQuality's cheaper levels (only those mask)
  FrameKey key;
  std::shared_ptr<const StillFrame> still;  // the C-arm has not moved: the last payloads
  RenderResult result;
  sim::Exposed exposure;  // the pulse, the scatter, the ABC's measure (sim/frame.h, expose)
  std::uint64_t number = 0;
  sim::ExposureMeter::Totals dose;  // the session's, after this frame's pulse (recorded runs)
  DoseRate pulse;
  sim::Physiology::Frame physiology;  // breathing and the heartbeat at t0 (their "motion" event)
  int bands = 0, band = 0;  // rendered in `bands` bands of rows (0: not decided), `band` next
};

Session::Session(std::string id, SessionDeps deps, std::shared_ptr<VolumeRegistry::Lease> volume,
                 sim::SessionState initial, std::string owner)
    : id_(std::move(id)),
      deps_(std::move(deps)),
      owner_(std::move(owner)),
      dims_(volume->entry().volume->grid.dims),
      volume_(std::move(volume)),
      volume_id_(volume_->entry().id),
      created_(Clock::now()),
      state_(std::move(initial)),
      clock_(deps_.ioc),
      viewers_(deps_.limits.max_connections),
      injections_(volume_id_, volume_->entry().labels, volume_->entry().label_names,
                  volume_->entry().vessels),
      recorder_(deps_.recording,
                sim::run_identity(volume_->entry().volume->patient, deps_.runs_patient_identity)
                    .value_or(dicom::Identity{})),
      quality_(deps_.quality_memory) {
  if (state_.pedalled()) pedal_since_ = created_;
  if (state_.recording()) state_.take = 1;
}

Session::~Session() = default;

double Session::seconds_since_start() const { return seconds(Clock::now() - created_); }

void Session::start() {
  clock_.start([self = shared_from_this()] { self->tick(); });
}

void Session::stop(const std::string& reason) {
  if (viewers_.close(reason)) clock_.stop(shared_from_this());
}

void Session::tick() {
  if (clock_.stopped()) return;
  sim::SessionState s;
  {
    std::lock_guard lock(mutex_);
    s = state_;
  }
  const auto skipped = clock_.advance(s.fps);
  if (skipped) {
    ticks_skipped_ += skipped;
    deps_.metrics.ticks_skipped += skipped;
  }
  if (viewers_.idle_s(Clock::now()) > deps_.idle_s) {
    FLUORO_LOG(info,
               "session " << id_ << ": no connection for " << deps_.idle_s << " s, ending it");
    deps_.on_idle(id_);
    return;
  }
  clock_.wait([self = shared_from_this()] { self->tick(); });
  if (!s.streaming() || viewers_.count() == 0) return;
  // The tube pulses on the clock: this tick and any the clock skipped, rendered or not.
  exposure_.pulse(s, 1 + skipped);
  if (!clock_.begin()) {  // the previous frame is still queued or rendering
    ++ticks_skipped_;
    deps_.metrics.ticks_skipped++;
    return;
  }
  submit();
}

void Session::submit() {
  deps_.render.submit_frame([self = shared_from_this()](Renderer& r) { self->render(r); });
}

void Session::render(Renderer& r) {
  if (!volume_) {  // stopped and released
    banded_.reset();
    deps_.demand->release_refine(this);
    return clock_.fail();
  }
  const auto start = Clock::now();
  Frame f;
  try {
    bool resumed = false;
    if (banded_) {
      f = std::move(*banded_);
      banded_.reset();
      // The latest pose wins: a C-arm moved since makes the frame stale, and the next plan a
      // cheaper moving one. Anything else (a pedal, an injection) lets the frame finish, so
      // that such controls faster than the bands cannot starve it.
      CArmPose pose;
      Detector detector;
      {
        std::lock_guard lock(mutex_);
        pose = state_.pose;
        detector = state_.detector;
      }
      resumed = Projection::from(pose, detector, volume_->entry().volume->grid.box_centre_lps()) ==
                f.projection;
    }
    if (!resumed) f = plan();
    // What this session asks of the thread: frames it renders, not still ones the encoders
    // repeat for free (a session at rest drops out of the demand after a second).
    if (!f.still) deps_.demand->renew(this, f.s.fps);
    const bool done = f.still || draw(r, f);
    f.busy += Clock::now() - start;
    if (!done) {
      banded_ = std::make_unique<Frame>(std::move(f));
      return submit();  // the next band, after the frames the others have queued
    }
  } catch (const std::exception& e) {
    banded_.reset();
    deps_.demand->release_refine(this);
    return render_failed(e);
  }
  deps_.demand->release_refine(this);  // a full frame finished, or none was in bands
  if (clock_.end()) submit();          // behind: straight to the back of the queue again
  account(f);
  encode(std::move(f));
}

Session::Frame Session::plan() {
  Frame f;
  {
    std::lock_guard lock(mutex_);  // the latest state wins: read when the render starts
    f.s = state_;
  }
  const sim::SessionState& s = f.s;
  f.wants = viewers_.wants();
  f.t0 = Clock::now();
  const VolumeEntry& e = volume_->entry();
  const double t_s = seconds(f.t0 - created_);
  sim::FramePlan plan = sim::plan_frame(s, e.volume->grid.box_centre_lps(), physiology_.at(s, t_s),
                                        frame_devices(s, t_s), boluses_.active(t_s), t_s);
  f.projection = plan.projection;
  f.physiology = std::move(plan.physiology);
  const RenderSettings& full = plan.settings;
  const bool boluses = !full.contrast.boluses.empty();
  const bool moving =
      motion_.moving(last_projection_ && !(*last_projection_ == f.projection), f.t0, s.fps);
  last_projection_ = f.projection;
  // A filling bolus or a breathing patient changes the image every frame as a moving C-arm
  // does, so it may use the cheaper levels too; not while subtracting, where only full-quality
  // frames match the mask.
  const bool changing =
      moving || ((boluses || full.motion.active()) && s.subtraction == protocol::Subtraction::off);
  if (!changing) ++frames_still_;  // at rest: full quality (the lock-in's measure, issue 14)
  f.settings = s.adaptive ? quality_.pick(e.id, s, full, changing, deps_.demand->fps()) : full;
  f.full_quality = f.settings == full;
  f.key = FrameKey{f.projection, f.settings, s.display, s.effects, f.wants.message, f.wants.jpeg};
  // The ABC measures every frame, so its frames are rendered (or reused by the renderer) too.
  const bool dynamic = s.effects.noise || boluses || s.subtraction != protocol::Subtraction::off ||
                       s.tube.abc || full.motion.active();
  // A recorded frame needs its pixels (the renderer may still reuse its image).
  const bool may_repeat = !dynamic && !s.recording();
  if (may_repeat) f.still = stills_.find(f.key);
  if (!f.still && f.full_quality && !changing && bands_for(f) > 1 &&
      !deps_.demand->claim_refine(this)) {
    // Another session's full frame is in bands: this one stays at the level it would move at,
    // its last frame repeated when that was it (its cheap frame at this pose, just rendered).
    f.settings = quality_.pick(e.id, s, full, true, deps_.demand->fps());
    f.full_quality = f.settings == full;
    f.key.settings = f.settings;
    if (may_repeat) f.still = stills_.find(f.key);
  }
  active_boluses_ = int(full.contrast.boluses.size());
  return f;
}

std::shared_ptr<const DeviceScene> Session::frame_devices(const sim::SessionState& s, double t_s) {
  if (s.lumens.empty() || !s.devices) return s.device_scene;
  std::vector<double> filled;
  for (const sim::LumenFill& l : s.lumens) {
    const protocol::Device& d = sim::find_device(s, l.id, "device");
    filled.push_back(std::min(polyline_length(sim::lps_points(d.points)), l.filled_mm(t_s)));
  }
  LumenScene& c = lumen_scene_;
  if (c.base != s.device_scene || c.filled_mm != filled) {
    c.scene = sim::device_scene(*s.devices, s.lumens, t_s);
    c.base = s.device_scene;
    c.filled_mm = std::move(filled);
  }
  return c.scene;
}

bool Session::draw(Renderer& r, Frame& f) {
  const int id = volume_->entry().gl_id;
  if (f.bands == 0) f.bands = bands_for(f);
  if (f.bands == 1) {
    f.result = r.render(id, f.projection, f.settings);
  } else {
    const int rows = f.projection.detector.rows, cols = f.projection.detector.cols;
    const int first = rows * f.band / f.bands, next = rows * (f.band + 1) / f.bands;
    RenderResult part = r.render(id, f.projection, f.settings, RowBand{first, next - first});
    if (f.band == 0 || part.reused) {  // a reused frame is whole already
      if (part.reused) f.band = f.bands - 1;
      f.result = std::move(part);
    } else {
      const auto at = std::ptrdiff_t(first) * cols;
      std::copy_n(part.line_integral.px.begin() + at, std::size_t(next - first) * cols,
                  f.result.line_integral.px.begin() + at);
      f.result.render_ms += part.render_ms;
      f.result.readback_ms += part.readback_ms;
    }
    if (++f.band < f.bands) return false;
    if (!f.result.reused) deps_.metrics.frames_banded++;
  }
  if (f.s.adaptive && !f.result.reused) quality_.report(f.result.render_ms + f.result.readback_ms);
  return true;
}

// A full-quality frame costs 5-10x a moving one (0.2-0.4 s at 512^2 on llvmpipe). In one job it
// would hold every other session's next frame that long, so while others share the thread it
// goes in bands of about one frame's share each, never under kMinBandMs (each band pays the
// pass's set-up and a read-back) nor under 8 rows.
int Session::bands_for(const Frame& f) const {
  constexpr double kMinBandMs = 8;
  if (!f.s.adaptive || !f.full_quality || !renders_in_bands(f.settings)) return 1;
  const double demand = deps_.demand->fps();
  const double full_ms = quality_.full_ms();        // unknown before this scene's first full frame
  if (demand <= f.s.fps || full_ms <= 0) return 1;  // alone, one job is quickest
  const double band_ms = std::max(kMinBandMs, quality_.budget_ms());
  const int most = std::max(1, f.projection.detector.rows / 8);
  return std::clamp(int(std::ceil(full_ms / band_ms)), 1, most);
}

void Session::render_failed(const std::exception& e) {
  clock_.fail();
  deps_.metrics.render_errors++;
  FLUORO_EVENT(warn, "render_failed", session_fields(id_), "render failed: " << e.what());
  {
    std::lock_guard lock(mutex_);
    last_error_ = e.what();
  }
  viewers_.tell(error_event(ApiError(ErrorCode::internal, "render", e.what())));
}

void Session::account(Frame& f) {
  f.t1 = Clock::now();
  const DoseRate dose = exposure_.rate(f.s);
  f.exposure.pulse = dose;
  if (f.s.recording()) {
    f.dose = exposure_.totals();
    f.pulse = dose;
  }
  if (!f.still) {
    f.exposure = sim::expose(f.s, dose, f.result.line_integral);
    const ScatterEstimate& scatter = f.exposure.scatter;
    exposure_.scattered(f.s.effects.scatter ? scatter : ScatterEstimate{});
    if (const auto next = exposure_.brightness(f.s, f.exposure.transmission, dose, scatter.spr)) {
      std::lock_guard lock(mutex_);
      if (state_.tube.abc) {  // unless a control turned it off meanwhile
        state_.tube.kvp = next->kvp;
        state_.tube.ma = next->ma;
        state_.tube.pulse_ms = next->pulse_ms;
        state_.tube.cu_mm = next->cu_mm;
      }
    }
  }
  f.number = ++frames_rendered_;
  deps_.metrics.frames_rendered++;
  if (f.still || f.result.reused) deps_.metrics.frames_reused++;
  if (!f.still && !f.full_quality) deps_.metrics.frames_reduced++;
  deps_.metrics.render_seconds.observe(seconds(f.busy));
}

void Session::encode(Frame f) {
  asio::post(deps_.encoders,
             [self = shared_from_this(), f = std::move(f)]() mutable { self->finish(f); });
}

void Session::finish(Frame& f) {
  const auto t = Clock::now();
  const sim::SessionState& s = f.s;
  auto out = std::make_shared<EncodedFrame>();
  out->number = f.number;
  protocol::FrameHeader h;
  try {
    if (!f.still) {
      sim::Developed d = sim::develop(std::move(f.result.line_integral), s, f.exposure, f.number);
      EncodeOptions o{s.display.jpeg_quality, s.display.radiograph, d.window_lo, d.window_hi};
      Image img = std::move(d.image);
      // The roadmap gathers contrast only: never where a device is now (with the PSF's reach).
      std::vector<std::uint8_t> cover;
      if (s.subtraction == protocol::Subtraction::roadmap && f.settings.devices.scene) {
        const DeviceScene& here = *f.settings.devices.scene;
        cover =
            sim::device_cover(f.settings.motion.active() ? moved_by(here, f.settings.motion) : here,
                              f.projection, 1.5 + 3 * s.effects.blur_px);
      }
      // A recorded run keeps the unsubtracted frame: a copy only where subtraction changes it.
      std::optional<Image> native;
      const double window_lo = o.window_lo, window_hi = o.window_hi;
      if (s.recording() && s.subtraction != protocol::Subtraction::off) native = img;
      bool mask = false;
      img = subtractor_.apply(std::move(img), s.subtraction, f.projection, f.full_quality,
                              s.effects.noise, f.exposure.pulse.photons_per_pixel, o,
                              s.effects.collimation, cover, &mask, s.take, s.applied);
      if (s.recording()) record(f, native ? *native : img, window_lo, window_hi, mask);
      auto next = std::make_shared<StillFrame>();
      next->key = f.key;
      if (f.wants.message) next->payload = encode_payload(img, s.display.format, o);
      if (f.wants.jpeg)
        next->jpeg = f.wants.message && s.display.format == protocol::PixelFormat::jpeg
                         ? next->payload
                         : encode_payload(img, protocol::PixelFormat::jpeg, o);
      stills_.keep(next);
      f.still = std::move(next);
    }
    out->jpeg = f.still->jpeg;
    if (s.moving_patient()) out->events.push_back(motion_event(f));
    if (s.devices)
      out->events.push_back(protocol::tips_event(
          f.number, s.last_seq, sim::tip_pixels(*s.devices, f.projection, f.settings.motion)));
    h.format = s.display.format;
    h.frame = f.number;
    h.capture_us = micros(f.t1);
    h.last_seq = s.last_seq;
    h.render_us = micros(f.busy);
    h.width = std::uint32_t(s.detector.cols);
    h.height = std::uint32_t(s.detector.rows);
    h.projection = f.projection.matrix();
    const auto t2 = Clock::now();
    h.encode_us = micros(t2 - t);
    h.payload_bytes = std::uint32_t(f.still->payload.size());
    out->message = protocol::encode(h);
    out->message.insert(out->message.end(), f.still->payload.begin(), f.still->payload.end());
    deps_.metrics.encode_seconds.observe(seconds(t2 - t));
  } catch (const std::exception& e) {
    FLUORO_EVENT(warn, "encode_failed", session_fields(id_), "encode failed: " << e.what());
    return;
  }
  if (viewers_.deliver(out)) ++frames_delivered_;
}

std::string Session::motion_event(const Frame& f) const {
  const sim::Physiology::Frame& ph = f.physiology;
  protocol::MotionSignals m;
  auto at = [&](double t_s) {
    return micros(created_ +
                  std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(t_s)));
  };
  m.t_us = micros(f.t0);
  m.breathing_phase = ph.breathing_phase;
  m.breathing_signal = ph.breathing_signal;
  m.hold = f.s.breathing.on && f.s.breathing.hold;
  m.cardiac_phase = ph.cardiac_phase;
  m.cardiac_signal = ph.cardiac_signal;
  for (double t : ph.r_waves_s) m.r_waves_us.push_back(at(t));
  return protocol::motion_event(f.number, f.s.last_seq, m);
}

void Session::record(const Frame& f, const Image& native, double window_lo, double window_hi,
                     bool mask) {
  Recorder::FrameIn in;
  in.number = f.number;
  // The capture time on the wall clock: DICOM's acquisition times.
  in.captured =
      std::chrono::system_clock::now() -
      std::chrono::duration_cast<std::chrono::system_clock::duration>(Clock::now() - f.t1);
  in.s = &f.s;
  in.projection = &f.projection;
  in.native = &native;
  in.window_lo = window_lo;
  in.window_hi = window_hi;
  in.mask = mask;
  in.contrast = !f.settings.contrast.boluses.empty();
  in.air_kerma_mgy = f.dose.air_kerma_ugy / 1000;
  in.dap_gy_cm2 = f.dose.dap_ugy_cm2 / 1e6;
  in.pulse_kerma_mgy = f.pulse.kerma_irp_ugy / 1000;
  in.pulse_dap_gy_cm2 = f.pulse.dap_ugy_cm2 / 1e6;
  try {  // a run that cannot keep a frame costs the stream nothing
    recorder_.add(in);
  } catch (const std::exception& e) {
    FLUORO_EVENT(warn, "record_failed", session_fields(id_), "frame not recorded: " << e.what());
  }
}

bool Session::recording_into(const Recorder::Summary& r) const {
  std::lock_guard lock(mutex_);
  return state_.recording() && state_.take == r.take;
}

std::string Session::apply(const protocol::Control& c) {
  sim::Applied a;
  std::optional<Injections::Accepted> accepted;
  bool dsa_run = false;
  std::uint64_t take = 0, applied = 0;
  {
    std::lock_guard lock(mutex_);
    a = sim::apply(state_, c, dims_, deps_.limits);
    if (a.injection)
      accepted = a.injection->device
                     ? inject_through(a.state, c, *a.injection, seconds_since_start())
                     : injections_.accept(c, *a.injection, seconds_since_start());
    dsa_run = set_state(a.state);
    take = state_.take;
    applied = state_.applied;
  }
  deps_.metrics.controls++;
  if (a.retime) clock_.retime(shared_from_this());
  if (a.mask || dsa_run) subtractor_.request_mask(dsa_run ? take : 0, applied);
  if (accepted) {
    viewers_.tell(accepted->echo);
    prepare(std::move(*accepted));
  }
  return protocol::ack_event(c.seq, protocol::type_name(c.body));
}

void Session::update(const protocol::SessionSpec& spec) {
  if (spec.volume && *spec.volume != volume_id())
    throw ApiError(ErrorCode::bad_request, "volume",
                   "a session's volume is fixed; create a new session for another");
  bool retime, dsa_run;
  std::uint64_t take;
  {
    std::lock_guard lock(mutex_);
    const sim::SessionState s = sim::merged(state_, spec);
    sim::check_cost(s, dims_, deps_.limits);
    retime = s.fps != state_.fps;
    dsa_run = set_state(s);
    take = state_.take;
  }
  if (retime) clock_.retime(shared_from_this());
  if (dsa_run) subtractor_.request_mask(take);
}

Injections::Accepted Session::inject_through(sim::SessionState& s, const protocol::Control& c,
                                             const protocol::Injection& in, double t_s) {
  const protocol::Device& cath = sim::find_device(s, *in.device, "device");
  if (cath.kind != protocol::DeviceKind::catheter)
    throw ApiError(ErrorCode::bad_request, "device",
                   "'" + cath.id + "' is a " + protocol::to_string(cath.kind) +
                       ": contrast goes through a catheter's lumen");
  const double length = polyline_length(sim::lps_points(cath.points));
  double filled = 0;  // an earlier injection's contrast stays in the lumen
  for (const sim::LumenFill& l : s.lumens)
    if (l.id == cath.id) filled = std::min(length, l.filled_mm(t_s));
  // rate_ml_s * 1000 mm^3/ml over the lumen's cross-section: the contrast front's speed.
  const double mm_per_s = in.rate_ml_s * 1000 / sim::lumen_area_mm2(cath);
  protocol::Injection at_tip = in;
  at_tip.tip_mm = cath.points.back();
  Injections::Accepted a;
  try {
    a = injections_.accept(c, at_tip, t_s, (length - filled) / mm_per_s);
  } catch (const ApiError& e) {
    if (e.field() != "tip_mm") throw;
    throw ApiError(e.code(), "device", "the tip of '" + cath.id + "' at " + e.what());
  }
  std::erase_if(s.lumens, [&](const sim::LumenFill& l) { return l.id == cath.id; });
  s.lumens.push_back({cath.id, t_s, filled, mm_per_s, in.concentration_mg_ml});
  return a;
}

void Session::prepare(Injections::Accepted a) {
  // The distance field on an encoder thread (a Dijkstra over the vessel voxels), then the GPU.
  asio::post(deps_.encoders, [self = shared_from_this(), a = std::move(a)]() mutable {
    std::shared_ptr<const Bolus> b;
    try {
      b = std::make_shared<Bolus>(*self->injections_.vessels(), a.injection, a.model);
    } catch (const std::exception& e) {
      self->injections_.prepared();
      self->viewers_.tell(error_event(ApiError(ErrorCode::bad_request, "inject", e.what())));
      return;
    }
    self->deps_.render.submit_frame([self, b, echo = std::move(a.echo)](Renderer& r) {
      self->injections_.prepared();
      if (!self->volume_) return;  // the session ended meanwhile
      try {
        self->boluses_.add(r, self->volume_->entry().gl_id, *self->injections_.vessels(), *b);
      } catch (const std::exception& e) {
        FLUORO_LOG(warn, "session " << self->id_ << ": injection not rendered: " << e.what());
        self->viewers_.tell(error_event(
            ApiError(ErrorCode::bad_request, "inject", std::string(e.what()) + " (" + echo + ")")));
      }
    });
  });
}

bool Session::set_state(const sim::SessionState& next) {
  sim::SessionState s = next;
  const sim::SessionState& before = state_;
  // A run is one kind of image throughout: a new one when recording starts, or when the
  // subtraction, the matrix or the display look changes while it records.
  const bool new_run =
      s.recording() &&
      (!before.recording() || s.subtraction != before.subtraction ||
       s.detector.cols != before.detector.cols || s.detector.rows != before.detector.rows ||
       s.display.radiograph != before.display.radiograph);
  s.take = before.take + (new_run ? 1 : 0);
  const bool was = state_.pedalled(), is = s.pedalled();
  const auto now = Clock::now();
  if (was && !is && pedal_since_) {
    pedal_s_ += seconds(now - *pedal_since_);
    pedal_since_.reset();
  } else if (!was && is) {
    pedal_since_ = now;
  }
  state_ = s;
  return new_run && s.subtraction == protocol::Subtraction::dsa;
}

void Session::release_volume(Renderer& r) {
  if (volume_) boluses_.release(r, volume_->entry().gl_id);
  volume_.reset();
  banded_.reset();
  deps_.demand->release_refine(this);
}

void Session::count_dropped() {
  ++frames_dropped_;
  deps_.metrics.frames_dropped++;
}

std::string Session::describe() const {
  json inj = json::array();
  for (const auto& i : injections_.echoes()) inj.push_back(json::parse(i));
  const int subs = viewers_.count();
  const sim::ExposureMeter::Totals dose = exposure_.totals();
  std::lock_guard lock(mutex_);
  const sim::SessionState& s = state_;
  double fluoro_s = pedal_s_;
  if (pedal_since_) fluoro_s += seconds(Clock::now() - *pedal_since_);
  // The settings as the protocol writes a spec (unknown anatomy and no seed as null), then what
  // the session has counted and measured.
  protocol::SessionSpec spec = sim::spec_of(s);
  spec.volume = volume_id_;
  json j = json::parse(protocol::to_json(spec, protocol::Unset::null));
  for (const sim::LumenFill& l : s.lumens)
    for (json& d : j["devices"])
      if (d["id"] == l.id) d["lumen_contrast_mg_ml"] = l.mg_ml;
  j.update(json{
      {"id", id_},
      {"last_seq", s.last_seq},
      {"connections", subs},
      {"frames_rendered", frames_rendered_.load()},
      {"frames_still", frames_still_.load()},
      {"frames_delivered", frames_delivered_.load()},
      {"frames_dropped", frames_dropped_.load()},
      {"ticks_skipped", ticks_skipped_.load()},
      {"fluoro_time_s", fluoro_s},
      // Cumulative, as a C-arm console shows them; approximate (docs/PHYSICS.md, "Detector and
      // dose").
      {"air_kerma_mgy", dose.air_kerma_ugy / 1000.0},
      {"dap_gy_cm2", dose.dap_ugy_cm2 / 1e6},
      {"pulses", dose.pulses},
      {"dose_model",
       "one pulse per tick while frames are due (rendered or not) at the tube's kVp, mA, pulse "
       "width and filtration; reference air kerma at the IRP"},
      {"active_boluses", active_boluses_.load()},
      {"injections", inj},
      {"last_error", last_error_},
      {"ws", "/v1/sessions/" + id_ + "/ws"},
      {"mjpeg", "/v1/sessions/" + id_ + "/mjpeg"},
      {"runs", "/v1/sessions/" + id_ + "/runs"},
  });
  j["beam"].update(json{{"abc_signal_ratio", dose.abc_ratio},
                        {"abc_dose_capped", dose.abc_dose_capped},
                        {"dose_rate_mgy_min", sim::dose_rate_mgy_min(s, exposure_.rate(s))},
                        {"dose_rate_cap_mgy_min", sim::dose_rate_cap_mgy_min()}});
  j["effects"]["scatter_model"] = {{"water_equivalent_mm", dose.scatter.water_mm},
                                   {"spr_no_grid", dose.scatter.spr_no_grid},
                                   {"spr", dose.scatter.spr}};
  return protocol::dump(j);
}

}  // namespace fluoro::server
