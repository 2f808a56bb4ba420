// A session: one C-arm on one volume, ticking at its own fixed rate from a steady clock.
// Controls between ticks coalesce (a tick renders the latest state); a tick that finds the
// session's previous frame still waiting for the render thread is skipped, never queued.
// Finished frames go to the session's subscribers (WebSocket and MJPEG connections), each of
// which keeps at most two unsent frames.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/strand.hpp>
#include <boost/asio/thread_pool.hpp>

#include "encode.h"
#include "fluoro/protocol/messages.h"
#include "fluoro/renderer/adaptive_quality.h"
#include "fluoro/renderer/contrast.h"
#include "fluoro/renderer/detector.h"
#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/renderer.h"
#include "volumes.h"

namespace fluoro::server {

class RenderService;
struct Metrics;

// One frame, encoded once and shared by every subscriber.
struct EncodedFrame {
  std::uint64_t number = 0;
  std::vector<std::uint8_t> message;  // WebSocket binary message: header + payload (session format)
  std::vector<std::uint8_t> jpeg;     // for MJPEG subscribers (empty when none)
};

class Subscriber {
 public:
  virtual ~Subscriber() = default;
  // Called from any thread; must not block (post to the connection's strand).
  virtual void frame(std::shared_ptr<const EncodedFrame> f) = 0;
  virtual void event(std::string json) = 0;
  virtual void end(std::string reason) = 0;            // the session is over: close after telling
  virtual bool wants_message() const { return true; }  // the session-format message
  virtual bool wants_jpeg() const { return false; }    // MJPEG parts
};

// The X-ray tube (docs/PHYSICS.md): its settings, the beam model and the brightness control.
struct TubeState {
  double kvp = 80, ma = 10, pulse_ms = 8, al_mm = 2.5, cu_mm = 0.1;
  bool polychromatic = false;  // the spectral render; off: one effective energy (the mean)
  bool abc = false;            // automatic brightness control (drives kvp and ma)
  bool operator==(const TubeState&) const = default;
};

struct SessionState {
  CArmPose pose;
  Detector detector{300.0, 300.0, 512, 512};
  Method method = Method::raymarch;
  double fps = 30;
  protocol::PixelFormat format = protocol::PixelFormat::jpeg;
  protocol::StreamMode stream = protocol::StreamMode::continuous;
  bool pedal = false;
  int jpeg_quality = 85;
  bool radiograph = false;
  bool adaptive = true;  // AdaptiveQuality while the C-arm moves
  TubeState tube;
  // Detector-side effects (detector.h, Acquisition), each off by default.
  bool noise = false;
  double blur_px = 0, scatter_spr = 0;
  Collimation collimation;
  protocol::Subtraction subtraction = protocol::Subtraction::off;
  std::uint64_t last_seq = 0;  // the last control message applied
};

// The render settings of a state without contrast: its method and its tube's beam (the
// effective energy through the HU table, or the spectral channels when polychromatic).
RenderSettings beam_settings(const SessionState& s);

// What AdaptiveQuality has measured, per scene (volume, detector, method), so a new session
// starts from its neighbours' measurements. Render thread only.
using QualityMemory = std::map<std::string, std::vector<double>>;

// The per-session limits (fluorod's flags; docs/SECURITY.md).
struct SessionLimits {
  double max_samples = 4.3e9;    // rays x samples per GPU frame
  double max_cpu_samples = 3e8;  // rays x voxel crossings per CPU frame
  int max_connections = 8;       // WebSocket + MJPEG subscribers
};
// Refuses (ApiError bad_request, field "detector") a state whose frames cost more than the
// limits on a volume of these dimensions: rays x samples, the samples a ray takes through the
// volume's diagonal at the method's default step (siddon: its voxel crossings).
void check_cost(const SessionState& s, glm::ivec3 dims, const SessionLimits& limits);

struct SessionDeps {
  boost::asio::io_context& ioc;
  RenderService& render;
  boost::asio::thread_pool& encoders;
  Metrics& metrics;
  double idle_s;  // no subscriber this long: on_idle is called
  std::function<void(const std::string& id)> on_idle;
  QualityMemory* quality_memory;
  SessionLimits limits;
};

// What a frame's pixels depend on: equal keys give equal payloads, so a C-arm that has not
// moved costs neither a render nor an encode. Frames that change with time (noise, a bolus,
// subtraction) are never still.
struct FrameKey {
  Projection projection;
  RenderSettings settings;
  protocol::PixelFormat format;
  int jpeg_quality;
  bool radiograph, message, jpeg;
  Collimation collimation;  // the static detector effects
  double blur_px, scatter_spr;
  bool operator==(const FrameKey&) const = default;
};
struct StillFrame {
  FrameKey key;
  std::vector<std::uint8_t> payload, jpeg;
};

class Session : public std::enable_shared_from_this<Session> {
 public:
  // owner: the principal's name (auth.h) that created it; others (but operators) never see it.
  Session(std::string id, SessionDeps deps, std::shared_ptr<VolumeRegistry::Lease> volume,
          SessionState initial, std::string owner = "");
  ~Session();

  void start();                          // begins ticking
  void stop(const std::string& reason);  // tells subscribers, stops ticking

  // A validated control message applied to the state. Throws ApiError when the merged state
  // is invalid (SOD >= SID, an unknown label); nothing is applied then. Returns the ack event.
  std::string apply(const protocol::Control& c);
  // A PATCH: throws ApiError and applies nothing when any field is refused.
  void update(const protocol::SessionSpec& spec);
  // The settings a spec gives on top of `base` (POST /v1/sessions and PATCH); throws ApiError.
  static SessionState merged(SessionState base, const protocol::SessionSpec& spec);

  // ok, or why not: the session has ended (the caller says "closing" and closes), or it has
  // --max-session-connections subscribers already.
  enum class Join { ok, ended, full };
  Join subscribe(const std::shared_ptr<Subscriber>& s);
  void unsubscribe(const Subscriber* s);
  void count_dropped();  // a subscriber replaced an unsent frame

  // Render thread: drops the volume lease of a stopped session (and its contrast sites), after
  // any frame job of it that was queued, so the volume is free (deletable, evictable) once this
  // has run.
  void release_volume(Renderer& r);

  const std::string& id() const { return id_; }
  const std::string& owner() const { return owner_; }
  const std::string& volume_id() const { return volume_id_; }
  int subscribers() const;
  std::string describe() const;  // JSON: settings, counters, injections

 private:
  void schedule();
  void tick();
  void render(Renderer& r);
  void deliver(std::shared_ptr<EncodedFrame> f);
  bool streaming() const;                 // under mutex_
  void set_state(const SessionState& s);  // under mutex_: the new state, and the pedal clock
  // Contrast: the tip an injection starts from (throws ApiError), then off the io threads the
  // distance field (encoder pool) and its GPU site (render thread).
  glm::dvec3 injection_tip(const protocol::Injection& in);
  void launch(ContrastInjection inj, std::string echo);
  void prepared();  // an injection's distance field is done (or failed)
  void add_bolus(Renderer& r, const std::shared_ptr<const Bolus>& b, std::string echo);
  void tell_all(const std::string& event);  // an event to every subscriber
  // Encoder threads: the detector chain and subtraction for one frame.
  // full_quality: not one of AdaptiveQuality's cheaper levels (only those make a mask).
  Image finish_frame(Image p, const SessionState& s, const Projection& proj,
                     double photons_per_pixel, std::uint64_t number, bool full_quality,
                     EncodeOptions& o);

  const std::string id_;
  SessionDeps deps_;
  const std::string owner_;
  const glm::ivec3 dims_;                          // the volume's, for the cost check
  std::shared_ptr<VolumeRegistry::Lease> volume_;  // render thread only after construction
  const std::string volume_id_;
  const std::vector<int> labels_;                   // the volume's vessel labels
  const std::shared_ptr<const VesselMap> vessels_;  // and their map (null: none)
  boost::asio::strand<boost::asio::io_context::executor_type> strand_;
  boost::asio::steady_timer timer_;
  const std::chrono::steady_clock::time_point created_;
  std::chrono::steady_clock::time_point next_tick_;

  mutable std::mutex mutex_;  // guards everything below
  SessionState state_;
  bool stopped_ = false;
  std::vector<std::weak_ptr<Subscriber>> subs_;
  std::chrono::steady_clock::time_point idle_since_;
  std::vector<std::string>
      injections_;                // the last kKeptInjections accepted (JSON), echoed in describe()
  int injections_preparing_ = 0;  // distance fields queued or being computed (bounded)
  double pedal_s_ = 0;            // fluoroscopy time: seconds streamed under the pedal
  std::optional<std::chrono::steady_clock::time_point> pedal_since_;
  std::uint64_t frames_rendered_ = 0, frames_delivered_ = 0, frames_dropped_ = 0,
                ticks_skipped_ = 0;
  std::uint64_t last_delivered_ = 0;
  std::string last_error_;
  std::shared_ptr<const StillFrame> last_frame_;
  double air_kerma_ugy_ = 0, dap_ugy_cm2_ = 0;  // cumulative dose readout
  std::map<int, glm::dvec3> label_entry_;       // injection point of each label (computed once)
  bool mask_requested_ = false;                 // a "mask" control: recapture on the next frame
  int active_boluses_ = 0;                      // boluses the last frame rendered (describe)
  double abc_ratio_ = 0;                        // the ABC's last measured / target signal (0: off)

  std::mutex subtraction_mutex_;  // encoder threads: the mask, the roadmap
  std::shared_ptr<const Image> mask_;
  std::optional<Projection> mask_projection_;
  Image roadmap_;

  std::atomic<bool> in_flight_{false};    // a frame is queued or rendering
  std::atomic<bool> missed_tick_{false};  // a tick found one in flight: render again right after
  // Render thread only:
  AdaptiveQuality quality_{1000.0 / 30};
  double quality_fps_ = 0;  // the fps and scene quality_ was made for
  std::string quality_scene_;
  std::optional<Projection> last_projection_;
  struct DoseKey {
    double sid_mm, sod_mm;
    Detector detector;
    TubeState tube;
    Collimation collimation;
    bool operator==(const DoseKey&) const = default;
  };
  struct ActiveBolus {
    IodineBolus gpu;
    double end_s;  // the bolus has washed out of every voxel
  };
  std::vector<ActiveBolus> boluses_;
  struct Site {
    int id;
    glm::ivec3 tip;  // voxel
  };
  std::vector<Site> sites_;                           // this session's distance fields on the GPU
  std::optional<std::pair<DoseKey, DoseRate>> dose_;  // per-frame dose for the current geometry
};

}  // namespace fluoro::server
