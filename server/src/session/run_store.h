// Recorded runs on disk (fluorod --state-dir DIR): DIR/runs/<session>/<run>.dcm, one DICOM file
// a finished run, kept across restarts. --max-recording-mib is then the disk's budget: the
// finished files and the frames of the runs still recorded, which a Recorder spools to
// <run>.spool beside them (so that no run has to fit in memory). When a frame finds the budget
// spent, the oldest finished file goes first (evict_oldest), then the session's own oldest run
// (the Recorder's to drop). A run is handed over when its take has ended or its session is gone
// (finish), and written on a thread of the store's own: no session, io thread or encoder waits
// for the disk.
// At the start the store counts the files there, removes what a node killed mid-run left (its
// spools, half-written files) and, when the budget was lowered, the oldest files past it. Names
// are checked and links never followed. One leaf mutex.
#pragma once

#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "fluoro/dicom/run.h"

namespace fluoro::server {

struct RecordingBudget;

class RunStore {
 public:
  // Makes DIR/runs when need be. Throws std::runtime_error naming the folder when it cannot,
  // or when it is a link.
  // on_file: told of each file written (on the store's thread), e.g. to send it to a PACS.
  using OnFile = std::function<void(const std::string& session, int run, const std::string& path)>;
  RunStore(const std::string& state_dir, std::shared_ptr<RecordingBudget> budget,
           OnFile on_file = {});
  ~RunStore();  // writes every run it was handed, then stops
  RunStore(const RunStore&) = delete;
  RunStore& operator=(const RunStore&) = delete;

  // The frames of one run being recorded: fixed-size slots in a file of its own, removed with
  // the spool unless finish() took it.
  class Spool {
   public:
    Spool(std::string path, int fd, std::size_t frame_bytes);
    ~Spool();
    Spool(const Spool&) = delete;
    Spool& operator=(const Spool&) = delete;
    // Throws std::runtime_error naming the file (a full disk, an I/O error).
    void write(std::uint32_t slot, const std::vector<std::uint16_t>& pixels);
    void release();  // closes the file until the next write (a finished run's)
    // A descriptor of its own for reading the slots, valid after the file is removed; -1 and
    // errno when it cannot be opened.
    int open_for_reading() const;
    std::size_t frame_bytes() const { return frame_bytes_; }
    const std::string& path() const { return path_; }

   private:
    std::string path_;
    int fd_;
    std::size_t frame_bytes_;
  };
  // A new spool for `session`'s run `run`. Throws std::runtime_error naming the file.
  std::unique_ptr<Spool> spool(const std::string& session, int run, std::size_t frame_bytes);
  // Frame slots read from a descriptor of open_for_reading() (closed after). Throws naming `path`.
  static std::vector<std::shared_ptr<const std::vector<std::uint16_t>>> read_frames(
      int fd, const std::string& path, const std::vector<std::uint32_t>& slots,
      std::size_t frame_bytes);

  // A finished run (its take ended, or its session gone): `run` as its export describes it (frames
  // without pixels; frame k in the spool's slot slots[k]), `bytes` of the budget its spool holds.
  // Written to <run>.dcm on the store's thread; the spool's bytes are given back, the file's taken.
  void finish(const std::string& session, dicom::Run run, std::vector<std::uint32_t> slots,
              std::unique_ptr<Spool> spool, std::int64_t bytes);

  // A session is ending: its runs read as being written until its Recorder has handed them
  // all over (ended, when it is gone).
  void ending(const std::string& session);
  void ended(const std::string& session);

  enum class Has { none, writing, file };
  // Where `session`'s run `run` is; `path` set when it is a file.
  Has has(const std::string& session, int run, std::string* path = nullptr) const;
  // The oldest finished file removed and its bytes given back; false when there is none.
  bool evict_oldest();
  std::uint64_t write_errors() const;
  void count_write_error();  // a spool's write that failed (its Recorder's)
  std::size_t files() const;

  // A session id as a folder name: [A-Za-z0-9_-], 1 to 100 characters.
  static bool valid_name(const std::string& session);

 private:
  struct Job {
    std::string session;
    dicom::Run run;
    std::vector<std::uint32_t> slots;
    std::unique_ptr<Spool> spool;
    std::int64_t bytes = 0;
  };
  using Key = std::pair<std::string, int>;
  struct File {
    std::string path;
    std::int64_t bytes = 0;
    std::uint64_t age = 0;  // the order they were made in
  };
  void scan();
  void work();
  void write(Job& job);
  std::string folder(const std::string& session) const;  // made when need be

  std::string dir_;  // DIR/runs
  std::shared_ptr<RecordingBudget> budget_;
  OnFile on_file_;
  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::deque<Job> jobs_;
  std::set<Key> writing_;
  std::set<std::string> ending_;
  std::map<Key, File> files_;
  std::map<std::uint64_t, Key> by_age_;
  std::uint64_t next_age_ = 0;
  std::uint64_t write_errors_ = 0;
  bool stopping_ = false;
  std::thread worker_;  // last: started when the rest is ready
};

}  // namespace fluoro::server
