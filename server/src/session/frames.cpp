// A session's frame path (session.h; the conductor, Session::render, is in session.cpp): the
// plan through the simulation's frame function (sim/frame.h) and the scheduler's level, the
// draw (in bands of rows beside other sessions), the dose and the ABC, then on an encoder the
// detector chain, subtraction, the run, the payloads and the frame's events.
#include <algorithm>
#include <optional>
#include <vector>

#include <boost/asio/post.hpp>

#include "../errors.h"
#include "../log.h"
#include "../metrics.h"
#include "fluoro/protocol/json_text.h"
#include "fluoro/sim/frame.h"
#include "fluoro/sim/payload.h"
#include "session_frame.h"

namespace fluoro::server {
namespace asio = boost::asio;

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

Session::Frame Session::plan() {
  Frame f;
  {
    std::lock_guard lock(mutex_);  // the latest state wins: read when the render starts
    f.s = state_;
  }
  // JPEG's quality under a congested viewer's link (jpeg_quality.h): in the frame's own state,
  // so that a still frame at another quality is not taken for this one.
  f.s.display.jpeg_quality = jpeg_quality_.quality(f.s.display.jpeg_quality, Clock::now());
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
  f.level = scheduler_.level(e.id, s, full, f.projection, boluses || full.motion.active(), f.t0);
  if (!f.level.changing) ++frames_still_;  // at rest: full quality (the lock-in's measure)
  f.key =
      FrameKey{f.projection, f.level.settings, s.display, s.effects, f.wants.message, f.wants.jpeg};
  // The ABC measures every frame, so its frames are rendered (or reused by the renderer) too;
  // the temporal filter's frames keep settling after the C-arm stops.
  const bool dynamic = s.effects.noise || boluses || s.subtraction != protocol::Subtraction::off ||
                       s.tube.abc || full.motion.active() || s.effects.temporal_filter > 0;
  // A recorded frame needs its pixels (the renderer may still reuse its image).
  const bool may_repeat = !dynamic && !s.recording();
  if (may_repeat) f.still = stills_.find(f.key);
  if (!f.still && !f.level.changing && scheduler_.bands(s, f.level, f.projection) > 1) {
    f.refine = scheduler_.claim_refine();
    if (!f.refine) {
      // Another session's full frame is in bands: this one stays at the level it would move
      // at, its last frame repeated when that was it (its cheap frame at this pose, just
      // rendered).
      f.level = scheduler_.moving_level(e.id, s, full);
      f.key.settings = f.level.settings;
      if (may_repeat) f.still = stills_.find(f.key);
    }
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
  if (f.bands == 0) f.bands = scheduler_.bands(f.s, f.level, f.projection);
  if (f.bands == 1) {
    f.result = r.render(id, f.projection, f.level.settings);
  } else {
    const int rows = f.projection.detector.rows, cols = f.projection.detector.cols;
    const int first = rows * f.band / f.bands, next = rows * (f.band + 1) / f.bands;
    RenderResult part = r.render(id, f.projection, f.level.settings, RowBand{first, next - first});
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
  if (f.s.adaptive && !f.result.reused)
    scheduler_.report(f.result.render_ms + f.result.readback_ms);
  return true;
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
  if (!f.still && !f.level.full_quality) deps_.metrics.frames_reduced++;
  deps_.metrics.render_seconds.observe(seconds(f.busy));
}

// Latest wins at the encoders too: a frame still waiting for one when a newer frame arrives is
// dropped unless a run records it. Where encoding is slower than rendering (1024² with noise),
// frames would otherwise queue in the pool without bound, seconds of them, each one encoded
// only for the viewers to find a newer one sent already. One job per frame posted; a job that
// finds nothing waiting (its frame was superseded) does nothing.
void Session::encode(Frame f) {
  std::size_t superseded = 0;
  {
    std::lock_guard lock(encode_mutex_);
    superseded = std::erase_if(waiting_, [](const Frame& w) { return !w.s.recording(); });
    waiting_.push_back(std::move(f));
  }
  for (std::size_t k = 0; k < superseded; ++k) count_dropped();
  asio::post(deps_.encoders, [self = shared_from_this()] {
    std::optional<Frame> next;
    {
      std::lock_guard lock(self->encode_mutex_);
      if (self->waiting_.empty()) return;
      next.emplace(std::move(self->waiting_.front()));
      self->waiting_.erase(self->waiting_.begin());
    }
    self->finish(*next);
  });
}

void Session::finish(Frame& f) {
  const auto t = Clock::now();
  const sim::SessionState& s = f.s;
  // A frame of an ended session that no run records goes nowhere: dropped before its noise and
  // encoding, so that frames queued behind slow encoders do not hold up a shutdown.
  if (!s.recording() && viewers_.closed()) return;
  auto out = std::make_shared<EncodedFrame>();
  out->number = f.number;
  out->fps = s.fps;
  const bool video = f.wants.message && s.display.format == protocol::PixelFormat::h264;
  protocol::FrameHeader h;
  try {
    if (!f.still) {
      sim::Developed d =
          sim::develop(std::move(f.result.line_integral), s, f.exposure, f.number, &history_);
      sim::EncodeOptions o{s.display.jpeg_quality, s.display.radiograph, d.window_lo, d.window_hi,
                           s.effects.noise};
      Image img = std::move(d.image);
      // The roadmap gathers contrast only: never where a device is now (with the PSF's reach).
      const RenderSettings& drawn = f.level.settings;
      std::vector<std::uint8_t> cover;
      if (s.subtraction == protocol::Subtraction::roadmap && drawn.devices.scene) {
        const DeviceScene& here = *drawn.devices.scene;
        cover = sim::device_cover(drawn.motion.active() ? moved_by(here, drawn.motion) : here,
                                  f.projection, 1.5 + 3 * s.effects.blur_px);
      }
      // A recorded run keeps the unsubtracted frame: a copy only where subtraction changes it.
      std::optional<Image> native;
      const double window_lo = o.window_lo, window_hi = o.window_hi;
      if (s.recording() && s.subtraction != protocol::Subtraction::off) native = img;
      Subtractor::Input in;
      in.mode = s.subtraction;
      in.projection = f.projection;
      in.full_quality = f.level.full_quality;
      in.noisy = s.effects.noise;
      in.n0 = f.exposure.pulse.photons_per_pixel;
      in.collimation = s.effects.collimation;
      in.cover = &cover;
      in.take = s.take;
      in.applied = s.applied;
      Subtractor::Shown shown = subtractor_.apply(std::move(img), in);
      img = std::move(shown.image);
      if (shown.window) {
        o.window_lo = (*shown.window)[0];
        o.window_hi = (*shown.window)[1];
      }
      const bool mask = shown.captured;
      if (s.recording()) record(f, native ? *native : img, window_lo, window_hi, mask);
      auto next = std::make_shared<StillFrame>();
      next->key = f.key;
      if (f.wants.message && video)
        next->grey = sim::display_grey(img, o);
      else if (f.wants.message)
        next->payload = sim::encode_payload(img, s.display.format, o);
      if (f.wants.jpeg)
        next->jpeg = f.wants.message && s.display.format == protocol::PixelFormat::jpeg
                         ? next->payload
                         : sim::encode_payload(img, protocol::PixelFormat::jpeg, o);
      stills_.keep(next);
      f.still = std::move(next);
    }
    out->jpeg = f.still->jpeg;
    if (s.moving_patient()) out->events.push_back(motion_event(f));
    if (s.devices)
      out->events.push_back(
          protocol::tips_event(f.number, s.last_seq,
                               sim::tip_pixels(*s.devices, f.projection, f.level.settings.motion)));
    h.format = s.display.format;
    h.frame = f.number;
    h.capture_us = micros(f.t1);
    h.last_seq = s.last_seq;
    h.render_us = micros(f.busy);
    h.width = std::uint32_t(s.detector.cols);
    h.height = std::uint32_t(s.detector.rows);
    h.projection = f.projection.matrix();
    auto finish_message = [&](const std::vector<std::uint8_t>& payload) {
      const auto t2 = Clock::now();
      h.encode_us = micros(t2 - t);
      h.payload_bytes = std::uint32_t(payload.size());
      out->message = protocol::encode(h);
      out->message.insert(out->message.end(), payload.begin(), payload.end());
      deps_.metrics.encode_seconds.observe(seconds(t2 - t));
    };
    if (video) {
      // The stream's pictures in frame order, handed to the viewers in that order too.
      sim::VideoOptions v;
      v.width = s.detector.cols;
      v.height = s.detector.rows;
      v.fps = s.fps;
      v.max_kbps = s.display.video_kbps;
      v.grain = s.effects.noise;
      const bool sent =
          video_.encode(f.number, f.still->grey.data(), v, [&](const sim::H264Encoder::Unit& u) {
            h.flags = u.key ? protocol::FrameHeader::kKeyFrame : 0;
            out->video = true;
            out->key = u.key;
            finish_message(u.bytes);
            return deliver(out);
          });
      if (!sent) count_dropped();
      return;
    }
    if (f.wants.message) video_.stop();
    // The JPEG's size for its quality's control: the message's, or the MJPEG stream's.
    const bool jpeg_message = f.wants.message && s.display.format == protocol::PixelFormat::jpeg;
    if (jpeg_message || !f.still->jpeg.empty())
      jpeg_quality_.encoded(s.display.jpeg_quality,
                            (jpeg_message ? f.still->payload : f.still->jpeg).size(), s.fps);
    finish_message(f.still->payload);
  } catch (const std::exception& e) {
    FLUORO_EVENT(warn, "encode_failed", session_fields(id_), "encode failed: " << e.what());
    return;
  }
  deliver(out);
}

bool Session::deliver(const std::shared_ptr<const EncodedFrame>& out) {
  if (!viewers_.deliver(out)) return false;
  ++frames_delivered_;
  return true;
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
  in.contrast = !f.level.settings.contrast.boluses.empty();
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

}  // namespace fluoro::server
