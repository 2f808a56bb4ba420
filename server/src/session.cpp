#include "session.h"

#include <algorithm>
#include <cmath>

#include <boost/asio/post.hpp>
#include "fluoro/protocol/json_text.h"

#include "encode.h"
#include "errors.h"
#include "fluoro/renderer/detector.h"
#include "fluoro/renderer/spectrum.h"
#include "log.h"
#include "metrics.h"
#include "render_service.h"

namespace fluoro::server {
namespace asio = boost::asio;
using Clock = std::chrono::steady_clock;
using nlohmann::json;

namespace {

std::uint64_t micros(Clock::time_point t) {
  return std::uint64_t(
      std::chrono::duration_cast<std::chrono::microseconds>(t.time_since_epoch()).count());
}

double seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }

// Polychromatic bins: 35 at 80 kVp. The spectral pass costs little per bin (docs/BENCHMARKS.md).
constexpr double kBinKev = 2.0;
// The ABC holds the mean air kerma behind the patient at this per frame (a typical
// fluoroscopy detector dose), converted to photons with the unattenuated spectrum.
constexpr double kAbcTargetNgy = 30.0;

const MaterialModel& materials() {
  static const MaterialModel m = MaterialModel::from_ct();
  return m;
}

// Tube spectra and their tables, shared by every session (the ABC revisits the same kVp).
// Bounded: cleared when it grows past what a few sessions' ABC runs visit.
class BeamCache {
 public:
  std::shared_ptr<const Spectrum> spectrum(const TubeState& t) {
    std::lock_guard lock(mutex_);
    auto& e = spectra_[{t.kvp, t.al_mm, t.cu_mm}];
    if (!e) e = std::make_shared<Spectrum>(Spectrum::tube({t.kvp, t.al_mm, t.cu_mm, kBinKev}));
    trim();
    return e;
  }
  // The effective energy's mu through the HU table (xraylib, so computed once per tube).
  Attenuation attenuation(const TubeState& t) {
    const auto sp = spectrum(t);
    std::lock_guard lock(mutex_);
    auto it = attenuations_.find({t.kvp, t.al_mm, t.cu_mm});
    if (it == attenuations_.end())
      it = attenuations_
               .emplace(std::tuple{t.kvp, t.al_mm, t.cu_mm},
                        Attenuation::materials(materials(), sp->mean_kev()))
               .first;
    return it->second;
  }
  // Polychromatic: the spectrum's bins; otherwise one bin, the effective energies.
  std::shared_ptr<const SpectralTable> table(const TubeState& t) {
    const auto sp = spectrum(t);
    std::lock_guard lock(mutex_);
    auto& e = tables_[{t.kvp, t.al_mm, t.cu_mm, t.polychromatic}];
    if (!e)
      e = std::make_shared<SpectralTable>(t.polychromatic ? SpectralTable(*sp)
                                                          : SpectralTable::effective(*sp));
    return e;
  }

 private:
  void trim() {
    if (spectra_.size() > 512) spectra_.clear();
    if (tables_.size() > 512) tables_.clear();
    if (attenuations_.size() > 512) attenuations_.clear();
  }
  std::mutex mutex_;
  std::map<std::tuple<double, double, double>, std::shared_ptr<const Spectrum>> spectra_;
  std::map<std::tuple<double, double, double, bool>, std::shared_ptr<const SpectralTable>> tables_;
  std::map<std::tuple<double, double, double>, Attenuation> attenuations_;
};
BeamCache& beams() {
  static BeamCache c;
  return c;
}

// An ApiError for a renderer or physics refusal, naming the field the message starts with.
ApiError refused(const char* field, const std::exception& e) {
  return ApiError(ErrorCode::bad_request, field, e.what());
}

// Injections: the echoes describe() keeps, the distance fields one session may have queued,
// and the share of a volume's bolus sites one session may hold (others get the rest).
constexpr std::size_t kKeptInjections = 64;
constexpr int kMaxPreparing = 2;
constexpr int kMaxSitesPerSession = kMaxBolusSites / 2;

// Ahead of the wire: the frame budget left for encoding and sending.
constexpr double kRenderShareOfFrame = 0.8;

}  // namespace

RenderSettings beam_settings(const SessionState& s) {
  RenderSettings rs;
  rs.method = s.method;
  if (s.tube.polychromatic)
    rs.beam = Beam{beams().table(s.tube), materials()};
  else
    rs.attenuation = beams().attenuation(s.tube);
  return rs;
}

void check_cost(const SessionState& s, glm::ivec3 dims, const SessionLimits& limits) {
  const double rays = double(s.detector.cols) * double(s.detector.rows);
  const bool cpu = s.method == Method::siddon || s.method == Method::cpu_slices;
  const double samples = s.method == Method::siddon
                             ? double(dims.x) + dims.y + dims.z
                             : glm::length(glm::dvec3(dims)) / default_step(s.method);
  const double cost = rays * samples, limit = cpu ? limits.max_cpu_samples : limits.max_samples;
  if (cost > limit) {
    char m[240];
    std::snprintf(m, sizeof m,
                  "%d x %d rays with %s cost %.3g samples per frame on this %dx%dx%d volume, over "
                  "the %.3g limit "
                  "(--max-%sjob-samples): fewer pixels or another method",
                  s.detector.cols, s.detector.rows, to_string(s.method), cost, dims.x, dims.y,
                  dims.z, limit, cpu ? "cpu-" : "");
    throw ApiError(ErrorCode::bad_request, "detector", m);
  }
}

Session::Session(std::string id, SessionDeps deps, std::shared_ptr<VolumeRegistry::Lease> volume,
                 SessionState initial, std::string owner)
    : id_(std::move(id)),
      deps_(std::move(deps)),
      owner_(std::move(owner)),
      dims_(volume->entry().volume->grid.dims),
      volume_(std::move(volume)),
      volume_id_(volume_->entry().id),
      labels_(volume_->entry().labels),
      vessels_(volume_->entry().vessels),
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
  } catch (const std::invalid_argument& e) {  // e.g. SOD no longer below a new SID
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
  const auto& b = spec.beam;
  if (b.kvp) s.tube.kvp = *b.kvp;
  if (b.ma) s.tube.ma = *b.ma;
  if (b.pulse_ms) s.tube.pulse_ms = *b.pulse_ms;
  if (b.al_mm) s.tube.al_mm = *b.al_mm;
  if (b.cu_mm) s.tube.cu_mm = *b.cu_mm;
  if (b.polychromatic) s.tube.polychromatic = *b.polychromatic;
  if (b.abc) s.tube.abc = *b.abc;
  if (b.kvp || b.al_mm || b.cu_mm) {
    try {
      beams().spectrum(s.tube);  // an empty spectrum (too much filtration) is refused here
    } catch (const std::invalid_argument& e) {
      throw refused("beam", e);
    }
  }
  if (s.tube.polychromatic && s.method != Method::raymarch)
    throw ApiError(
        ErrorCode::bad_request, "beam.polychromatic",
        std::string("the polychromatic beam renders with method raymarch (this session uses ") +
            to_string(s.method) + ")");
  const auto& fx = spec.effects;
  if (fx.noise) s.noise = *fx.noise;
  if (fx.blur_px) s.blur_px = *fx.blur_px;
  if (fx.scatter_spr) s.scatter_spr = *fx.scatter_spr;
  if (fx.collimation) {
    const auto& c = *fx.collimation;
    s.collimation = Collimation{c[0], c[1], c[2], c[3]};
  }
  if (spec.subtraction) s.subtraction = *spec.subtraction;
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
    subs_.erase(
        std::remove_if(subs_.begin(), subs_.end(), [](const auto& w) { return w.expired(); }),
        subs_.end());
    fps = state_.fps;
    go = streaming() && !subs_.empty();
    idle = subs_.empty() && seconds(now - idle_since_) > deps_.idle_s;
  }
  // The next tick on the fixed grid; ticks already past are skipped, not caught up.
  const auto period =
      std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(1.0 / fps));
  next_tick_ += period;
  if (next_tick_ <= now) {
    const auto behind = (now - next_tick_) / period + 1;
    next_tick_ += behind * period;
    std::lock_guard lock(mutex_);
    ticks_skipped_ += std::uint64_t(behind);
    deps_.metrics.ticks_skipped += std::uint64_t(behind);
  }
  if (idle) {
    FLUORO_LOG(info,
               "session " << id_ << ": no connection for " << deps_.idle_s << " s, ending it");
    deps_.on_idle(id_);
    return;
  }
  schedule();
  if (!go) return;
  if (in_flight_.exchange(true)) {  // the previous frame is still queued or rendering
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
    std::lock_guard lock(mutex_);  // the latest state wins: read when the render starts
    s = state_;
    for (const auto& w : subs_)
      if (auto sub = w.lock()) {
        want_message = want_message || sub->wants_message();
        want_jpeg = want_jpeg || sub->wants_jpeg();
      }
  }
  if (!volume_) {  // stopped and released
    in_flight_ = false;
    return;
  }
  const VolumeEntry& e = volume_->entry();
  const auto t0 = Clock::now();
  const double now_s = seconds(t0 - created_);
  RenderResult res;
  Projection p;
  std::optional<FrameKey> key;
  std::shared_ptr<const StillFrame> still;  // the C-arm has not moved: the last frame's payload
  std::shared_ptr<const Spectrum> spectrum;
  bool full_quality = true;  // not one of AdaptiveQuality's cheaper levels
  try {
    p = Projection::from(s.pose, s.detector, e.volume->grid.box_centre_lps());
    const std::string scene =
        e.id + " " + std::to_string(s.detector.cols) + "x" + std::to_string(s.detector.rows) + " " +
        std::to_string(s.detector.width_mm) + "x" + std::to_string(s.detector.height_mm) + " " +
        to_string(s.method) + (s.tube.polychromatic ? " poly" : "");
    auto& memory = (*deps_.quality_memory)[scene];
    if (s.fps != quality_fps_ || scene != quality_scene_) {
      quality_ = AdaptiveQuality(kRenderShareOfFrame * 1000.0 / s.fps);
      if (!memory.empty()) quality_.seed(memory);
      quality_fps_ = s.fps;
      quality_scene_ = scene;
    }
    RenderSettings full = beam_settings(s);
    // Iodine needs the material channels; one bin at the effective energy gives the same
    // tissue as the HU table does.
    std::erase_if(boluses_, [&](const ActiveBolus& b) { return b.end_s < now_s; });
    spectrum = beams().spectrum(s.tube);
    if (!boluses_.empty()) {
      full.beam = Beam{beams().table(s.tube), materials()};
      full.contrast.time_s = now_s;
      for (const ActiveBolus& b : boluses_) full.contrast.boluses.push_back(b.gpu);
    }
    const bool moving = last_projection_ && !(*last_projection_ == p);
    // A filling bolus changes the image every frame as a moving C-arm does, so it may use the
    // cheaper levels too; not while subtracting, where only full-quality frames match the mask.
    const bool changing =
        moving || (!boluses_.empty() && s.subtraction == protocol::Subtraction::off);
    const RenderSettings rs = s.adaptive ? quality_.next(full, changing) : full;
    full_quality = rs == full;
    last_projection_ = p;
    // The ABC measures every frame, so its frames are rendered (or reused by the renderer) too.
    const bool dynamic =
        s.noise || !boluses_.empty() || s.subtraction != protocol::Subtraction::off || s.tube.abc;
    key = FrameKey{p,
                   rs,
                   s.format,
                   s.jpeg_quality,
                   s.radiograph,
                   want_message,
                   want_jpeg,
                   s.collimation,
                   s.blur_px,
                   s.scatter_spr};
    if (!dynamic) {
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
    {
      std::lock_guard lock(mutex_);
      last_error_ = ex.what();
    }
    tell_all(protocol::error_event(std::nullopt, "internal", "render", ex.what()));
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
  // moved. The field shrinks with the shutters.
  const DoseKey dk{s.pose.sid_mm, s.pose.sod_mm, s.detector, s.tube, s.collimation};
  if (!dose_ || dose_->first != dk) {
    const Detector& det = s.detector;
    dose_ = {dk, dose_per_frame(*spectrum, s.tube.kvp, Exposure{s.tube.ma, s.tube.pulse_ms, 0.0},
                                s.pose.sid_mm, s.pose.sod_mm,
                                (det.width_mm / det.cols) * (det.height_mm / det.rows),
                                det.width_mm * det.height_mm * s.collimation.open_share())};
  }
  const double n0 = dose_->second.photons_per_pixel;
  // Automatic brightness control, held while subtracting (a mask is only valid at one kVp).
  if (s.tube.abc && s.subtraction == protocol::Subtraction::off && !still) {
    const double target = n0 * kAbcTargetNgy / (dose_->second.kerma_detector_ugy * 1e3);
    const double measured = central_signal(res.line_integral, n0, s.collimation);
    const AbcState next = abc_step({s.tube.kvp, s.tube.ma}, measured, target);
    std::lock_guard lock(mutex_);
    abc_ratio_ = measured / target;
    if (state_.tube.abc) {
      state_.tube.kvp = next.kvp;
      state_.tube.ma = next.ma;
    }
  }
  std::uint64_t number;
  {
    std::lock_guard lock(mutex_);
    number = ++frames_rendered_;
    air_kerma_ugy_ += dose_->second.kerma_irp_ugy;
    dap_ugy_cm2_ += dose_->second.dap_ugy_cm2;
    active_boluses_ = int(boluses_.size());
  }
  deps_.metrics.frames_rendered++;
  if (still || res.reused) deps_.metrics.frames_reused++;
  deps_.metrics.render_seconds.observe(seconds(t1 - t0));

  protocol::FrameHeader h;
  h.format = s.format;
  h.frame = number;
  h.capture_us = micros(t1);
  h.last_seq = s.last_seq;
  h.render_us =
      std::uint32_t(std::chrono::duration_cast<std::chrono::microseconds>(t1 - t0).count());
  h.width = std::uint32_t(s.detector.cols);
  h.height = std::uint32_t(s.detector.rows);
  h.projection = p.matrix();
  asio::post(
      deps_.encoders, [self = shared_from_this(), h, s, p, n0, full_quality, key = *key, still,
                       want_message, want_jpeg, img = std::move(res.line_integral)]() mutable {
        const auto t = Clock::now();
        auto f = std::make_shared<EncodedFrame>();
        f->number = h.frame;
        try {
          if (!still) {
            EncodeOptions o{s.jpeg_quality, s.radiograph};
            img = self->finish_frame(std::move(img), s, p, n0, h.frame, full_quality, o);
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
          h.encode_us =
              std::uint32_t(std::chrono::duration_cast<std::chrono::microseconds>(t2 - t).count());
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

Image Session::finish_frame(Image p, const SessionState& s, const Projection& proj, double n0,
                            std::uint64_t number, bool full_quality, EncodeOptions& o) {
  Acquisition a;
  a.collimation = s.collimation;
  a.scatter.spr = s.scatter_spr;
  a.noise = s.noise;
  a.photons_per_pixel = n0;
  a.detector.psf_sigma_px = s.blur_px;
  if (a.any())
    p = acquire(p, a, s.detector.width_mm / s.detector.cols, number * 0x9E3779B97F4A7C15ull);
  if (s.collimation.any()) {
    const auto w = field_window(p, s.collimation);
    o.window_lo = w[0];
    o.window_hi = w[1];
  }
  if (s.subtraction == protocol::Subtraction::off) return p;
  // Subtraction in the log domain against a mask frame, captured on the first frame at a pose
  // (moving the C-arm captures a new one) or when asked for.
  std::lock_guard lock(subtraction_mutex_);
  bool recapture;
  {
    std::lock_guard state_lock(mutex_);
    recapture = mask_requested_;
    mask_requested_ = false;
  }
  if (recapture || !mask_ || !mask_projection_ || !(*mask_projection_ == proj) ||
      mask_->px.size() != p.px.size()) {
    if (!full_quality) {
      // A moving C-arm: a mask from a cheaper frame would leave anatomy in every later
      // subtraction. Until the C-arm stops, DSA shows a blank field and the roadmap the live
      // image alone.
      {
        std::lock_guard state_lock(mutex_);
        mask_requested_ = mask_requested_ || recapture;
      }
      if (s.subtraction == protocol::Subtraction::roadmap) return p;
      o.window_lo = kDsaWindow[0];
      o.window_hi = kDsaWindow[1];
      return Image(p.cols, p.rows);
    }
    mask_ = std::make_shared<Image>(p);
    mask_projection_ = proj;
    roadmap_ = Image(p.cols, p.rows);
  }
  Image dsa = p;
  for (std::size_t k = 0; k < dsa.px.size(); ++k) dsa.px[k] -= mask_->px[k];
  if (s.subtraction == protocol::Subtraction::dsa) {
    o.window_lo = kDsaWindow[0];  // fixed, so the vessels do not flicker as they fill
    o.window_hi = kDsaWindow[1];
    return dsa;
  }
  // Roadmap: the most opacified each pixel has been since the mask (the filled vessel tree),
  // taken off the live image, so the vessels show white on live fluoroscopy. Differences below
  // the noise floor are not kept, or the roadmap would gather the noise's maxima.
  const double floor = s.noise ? 4.0 / std::sqrt(std::max(n0 * 0.05, 1.0)) : 0.01;
  for (std::size_t k = 0; k < p.px.size(); ++k) {
    if (dsa.px[k] > floor) roadmap_.px[k] = std::max(roadmap_.px[k], dsa.px[k]);
    p.px[k] -= roadmap_.px[k];
  }
  return p;
}

void Session::deliver(std::shared_ptr<EncodedFrame> f) {
  std::vector<std::shared_ptr<Subscriber>> subs;
  {
    std::lock_guard lock(mutex_);
    if (stopped_ || f->number <= last_delivered_) return;  // two encoders may finish out of order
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
  std::optional<ContrastInjection> inject;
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
            if (b.label && std::find(labels_.begin(), labels_.end(), b.label) == labels_.end()) {
              std::string known;
              for (int l : labels_) known += (known.empty() ? "" : ", ") + std::to_string(l);
              throw ApiError(ErrorCode::bad_request, "label",
                             "volume '" + volume_id_ + "' has no vessel label " +
                                 std::to_string(b.label) +
                                 " (labels: " + (known.empty() ? "none" : known) + ")");
            }
            if (s.method != Method::raymarch)
              throw ApiError(
                  ErrorCode::bad_request, "method",
                  std::string("contrast renders with method raymarch (this session uses ") +
                      to_string(s.method) + ")");
            const glm::dvec3 tip = injection_tip(b);
            const double t_s = seconds(Clock::now() - created_);
            json j = json::parse(protocol::to_json(c));
            j["type"] = "injection";
            j["t_s"] = t_s;
            j["tip_mm"] = {tip.x, tip.y, tip.z};
            j["rendered"] = true;
            broadcast = protocol::dump(j);
            inject = ContrastInjection{tip, b.rate_ml_s, b.duration_s, b.concentration_mg_ml, t_s};
          } else if constexpr (std::is_same_v<T, protocol::BeamSetting>) {
            spec.beam = b;
            s = merged(s, spec);
          } else if constexpr (std::is_same_v<T, protocol::Effects>) {
            spec.effects = b;
            s = merged(s, spec);
          } else if constexpr (std::is_same_v<T, protocol::SubtractionSetting>) {
            s.subtraction = b.mode;
          } else if constexpr (std::is_same_v<T, protocol::Mask>) {
            mask_requested_ = true;
          } else if constexpr (std::is_same_v<T, protocol::FrameRate>) {
            s.fps = b.fps;
            retime = true;
          } else if constexpr (std::is_same_v<T, protocol::Format>) {
            s.format = b.format;
          }
        },
        c.body);
    s.last_seq = c.seq;
    check_cost(s, dims_, deps_.limits);
    if (inject) {
      if (injections_preparing_ >= kMaxPreparing)
        throw ApiError(ErrorCode::busy, "inject",
                       "this session has " + std::to_string(kMaxPreparing) +
                           " injections being prepared; wait for their 'injection' events");
      ++injections_preparing_;
      injections_.push_back(broadcast);
      if (injections_.size() > kKeptInjections) injections_.erase(injections_.begin());
    }
    set_state(s);
    if (!broadcast.empty())
      for (auto& w : subs_)
        if (auto sub = w.lock()) subs.push_back(sub);
  }
  deps_.metrics.controls++;
  if (retime) asio::post(strand_, [self = shared_from_this()] { self->timer_.cancel(); });
  for (auto& sub : subs) sub->event(broadcast);
  if (inject) launch(*inject, broadcast);
  return protocol::ack_event(c.seq, protocol::type_name(c.body));
}

glm::dvec3 Session::injection_tip(const protocol::Injection& in) {
  if (!vessels_)
    throw ApiError(
        ErrorCode::bad_request, "label",
        "volume '" + volume_id_ + "' has no vessel map: load it with a label volume (labels)");
  const VesselMap& m = *vessels_;
  const glm::ivec3 n = m.grid.dims;
  auto index = [&](glm::ivec3 v) { return (std::size_t(v.z) * n.y + v.y) * n.x + v.x; };
  if (in.tip_mm) {
    const glm::dvec3 tip{(*in.tip_mm)[0], (*in.tip_mm)[1], (*in.tip_mm)[2]};
    const glm::dvec3 f = m.grid.lps_to_index(tip);
    const glm::ivec3 v{int(std::lround(f.x)), int(std::lround(f.y)), int(std::lround(f.z))};
    char where[96];
    std::snprintf(where, sizeof where, "(%.1f, %.1f, %.1f) mm", tip.x, tip.y, tip.z);
    if (glm::any(glm::lessThan(v, glm::ivec3(0))) || glm::any(glm::greaterThanEqual(v, n)))
      throw ApiError(ErrorCode::bad_request, "tip_mm",
                     std::string(where) + " is outside the volume");
    const int l = m.label[index(v)];
    if (l == 0)
      throw ApiError(ErrorCode::bad_request, "tip_mm",
                     std::string(where) + " is outside every vessel");
    if (in.label && l != in.label)
      throw ApiError(ErrorCode::bad_request, "tip_mm",
                     std::string(where) + " lies in vessel " + std::to_string(l) +
                         ", not in label " + std::to_string(in.label));
    return tip;
  }
  // A label alone: its voxel nearest the label's centroid (mid-vessel), computed once.
  if (auto it = label_entry_.find(in.label); it != label_entry_.end()) return it->second;
  glm::dvec3 sum(0.0);
  std::size_t count = 0;
  for (int k = 0; k < n.z; ++k)
    for (int j = 0; j < n.y; ++j)
      for (int i = 0; i < n.x; ++i)
        if (m.label[index({i, j, k})] == in.label) {
          sum += glm::dvec3(i, j, k);
          ++count;
        }
  if (!count)
    throw ApiError(ErrorCode::bad_request, "label",
                   "label " + std::to_string(in.label) + " has no voxel");
  const glm::dvec3 c = sum / double(count);
  glm::ivec3 best{0};
  double best_d = 1e300;
  for (int k = 0; k < n.z; ++k)
    for (int j = 0; j < n.y; ++j)
      for (int i = 0; i < n.x; ++i)
        if (m.label[index({i, j, k})] == in.label) {
          const glm::dvec3 d = (glm::dvec3(i, j, k) - c) * m.grid.spacing;
          if (glm::dot(d, d) < best_d) {
            best_d = glm::dot(d, d);
            best = {i, j, k};
          }
        }
  return label_entry_[in.label] = m.grid.index_to_lps(glm::dvec3(best));
}

void Session::launch(ContrastInjection inj, std::string echo) {
  // The distance field on an encoder thread (a Dijkstra over the vessel voxels), then the GPU.
  asio::post(deps_.encoders, [self = shared_from_this(), inj, echo = std::move(echo)]() mutable {
    std::shared_ptr<const Bolus> b;
    try {
      b = std::make_shared<Bolus>(*self->vessels_, inj);
    } catch (const std::exception& e) {
      self->prepared();
      self->tell_all(protocol::error_event(std::nullopt, "bad_request", "inject", e.what()));
      return;
    }
    self->deps_.render.submit_frame([self, b, echo = std::move(echo)](Renderer& r) mutable {
      self->prepared();
      self->add_bolus(r, b, std::move(echo));
    });
  });
}

void Session::add_bolus(Renderer& r, const std::shared_ptr<const Bolus>& b, std::string echo) {
  if (!volume_) return;  // the session ended meanwhile
  const int gl = volume_->entry().gl_id;
  try {
    if (boluses_.size() >= std::size_t(kMaxBoluses))
      throw std::invalid_argument("at most " + std::to_string(kMaxBoluses) +
                                  " injections may overlap; wait for one to wash out");
    if (!r.has_vessels(gl)) r.set_vessels(gl, *vessels_);
    const glm::dvec3 f = vessels_->grid.lps_to_index(b->injection().tip_lps);
    const glm::ivec3 tip{int(std::lround(f.x)), int(std::lround(f.y)), int(std::lround(f.z))};
    auto site =
        std::find_if(sites_.begin(), sites_.end(), [&](const Site& x) { return x.tip == tip; });
    if (site == sites_.end()) {
      // Sites no bolus uses any more make room first.
      std::erase_if(sites_, [&](const Site& x) {
        const bool unused = std::none_of(boluses_.begin(), boluses_.end(),
                                         [&](const ActiveBolus& a) { return a.gpu.site == x.id; });
        if (unused) r.remove_bolus_site(gl, x.id);
        return unused;
      });
      // A fair share: the volume's other sessions keep sites of their own.
      if (int(sites_.size()) >= kMaxSitesPerSession)
        throw std::invalid_argument("a session may fill from at most " +
                                    std::to_string(kMaxSitesPerSession) +
                                    " injection sites at once; wait for a bolus to wash out");
      sites_.push_back({r.add_bolus_site(gl, b->distance_mm()), tip});
      site = sites_.end() - 1;
    }
    const ContrastInjection& in = b->injection();
    const BolusModel& m = b->model();
    boluses_.push_back({IodineBolus{site->id, in.start_s, m.flow_speed_mm_s, b->peak_mg_ml(),
                                    b->tau_peak_s(), m.alpha},
                        in.start_s + b->max_distance_mm() / m.flow_speed_mm_s + b->washout_s()});
  } catch (const std::exception& e) {
    FLUORO_LOG(warn, "session " << id_ << ": injection not rendered: " << e.what());
    tell_all(protocol::error_event(std::nullopt, "bad_request", "inject",
                                   std::string(e.what()) + " (" + echo + ")"));
  }
}

void Session::tell_all(const std::string& event) {
  std::vector<std::shared_ptr<Subscriber>> subs;
  {
    std::lock_guard lock(mutex_);
    for (auto& w : subs_)
      if (auto sub = w.lock()) subs.push_back(sub);
  }
  for (auto& sub : subs) sub->event(event);
}

void Session::update(const protocol::SessionSpec& spec) {
  if (spec.volume && *spec.volume != volume_id())
    throw ApiError(ErrorCode::bad_request, "volume",
                   "a session's volume is fixed; create a new session for another");
  bool retime;
  {
    std::lock_guard lock(mutex_);
    const SessionState s = merged(state_, spec);
    check_cost(s, dims_, deps_.limits);
    retime = s.fps != state_.fps;
    set_state(s);
  }
  if (retime) asio::post(strand_, [self = shared_from_this()] { self->timer_.cancel(); });
}

void Session::set_state(const SessionState& s) {
  // Fluoroscopy time runs while the pedal is down in pedal mode.
  const auto pedalled = [](const SessionState& x) {
    return x.stream == protocol::StreamMode::pedal && x.pedal;
  };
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

void Session::release_volume(Renderer& r) {
  if (volume_)
    for (const Site& x : sites_) {
      try {
        r.remove_bolus_site(volume_->entry().gl_id, x.id);
      } catch (const std::exception&) {  // the volume is gone already: nothing to free
      }
    }
  sites_.clear();
  boluses_.clear();
  volume_.reset();
}

Session::Join Session::subscribe(const std::shared_ptr<Subscriber>& s) {
  std::lock_guard lock(mutex_);
  if (stopped_) return Join::ended;
  std::erase_if(subs_, [](const auto& w) { return w.expired(); });
  if (int(subs_.size()) >= deps_.limits.max_connections) return Join::full;
  subs_.push_back(s);
  return Join::ok;
}

void Session::prepared() {
  std::lock_guard lock(mutex_);
  --injections_preparing_;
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
      // Cumulative, as a C-arm console shows them; approximate (docs/PHYSICS.md, "Detector and
      // dose").
      {"air_kerma_mgy", air_kerma_ugy_ / 1000.0},
      {"dap_gy_cm2", dap_ugy_cm2_ / 1e6},
      {"dose_model",
       "one pulse per frame at the tube's kVp, mA and pulse width; reference air kerma at the IRP"},
      {"beam",
       {{"kvp", s.tube.kvp},
        {"ma", s.tube.ma},
        {"pulse_ms", s.tube.pulse_ms},
        {"al_mm", s.tube.al_mm},
        {"cu_mm", s.tube.cu_mm},
        {"polychromatic", s.tube.polychromatic},
        {"abc", s.tube.abc},
        {"abc_signal_ratio", abc_ratio_}}},
      {"effects",
       {{"noise", s.noise},
        {"blur_px", s.blur_px},
        {"scatter_spr", s.scatter_spr},
        {"collimation",
         {s.collimation.left, s.collimation.right, s.collimation.top, s.collimation.bottom}}}},
      {"subtraction", protocol::to_string(s.subtraction)},
      {"active_boluses", active_boluses_},
      {"injections", inj},
      {"last_error", last_error_},
      {"ws", "/v1/sessions/" + id_ + "/ws"},
      {"mjpeg", "/v1/sessions/" + id_ + "/mjpeg"},
  };
  return protocol::dump(j);
}

}  // namespace fluoro::server
