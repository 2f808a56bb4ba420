// The session as a conductor (session.h): its clock's ticks, the render thread's job (plan, draw
// perhaps in bands, account, encode: the steps are in frames.cpp), the controls and patches, the
// description. What a frame is made of is the simulation's (sim/frame.h).
#include "session.h"

#include <cmath>

#include <boost/asio/post.hpp>

#include "../errors.h"
#include "../log.h"
#include "../metrics.h"
#include "../render_service.h"
#include "fluoro/protocol/json_text.h"
#include "fluoro/sim/frame.h"
#include "session_frame.h"

namespace fluoro::server {
namespace asio = boost::asio;
using nlohmann::json;

namespace {

double seconds(Session::Clock::duration d) { return std::chrono::duration<double>(d).count(); }

}  // namespace

Session::Session(std::string id, SessionDeps deps, std::shared_ptr<VolumeRegistry::Lease> volume,
                 sim::SessionState initial, std::string owner,
                 const std::shared_ptr<const Continued>& before)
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
      recorder_(
          deps_.recording,
          before ? before->identity
                 : sim::run_identity(volume_->entry().volume->patient, deps_.runs_patient_identity)
                       .value_or(dicom::Identity{}),
          deps_.runs, before ? before->id : id_, before ? before->runs : 0),
      record_(id_, owner_, volume_id_, recorder_.identity(), before),
      scheduler_(deps_.demand, deps_.quality_memory, this) {
  if (state_.recording()) state_.take = 1;
  if (before) exposure_.carry(before->fluoroscopy, before->acquisition);
  record_.devices(state_);
}

Session::~Session() = default;

double Session::seconds_since_start() const { return seconds(Clock::now() - created_); }

void Session::start() {
  clock_.start([self = shared_from_this()] { self->tick(); });
}

void Session::stop(const std::string& reason) {
  record_.ended(reason);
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
  record_.pulsed(s, exposure_.pulse(s, 1 + skipped));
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
    return clock_.fail();
  }
  const auto start = Clock::now();
  Frame f;
  try {
    bool resumed = false;
    if (banded_) {
      f = std::move(*banded_);
      banded_.reset();
      // The latest pose wins: a C-arm moved since makes the frame stale (its refine claim goes
      // with it), and the next plan a cheaper moving one. Anything else (a pedal, an injection)
      // lets the frame finish, so that such controls faster than the bands cannot starve it.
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
    if (!resumed) {
      f.refine.release();  // a stale frame's claim first: the new plan may claim the slot again
      f = plan();
    }
    // What this session asks of the thread: frames it renders, not still ones the encoders
    // repeat for free (a session at rest drops out of the demand after a second).
    if (!f.still) scheduler_.renew(f.s.fps);
    const bool done = f.still || draw(r, f);
    f.busy += Clock::now() - start;
    if (!done) {
      banded_ = std::make_unique<Frame>(std::move(f));
      return submit();  // the next band, after the frames the others have queued
    }
  } catch (const std::exception& e) {
    banded_.reset();
    return render_failed(e);  // f's refine claim, if any, goes with it
  }
  f.refine.release();          // the full frame is drawn: another may refine
  if (clock_.end()) submit();  // behind: straight to the back of the queue again
  account(f);
  encode(std::move(f));
}

bool Session::recording_into(const Recorder::Summary& r) const {
  std::lock_guard lock(mutex_);
  return state_.recording() && state_.take == r.take;
}

void Session::settle_runs() {
  std::uint64_t take = 0;
  bool recording = false;
  {
    std::lock_guard lock(mutex_);
    take = state_.take;
    recording = state_.recording();
  }
  // A second for the frames of an ended take still on an encoder thread.
  recorder_.settle(take, recording, Clock::now(), std::chrono::seconds(1));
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
  if (std::holds_alternative<protocol::Keyframe>(c.body)) video_.want_key();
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
  if (before.streaming() && !s.streaming()) record_.beam_off();
  if (s.devices != before.devices) record_.devices(s);
  state_ = s;
  return new_run && s.subtraction == protocol::Subtraction::dsa;
}

void Session::release_volume(Renderer& r) {
  if (volume_) boluses_.release(r, volume_->entry().gl_id);
  volume_.reset();
  banded_.reset();  // a parked frame's refine claim with it
}

void Session::count_dropped() {
  ++frames_dropped_;
  deps_.metrics.frames_dropped++;
}

json Session::record() const {
  return record_.to_json(exposure_.totals(), injections_.given(), recorder_.history());
}

std::string Session::describe() const {
  json inj = json::array();
  for (const auto& i : injections_.echoes()) inj.push_back(json::parse(i));
  const int subs = viewers_.count();
  const sim::ExposureMeter::Totals dose = exposure_.totals();
  // The state and the beam's clock copied under the lock, the rest made after it: no other lock
  // is taken under mutex_ but Injections' (apply's), the order ARCHITECTURE.md gives.
  sim::SessionState s;
  std::string last_error;
  {
    std::lock_guard lock(mutex_);
    s = state_;
    last_error = last_error_;
  }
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
      {"record_id", record_.id()},  // a recreated session continues it: POST ...?continues=
      {"last_seq", s.last_seq},
      {"connections", subs},
      {"frames_rendered", frames_rendered_.load()},
      {"frames_still", frames_still_.load()},
      {"frames_delivered", frames_delivered_.load()},
      {"frames_dropped", frames_dropped_.load()},
      {"ticks_skipped", ticks_skipped_.load()},
      {"fluoro_time_s", dose.time_s},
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
      {"last_error", last_error},
      {"ws", "/v1/sessions/" + id_ + "/ws"},
      {"mjpeg", "/v1/sessions/" + id_ + "/mjpeg"},
      {"runs", "/v1/sessions/" + id_ + "/runs"},
  });
  j["beam"].update(json{{"abc_signal_ratio", dose.abc_ratio},
                        {"abc_dose_capped", dose.abc_dose_capped},
                        {"dose_rate_mgy_min", sim::dose_rate_mgy_min(s, exposure_.rate(s))},
                        {"dose_rate_cap_mgy_min", sim::dose_rate_cap_mgy_min()}});
  j["effects"]["scatter_model"] = {{"water_equivalent_mm", dose.scatter.water_mm},
                                   {"air_gap_mm", dose.scatter.gap_mm},
                                   {"spr_no_grid", dose.scatter.spr_no_grid},
                                   {"spr", dose.scatter.spr}};
  return protocol::dump(j);
}

}  // namespace fluoro::server
