#include "session.h"

#include <algorithm>
#include <cmath>

#include <boost/asio/post.hpp>
#include <nlohmann/json.hpp>

#include "encode.h"
#include "fluoro/renderer/detector.h"
#include "fluoro/renderer/spectrum.h"
#include "errors.h"
#include "log.h"
#include "metrics.h"
#include "render_service.h"

namespace fluoro::server {
namespace asio = boost::asio;
using Clock = std::chrono::steady_clock;
using nlohmann::json;

namespace {

std::uint64_t micros(Clock::time_point t) {
  return std::uint64_t(std::chrono::duration_cast<std::chrono::microseconds>(t.time_since_epoch()).count());
}

double seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }

// The tube the dose readout models until the realism issue makes it a session setting.
constexpr double kDoseKvp = 80.0;
const Spectrum& dose_spectrum() {
  static const Spectrum s = Spectrum::tube({kDoseKvp, 2.5, 0.1, 1.0});
  return s;
}

// Ahead of the wire: the frame budget left for encoding and sending.
constexpr double kRenderShareOfFrame = 0.8;

}  // namespace

Session::Session(std::string id, SessionDeps deps, std::shared_ptr<VolumeRegistry::Lease> volume, SessionState initial)
    : id_(std::move(id)),
      deps_(std::move(deps)),
      volume_(std::move(volume)),
      volume_id_(volume_->entry().id),
      labels_(volume_->entry().labels),
      strand_(asio::make_strand(deps_.ioc)),
      timer_(strand_),
      created_(Clock::now()),
      state_(initial),
      idle_since_(created_) {
  if (state_.stream == protocol::StreamMode::pedal && state_.pedal) pedal_since_ = created_;
}

Session::~Session() = default;

SessionState Session::merged(SessionState s, const protocol::SessionSpec& spec) {
  const auto& p = spec.pose;
  if (p.primary_deg) s.pose.primary_deg = *p.primary_deg;
  if (p.secondary_deg) s.pose.secondary_deg = *p.secondary_deg;
  if (p.sid_mm) s.pose.sid_mm = *p.sid_mm;
  if (p.sod_mm) s.pose.sod_mm = *p.sod_mm;
  if (p.table_mm) s.pose.table_mm = {(*p.table_mm)[0], (*p.table_mm)[1], (*p.table_mm)[2]};
  const auto& d = spec.detector;
  if (d.width_mm) s.detector.width_mm = *d.width_mm;
  if (d.height_mm) s.detector.height_mm = *d.height_mm;
  if (d.cols) s.detector.cols = *d.cols;
  if (d.rows) s.detector.rows = *d.rows;
  try {
    validate(s.pose);
  } catch (const std::invalid_argument& e) {   // e.g. SOD no longer below a new SID
    throw ApiError(ErrorCode::bad_request, "pose", e.what());
  }
  try {
    validate(s.detector);
  } catch (const std::invalid_argument& e) {
    throw ApiError(ErrorCode::bad_request, "detector", e.what());
  }
  if (std::size_t(s.detector.cols) * std::size_t(s.detector.rows) > std::size_t(4096) * 4096)
    throw ApiError(ErrorCode::bad_request, "detector", "at most 4096 x 4096 pixels per frame");
  if (spec.method) {
    try {
      s.method = method_from_string(*spec.method);
    } catch (const std::invalid_argument& e) {
      throw ApiError(ErrorCode::bad_request, "method", e.what());
    }
  }
  if (spec.fps) s.fps = *spec.fps;
  if (spec.format) s.format = *spec.format;
  if (spec.stream) s.stream = *spec.stream;
  if (spec.pedal) s.pedal = *spec.pedal;
  if (spec.jpeg_quality) s.jpeg_quality = *spec.jpeg_quality;
  if (spec.radiograph) s.radiograph = *spec.radiograph;
  if (spec.adaptive) s.adaptive = *spec.adaptive;
  return s;
}

void Session::start() {
  asio::post(strand_, [self = shared_from_this()] {
    self->next_tick_ = Clock::now();
    self->tick();
  });
}

void Session::stop(const std::string& reason) {
  std::vector<std::shared_ptr<Subscriber>> subs;
  {
    std::lock_guard lock(mutex_);
    if (stopped_) return;
    stopped_ = true;
    for (auto& w : subs_)
      if (auto s = w.lock()) subs.push_back(std::move(s));
    subs_.clear();
  }
  asio::post(strand_, [self = shared_from_this()] { self->timer_.cancel(); });
  for (auto& s : subs) s->end(reason);
}

bool Session::streaming() const {
  return !stopped_ && (state_.stream == protocol::StreamMode::continuous || state_.pedal);
}

void Session::schedule() {
  timer_.expires_at(std::chrono::time_point_cast<Clock::duration>(next_tick_));
  timer_.async_wait([self = shared_from_this()](boost::system::error_code ec) {
    if (ec == asio::error::operation_aborted) {
      {
        std::lock_guard lock(self->mutex_);
        if (self->stopped_) return;
      }
      // Re-timed (the frame rate changed): tick from now at the new rate.
      self->next_tick_ = Clock::now();
    }
    self->tick();
  });
}

void Session::tick() {
  const auto now = Clock::now();
  bool go = false, idle = false;
  double fps;
  {
    std::lock_guard lock(mutex_);
    if (stopped_) return;
    subs_.erase(std::remove_if(subs_.begin(), subs_.end(), [](const auto& w) { return w.expired(); }), subs_.end());
    fps = state_.fps;
    go = streaming() && !subs_.empty();
    idle = subs_.empty() && seconds(now - idle_since_) > deps_.idle_s;
  }
  // The next tick on the fixed grid; ticks already past are skipped, not caught up.
  const auto period = std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(1.0 / fps));
  next_tick_ += period;
  if (next_tick_ <= now) {
    const auto behind = (now - next_tick_) / period + 1;
    next_tick_ += behind * period;
    std::lock_guard lock(mutex_);
    ticks_skipped_ += std::uint64_t(behind);
    deps_.metrics.ticks_skipped += std::uint64_t(behind);
  }
  if (idle) {
    FLUORO_LOG(info, "session " << id_ << ": no connection for " << deps_.idle_s << " s, ending it");
    deps_.on_idle(id_);
    return;
  }
  schedule();
  if (!go) return;
  if (in_flight_.exchange(true)) {   // the previous frame is still queued or rendering
    missed_tick_ = true;
    std::lock_guard lock(mutex_);
    ++ticks_skipped_;
    deps_.metrics.ticks_skipped++;
    return;
  }
  deps_.render.submit_frame([self = shared_from_this()](Renderer& r) { self->render(r); });
}

void Session::render(Renderer& r) {
  SessionState s;
  bool want_message = false, want_jpeg = false;
  {
    std::lock_guard lock(mutex_);   // the latest state wins: read when the render starts
    s = state_;
    for (const auto& w : subs_)
      if (auto sub = w.lock()) {
        want_message = want_message || sub->wants_message();
        want_jpeg = want_jpeg || sub->wants_jpeg();
      }
  }
  if (!volume_) {   // stopped and released
    in_flight_ = false;
    return;
  }
  const VolumeEntry& e = volume_->entry();
  const auto t0 = Clock::now();
  RenderResult res;
  Projection p;
  std::optional<FrameKey> key;
  std::shared_ptr<const StillFrame> still;   // the C-arm has not moved: the last frame's payload
  try {
    p = Projection::from(s.pose, s.detector, e.volume->grid.box_centre_lps());
    const std::string scene = e.id + " " + std::to_string(s.detector.cols) + "x" + std::to_string(s.detector.rows) + " " +
                              std::to_string(s.detector.width_mm) + "x" + std::to_string(s.detector.height_mm) + " " +
                              to_string(s.method);
    auto& memory = (*deps_.quality_memory)[scene];
    if (s.fps != quality_fps_ || scene != quality_scene_) {
      quality_ = AdaptiveQuality(kRenderShareOfFrame * 1000.0 / s.fps);
      if (!memory.empty()) quality_.seed(memory);
      quality_fps_ = s.fps;
      quality_scene_ = scene;
    }
    RenderSettings full;
    full.method = s.method;
    const bool moving = last_projection_ && !(*last_projection_ == p);
    const RenderSettings rs = s.adaptive ? quality_.next(full, moving) : full;
    last_projection_ = p;
    key = FrameKey{p, rs, s.format, s.jpeg_quality, s.radiograph, want_message, want_jpeg};
    {
      std::lock_guard lock(mutex_);
      if (last_frame_ && last_frame_->key == *key) still = last_frame_;
    }
    if (!still) {
      res = r.render(e.gl_id, p, rs);
      if (s.adaptive && !res.reused) {
        quality_.report(res.render_ms + res.readback_ms);
        memory = quality_.measured();
      }
    }
  } catch (const std::exception& ex) {
    missed_tick_ = false;
    in_flight_ = false;
    deps_.metrics.render_errors++;
    FLUORO_LOG(warn, "session " << id_ << ": render failed: " << ex.what());
    std::vector<std::shared_ptr<Subscriber>> subs;
    {
      std::lock_guard lock(mutex_);
      last_error_ = ex.what();
      for (auto& w : subs_)
        if (auto sub = w.lock()) subs.push_back(sub);
    }
    for (auto& sub : subs) sub->event(protocol::error_event(std::nullopt, "internal", "render", ex.what()));
    return;
  }
  const auto t1 = Clock::now();
  // Behind: a tick came while this frame waited, so the session goes straight to the back of
  // the queue again (one job each: every session behind gets the same share). Otherwise the
  // next tick may queue a render while this one is encoded.
  if (missed_tick_.exchange(false)) {
    deps_.render.submit_frame([self = shared_from_this()](Renderer& r) { self->render(r); });
  } else {
    in_flight_ = false;
  }
  // Each frame is one pulse of the (modelled) tube: its dose counts whether or not the C-arm
  // moved.
  if (!dose_ || dose_->first != DoseKey{s.pose.sid_mm, s.pose.sod_mm, s.detector}) {
    const Detector& det = s.detector;
    dose_ = {DoseKey{s.pose.sid_mm, s.pose.sod_mm, det},
             dose_per_frame(dose_spectrum(), kDoseKvp, Exposure{}, s.pose.sid_mm, s.pose.sod_mm,
                            (det.width_mm / det.cols) * (det.height_mm / det.rows), det.width_mm * det.height_mm)};
  }
  std::uint64_t number;
  {
    std::lock_guard lock(mutex_);
    number = ++frames_rendered_;
    air_kerma_ugy_ += dose_->second.kerma_irp_ugy;
    dap_ugy_cm2_ += dose_->second.dap_ugy_cm2;
  }
  deps_.metrics.frames_rendered++;
  if (still || res.reused) deps_.metrics.frames_reused++;
  deps_.metrics.render_seconds.observe(seconds(t1 - t0));

  protocol::FrameHeader h;
  h.format = s.format;
  h.frame = number;
  h.capture_us = micros(t1);
  h.last_seq = s.last_seq;
  h.render_us = std::uint32_t(std::chrono::duration_cast<std::chrono::microseconds>(t1 - t0).count());
  h.width = std::uint32_t(s.detector.cols);
  h.height = std::uint32_t(s.detector.rows);
  h.projection = p.matrix();
  asio::post(deps_.encoders, [self = shared_from_this(), h, s, key = *key, still, want_message, want_jpeg,
                              img = std::move(res.line_integral)]() mutable {
    const auto t = Clock::now();
    auto f = std::make_shared<EncodedFrame>();
    f->number = h.frame;
    try {
      if (!still) {
        const EncodeOptions o{s.jpeg_quality, s.radiograph};
        auto next = std::make_shared<StillFrame>();
        next->key = key;
        if (want_message) next->payload = encode_payload(img, s.format, o);
        if (want_jpeg)
          next->jpeg = want_message && s.format == protocol::PixelFormat::jpeg
                           ? next->payload
                           : encode_payload(img, protocol::PixelFormat::jpeg, o);
        still = next;
        std::lock_guard lock(self->mutex_);
        self->last_frame_ = still;
      }
      f->jpeg = still->jpeg;
      const auto t2 = Clock::now();
      h.encode_us = std::uint32_t(std::chrono::duration_cast<std::chrono::microseconds>(t2 - t).count());
      h.payload_bytes = std::uint32_t(still->payload.size());
      f->message = protocol::encode(h);
      f->message.insert(f->message.end(), still->payload.begin(), still->payload.end());
      self->deps_.metrics.encode_seconds.observe(seconds(t2 - t));
    } catch (const std::exception& ex) {
      FLUORO_LOG(warn, "session " << self->id_ << ": encode failed: " << ex.what());
      return;
    }
    self->deliver(std::move(f));
  });
}

void Session::deliver(std::shared_ptr<EncodedFrame> f) {
  std::vector<std::shared_ptr<Subscriber>> subs;
  {
    std::lock_guard lock(mutex_);
    if (stopped_ || f->number <= last_delivered_) return;   // two encoders may finish out of order
    last_delivered_ = f->number;
    ++frames_delivered_;
    for (auto& w : subs_)
      if (auto sub = w.lock()) subs.push_back(sub);
  }
  for (auto& sub : subs) sub->frame(f);
}

std::string Session::apply(const protocol::Control& c) {
  std::vector<std::shared_ptr<Subscriber>> subs;
  std::string broadcast;
  bool retime = false;
  {
    std::lock_guard lock(mutex_);
    SessionState s = state_;
    std::visit(
        [&](const auto& b) {
          using T = std::decay_t<decltype(b)>;
          protocol::SessionSpec spec;
          if constexpr (std::is_same_v<T, protocol::Pose>) {
            spec.pose = b;
            s = merged(s, spec);
          } else if constexpr (std::is_same_v<T, protocol::DetectorSetting>) {
            spec.detector = b;
            s = merged(s, spec);
          } else if constexpr (std::is_same_v<T, protocol::Pedal>) {
            s.pedal = b.on;
          } else if constexpr (std::is_same_v<T, protocol::Injection>) {
            if (std::find(labels_.begin(), labels_.end(), b.label) == labels_.end()) {
              std::string known;
              for (int l : labels_) known += (known.empty() ? "" : ", ") + std::to_string(l);
              throw ApiError(ErrorCode::bad_request, "label",
                             "volume '" + volume_id_ + "' has no vessel label " + std::to_string(b.label) +
                                 " (labels: " + (known.empty() ? "none" : known) + ")");
            }
            json j = json::parse(protocol::to_json(c));
            j["type"] = "injection";
            j["t_s"] = seconds(Clock::now() - created_);
            j["rendered"] = false;   // contrast rendering is a later issue; accepted and echoed
            broadcast = j.dump();
            injections_.push_back(broadcast);
          } else if constexpr (std::is_same_v<T, protocol::FrameRate>) {
            s.fps = b.fps;
            retime = true;
          } else {
            s.format = b.format;
          }
        },
        c.body);
    s.last_seq = c.seq;
    set_state(s);
    if (!broadcast.empty())
      for (auto& w : subs_)
        if (auto sub = w.lock()) subs.push_back(sub);
  }
  deps_.metrics.controls++;
  if (retime) asio::post(strand_, [self = shared_from_this()] { self->timer_.cancel(); });
  for (auto& sub : subs) sub->event(broadcast);
  return protocol::ack_event(c.seq, protocol::type_name(c.body));
}

void Session::update(const protocol::SessionSpec& spec) {
  if (spec.volume && *spec.volume != volume_id())
    throw ApiError(ErrorCode::bad_request, "volume", "a session's volume is fixed; create a new session for another");
  bool retime;
  {
    std::lock_guard lock(mutex_);
    const SessionState s = merged(state_, spec);
    retime = s.fps != state_.fps;
    set_state(s);
  }
  if (retime) asio::post(strand_, [self = shared_from_this()] { self->timer_.cancel(); });
}

void Session::set_state(const SessionState& s) {
  // Fluoroscopy time runs while the pedal is down in pedal mode.
  const auto pedalled = [](const SessionState& x) { return x.stream == protocol::StreamMode::pedal && x.pedal; };
  const bool was = pedalled(state_), is = pedalled(s);
  const auto now = Clock::now();
  if (was && !is && pedal_since_) {
    pedal_s_ += seconds(now - *pedal_since_);
    pedal_since_.reset();
  } else if (!was && is) {
    pedal_since_ = now;
  }
  state_ = s;
}

void Session::release_volume() { volume_.reset(); }

void Session::subscribe(const std::shared_ptr<Subscriber>& s) {
  std::lock_guard lock(mutex_);
  if (stopped_) return;
  subs_.push_back(s);
}

void Session::unsubscribe(const Subscriber* s) {
  std::lock_guard lock(mutex_);
  subs_.erase(std::remove_if(subs_.begin(), subs_.end(),
                             [&](const auto& w) {
                               auto p = w.lock();
                               return !p || p.get() == s;
                             }),
              subs_.end());
  if (subs_.empty()) idle_since_ = Clock::now();
}

void Session::count_dropped() {
  std::lock_guard lock(mutex_);
  ++frames_dropped_;
  deps_.metrics.frames_dropped++;
}

int Session::subscribers() const {
  std::lock_guard lock(mutex_);
  int n = 0;
  for (const auto& w : subs_) n += !w.expired();
  return n;
}

std::string Session::describe() const {
  std::lock_guard lock(mutex_);
  const SessionState& s = state_;
  json inj = json::array();
  for (const auto& i : injections_) inj.push_back(json::parse(i));
  double fluoro_s = pedal_s_;
  if (pedal_since_) fluoro_s += seconds(Clock::now() - *pedal_since_);
  int subs = 0;
  for (const auto& w : subs_) subs += !w.expired();
  json j = {
      {"id", id_},
      {"volume", volume_id_},
      {"pose",
       {{"primary_deg", s.pose.primary_deg},
        {"secondary_deg", s.pose.secondary_deg},
        {"sid_mm", s.pose.sid_mm},
        {"sod_mm", s.pose.sod_mm},
        {"table_mm", {s.pose.table_mm.x, s.pose.table_mm.y, s.pose.table_mm.z}}}},
      {"detector",
       {{"width_mm", s.detector.width_mm},
        {"height_mm", s.detector.height_mm},
        {"cols", s.detector.cols},
        {"rows", s.detector.rows}}},
      {"method", to_string(s.method)},
      {"fps", s.fps},
      {"format", protocol::to_string(s.format)},
      {"stream", protocol::to_string(s.stream)},
      {"pedal", s.pedal},
      {"jpeg_quality", s.jpeg_quality},
      {"radiograph", s.radiograph},
      {"adaptive", s.adaptive},
      {"last_seq", s.last_seq},
      {"connections", subs},
      {"frames_rendered", frames_rendered_},
      {"frames_delivered", frames_delivered_},
      {"frames_dropped", frames_dropped_},
      {"ticks_skipped", ticks_skipped_},
      {"fluoro_time_s", fluoro_s},
      // Cumulative, as a C-arm console shows them; approximate (docs/PHYSICS.md, "Detector and dose").
      {"air_kerma_mgy", air_kerma_ugy_ / 1000.0},
      {"dap_gy_cm2", dap_ugy_cm2_ / 1e6},
      {"dose_model", "80 kVp, 2.5 mm Al + 0.1 mm Cu, 10 mA x 8 ms per frame; reference air kerma at the IRP"},
      {"injections", inj},
      {"last_error", last_error_},
      {"ws", "/v1/sessions/" + id_ + "/ws"},
      {"mjpeg", "/v1/sessions/" + id_ + "/mjpeg"},
  };
  return j.dump();
}

}  // namespace fluoro::server
