// A session: one C-arm on one volume, ticking at its own fixed rate (clock.h). Controls
// between ticks coalesce (a tick renders the latest state); finished frames go to the
// session's viewers (viewers.h), each of which keeps at most two unsent frames.
//
// The Session is the conductor: a frame is plan -> render -> account -> encode, and each piece
// of state has one owner:
//   state_, last_error_                    mutex_ (io threads apply controls; every frame reads)
//   the tick grid, the frame in flight     FrameClock (strand; atomics with the render thread)
//   subscribers                            Viewers (own leaf mutex; never held while calling out)
//   injections being accepted              Injections (io threads, own mutex)
//   boluses, sites, the scheduler          render thread only
//   (quality, bands), physiology, the
//   lease, the scene with a filling lumen
//   dose totals, ABC                       sim::ExposureMeter (render thread writes, leaf mutex)
//   mask and roadmap                       Subtractor (encoder threads, leaf mutex)
//   the last still frame                   StillCache (leaf mutex)
//   the H.264 encoder and its key frames   VideoStream (encoder threads; calls Viewers under it)
//   recorded runs                          Recorder (encoder threads add, io threads read; leaf)
//   irradiation events, devices used       SessionRecord (strand adds pulses; leaf)
//   counters                               atomics
// Lock order: mutex_, then Injections' (apply holds the state while it accepts an injection);
// VideoStream's, then Viewers' (a unit is delivered under it; Subscriber::frame only posts).
// Every other lock is a leaf: nothing else is locked or called out under it.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <boost/asio/thread_pool.hpp>

#include "../volumes.h"
#include "clock.h"
#include "contrast.h"
#include "fluoro/protocol/messages.h"
#include "fluoro/sim/exposure.h"
#include "fluoro/sim/frame.h"
#include "fluoro/sim/physiology.h"
#include "fluoro/sim/state.h"
#include "jpeg_quality.h"
#include "quality.h"
#include "record.h"
#include "recorder.h"
#include "scheduler.h"
#include "stills.h"
#include "subtractor.h"
#include "video_stream.h"
#include "viewers.h"

namespace fluoro::server {

class RenderService;
struct Metrics;

struct SessionDeps {
  boost::asio::io_context& ioc;
  RenderService& render;
  boost::asio::thread_pool& encoders;
  Metrics& metrics;
  double idle_s;  // no subscriber this long: on_idle is called
  std::function<void(const std::string& id)> on_idle;
  QualityMemory* quality_memory;
  std::shared_ptr<FrameDemand> demand;  // the render thread's, shared by the server's sessions
  sim::SessionLimits limits;
  std::shared_ptr<RecordingBudget> recording;  // shared by the server's sessions
  bool runs_patient_identity = false;          // fluorod --runs-identity patient
  std::shared_ptr<RunStore> runs;              // --state-dir's runs (null: in memory)
};

class Session : public std::enable_shared_from_this<Session> {
 public:
  using Clock = std::chrono::steady_clock;
  // owner: the principal's name (auth.h) that created it; others (but operators) never see it.
  // before: the earlier part of the session it continues (its node lost; record.h).
  Session(std::string id, SessionDeps deps, std::shared_ptr<VolumeRegistry::Lease> volume,
          sim::SessionState initial, std::string owner = "",
          const std::shared_ptr<const Continued>& before = nullptr);
  ~Session();

  void start();                          // begins ticking
  void stop(const std::string& reason);  // tells subscribers, stops ticking

  // A validated control message applied to the state. Throws ApiError when the merged state
  // is invalid (SOD >= SID, an unknown label); nothing is applied then. Returns the ack event.
  std::string apply(const protocol::Control& c);
  // A PATCH: throws ApiError and applies nothing when any field is refused.
  void update(const protocol::SessionSpec& spec);

  // ok, or why not: the session has ended (the caller says "closing" and closes), or it has
  // --max-session-connections subscribers already.
  using Join = Viewers::Join;
  // A viewer that joins needs a key frame to start from (h264).
  Join subscribe(const std::shared_ptr<Subscriber>& s) {
    const Join j = viewers_.join(s);
    if (j == Join::ok && s->wants_message()) video_.want_key();
    return j;
  }
  // A viewer lost a frame of the h264 stream (latest-wins replaced it): it waits for an IDR.
  void want_keyframe() { video_.want_key(); }
  // Its link is slower than the stream (it lost a frame of `video` or not): the h264 ceiling,
  // or the JPEG quality, drops to what it carries.
  void congested(const Subscriber* s, double measured_kbps, bool video) {
    if (video)
      video_.congested(s, measured_kbps);
    else
      jpeg_quality_.congested(s, measured_kbps);
  }
  void unsubscribe(const Subscriber* s) {
    viewers_.leave(s);
    video_.forget(s);
    jpeg_quality_.forget(s);
  }
  void count_dropped();  // a subscriber replaced an unsent frame

  // Render thread: drops the volume lease of a stopped session (and its contrast sites), after
  // any frame job of it that was queued, so the volume is free (deletable, evictable) once this
  // has run.
  void release_volume(Renderer& r);

  const std::string& id() const { return id_; }
  const std::string& owner() const { return owner_; }
  const std::string& volume_id() const { return volume_id_; }
  int subscribers() const { return viewers_.count(); }
  std::string describe() const;                 // JSON: settings, counters, injections
  nlohmann::json record() const;                // its record (record.h), live or ended
  bool live() const { return record_.live(); }  // not stopped yet
  // Its record's id: its own, or that of the session it continues (record.h).
  const std::string& record_id() const { return record_.id(); }
  const Recorder& runs() const { return recorder_; }
  // Whether run `r` of the list is still growing (the session records into it now).
  bool recording_into(const Recorder::Summary& r) const;
  // Hands the runs whose take ended a second ago to the run store (Recorder::settle): called
  // each second by the server's housekeeping thread.
  void settle_runs();

 private:
  struct Frame;  // one frame from its plan to its message (session.cpp)

  // Strand.
  void tick();
  // Render thread: the four steps of a frame.
  void render(Renderer& r);
  Frame plan();
  // Renders f, or its next band of rows; false while bands remain (the frame is then parked in
  // banded_ and the session queued again, behind the other sessions' frames).
  bool draw(Renderer& r, Frame& f);
  void account(Frame& f);
  void encode(Frame f);
  void submit();  // queues render() on the render thread
  void render_failed(const std::exception& e);
  // Encoder threads: the frame's payloads (unless still) and its message, to the viewers.
  void finish(Frame& f);
  // To the viewers, counted; false when none took it (closed, or a later frame went out).
  bool deliver(const std::shared_ptr<const EncodedFrame>& out);
  // Encoder threads: a recorded frame (unsubtracted, with the shutters' window) to its run.
  void record(const Frame& f, const Image& native, double window_lo, double window_hi, bool mask);
  std::string motion_event(const Frame& f) const;  // the frame's signals (breathing, heartbeat)
  // Contrast off the io threads: the distance field (encoder pool), then its GPU site.
  void prepare(Injections::Accepted a);

  // Under mutex_: the new state, the record's beam breaks and devices, and the run frames go into
  // (a new take when recording starts or a run's kind changes). True when a DSA run began: it takes
  // a new mask.
  bool set_state(const sim::SessionState& s);
  // Under mutex_: an injection through the catheter in.device, its bolus delayed by the lumen's
  // fill and the fill recorded in s. Throws ApiError naming "device".
  Injections::Accepted inject_through(sim::SessionState& s, const protocol::Control& c,
                                      const protocol::Injection& in, double t_s);
  // Render thread: the frame's device scene at t_s, the state's own unless a lumen is filling
  // (then one per change of the fill, the same object once it is full).
  std::shared_ptr<const DeviceScene> frame_devices(const sim::SessionState& s, double t_s);
  double seconds_since_start() const;

  const std::string id_;
  SessionDeps deps_;
  const std::string owner_;
  const glm::ivec3 dims_;                          // the volume's, for the cost check
  std::shared_ptr<VolumeRegistry::Lease> volume_;  // render thread only after construction
  const std::string volume_id_;
  const Clock::time_point created_;

  mutable std::mutex mutex_;  // guards state_ and last_error_
  sim::SessionState state_;
  std::string last_error_;

  FrameClock clock_;
  Viewers viewers_;
  Injections injections_;
  Subtractor subtractor_;
  sim::TemporalFilter history_;  // effects.temporal_filter's last frame (encoders; a leaf lock)
  StillCache stills_;
  VideoStream video_;
  JpegQuality jpeg_quality_;
  sim::ExposureMeter exposure_;
  Recorder recorder_;
  SessionRecord record_;
  // Render thread only.
  Boluses boluses_;
  FrameScheduler scheduler_;       // the quality level, bands and the refine slot
  std::unique_ptr<Frame> banded_;  // a full-quality frame part rendered (issue 14)
  // Frames handed to the encoder pool and not yet taken by an encoder, oldest first (encode()).
  std::mutex encode_mutex_;
  std::vector<Frame> waiting_;
  sim::Physiology physiology_;
  struct LumenScene {
    std::shared_ptr<const DeviceScene> base, scene;  // the state's scene, and it with lumens
    std::vector<double> filled_mm;
  } lumen_scene_;

  std::atomic<std::uint64_t> frames_rendered_{0}, frames_still_{0}, frames_delivered_{0},
      frames_dropped_{0}, ticks_skipped_{0};
  std::atomic<int> active_boluses_{0};  // boluses the last frame rendered (describe)
};

}  // namespace fluoro::server
