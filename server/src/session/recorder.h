// A session's recorded runs (docs/PROTOCOL.md, "Recorded runs"): while `record` is on, each
// pedal-down sequence (or, streaming continuously, each stretch with recording on) is a run,
// and so is each change of subtraction mode, detector matrix or display look. Frames are kept
// as the 16-bit display image of the native (unsubtracted) frame, in one window fixed at the
// run's first frame to arrive, so that a DSA run's masks subtract in the viewer as they did on
// the stream. The conversion to 16 bits runs outside the lock. Memory is bounded by a budget the
// whole server shares: when it is spent the session drops its own oldest finished run, and failing
// that the current run stops growing (truncated), as it does at dicom::kMaxRunFrames. With a
// RunStore (fluorod --state-dir) the frames' pixels go to its spool files instead, the budget is
// the disk's (the oldest file goes first), and each run is handed to the store, which keeps it as
// a DICOM file (and sends it on to a PACS), once its take has ended (settle) or when the session
// is gone: a node that dies keeps every run finished a second or two before. Encoder threads add
// frames (in any order: they are kept by frame number); io threads list and export; the server's
// housekeeping thread settles. One mutex, taken before the store's.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <deque>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "fluoro/dicom/run.h"
#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/image.h"
#include "fluoro/renderer/volume.h"
#include "fluoro/sim/run_header.h"
#include "fluoro/sim/state.h"

namespace fluoro::server {

// The bytes all sessions' runs may hold (fluorod --max-recording-mib).
struct RecordingBudget {
  explicit RecordingBudget(std::int64_t bytes) : cap(bytes) {}
  const std::int64_t cap;
  std::atomic<std::int64_t> used{0};
  bool take(std::int64_t n);  // false (and nothing taken) when it would pass the cap
  void give(std::int64_t n) { used -= n; }
};

class RunStore;

class Recorder {
 public:
  static constexpr std::size_t kMaxRuns = 16;  // per session; the oldest goes first

  // `identity`: whose runs these are (sim::run_identity); the study UID is the recorder's own.
  // `store`: where the frames go (null: memory), under the name `session`.
  // `runs_before`: the runs an earlier part of the session made (a record continued): this
  // one's are numbered after them.
  explicit Recorder(std::shared_ptr<RecordingBudget> budget, dicom::Identity identity = {},
                    std::shared_ptr<RunStore> store = nullptr, std::string session = "",
                    int runs_before = 0);
  ~Recorder();
  Recorder(const Recorder&) = delete;
  Recorder& operator=(const Recorder&) = delete;

  struct FrameIn {
    std::uint64_t number = 0;
    std::chrono::system_clock::time_point captured;
    const sim::SessionState* s = nullptr;  // the frame's state (s->take names its run)
    const Projection* projection = nullptr;
    const Image* native = nullptr;        // line integrals after the detector chain, unsubtracted
    double window_lo = 0, window_hi = 0;  // the shutters' window on p (0, 0: automatic)
    bool mask = false;                    // the subtractor took this frame as its mask
    bool contrast = false;                // a bolus was in this frame
    double air_kerma_mgy = 0, dap_gy_cm2 = 0;  // the session's totals after this frame's pulse
    double pulse_kerma_mgy = 0, pulse_dap_gy_cm2 = 0;  // one pulse's
  };
  void add(const FrameIn& f);

  // The session's take now (`recording`: whether it records into it). A run whose take ended
  // (another take, or this one no longer recording) and stayed ended for `grace` is handed to
  // the store: written as its file while the session goes on. A frame of its take that comes
  // later (an encoder thread behind by more than `grace`) is dropped. Without a store, nothing.
  void settle(std::uint64_t take, bool recording, std::chrono::steady_clock::time_point now,
              std::chrono::steady_clock::duration grace);
  const std::string& name() const { return session_; }  // the store's name for these runs

  struct Summary {
    int run = 0;          // 1, 2, ... in the session
    std::string started;  // ISO 8601 UTC
    int frames = 0;
    double duration_s = 0;
    protocol::Subtraction subtraction = protocol::Subtraction::off;
    int masks = 0;
    int cols = 0, rows = 0;
    double air_kerma_mgy = 0, dap_gy_cm2 = 0;
    std::int64_t bytes = 0;
    bool truncated = false;
    std::uint64_t take = 0;
    // The first and last frame's C-arm angles.
    std::string series_uid, sop_uid;  // its DICOM file's (a PACS has it by them)
    double primary_first_deg = 0, primary_last_deg = 0;
    double secondary_first_deg = 0, secondary_last_deg = 0;
    bool stored = true;  // its frames are held (false: dropped for the budget, or kMaxRuns)
  };
  // The runs held (recorded here, or kept in the store's files), oldest first.
  std::vector<Summary> list() const;
  const dicom::Identity& identity() const { return identity_; }  // with the study UID
  // Every run the session made, held or dropped, oldest first (the last kMaxHistory).
  std::vector<Summary> history() const;
  static constexpr std::size_t kMaxHistory = 1024;
  // The run numbered `run` as a DICOM dataset description, or nullopt (none, or kept: the
  // store's file has it). Reads a spooled run's frames (outside the lock): throws
  // std::runtime_error when the disk fails.
  std::optional<dicom::Run> run(int run) const;
  bool held(int run) const;  // it has frames, and run() gives it

 private:
  struct Stored;
  static Summary summary(const Stored& r);
  static dicom::Run exported(const Stored& r);  // frames without pixels when spooled
  std::shared_ptr<RecordingBudget> budget_;
  std::shared_ptr<RunStore> store_;
  std::string session_;
  dicom::Identity identity_;  // with the study UID: the session's runs are one study
  mutable std::mutex mutex_;
  std::deque<std::shared_ptr<Stored>> runs_;
  std::deque<Summary> dropped_;     // runs no longer held, as they were when dropped
  std::deque<Summary> kept_;        // runs handed to the store while the session went on
  std::uint64_t settled_take_ = 0;  // the last take handed over: a frame of it or before is late
  int next_run_ = 1;
  void drop_oldest();  // under mutex_: runs_.front() goes, its budget back, its summary kept
  // r's frames to the store to write (true), or its budget given back when it has none or the
  // store cannot take it (false).
  bool hand_over(Stored& r);
  std::vector<Summary> with_kept(std::vector<Summary> out) const;  // under mutex_: in order
  static void bound(std::deque<Summary>& d);                       // kMaxHistory
};

}  // namespace fluoro::server
