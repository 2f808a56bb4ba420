// Recorded runs and dose reports sent to a PACS (fluorod --pacs URL): DICOMweb STOW-RS, one
// POST URL/studies of one application/dicom part an object. The objects wait in a queue on disk,
// DIR/pacs (--state-dir), written whole and then renamed, bounded by --pacs-queue-mib (past it the
// oldest are dropped, logged and counted), and go out oldest first on a thread of the sender's
// own: a PACS that is down, slow (no answer in 10 s) or answers garbage gets the object again after
// a back-off (1 s doubling to 60 s), so that nothing queued is lost once it returns, across
// restarts too. An object the PACS refuses for good (a 4xx other than 408 and 429, or a failed
// SOP in its answer) is dropped, logged and counted: sending it again would not help. One mutex.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

namespace fluoro::server {

class PacsSender {
 public:
  // url: http(s)://host:port/path of the DICOMweb root. Throws std::runtime_error naming the
  // folder or the URL when they cannot be used.
  PacsSender(const std::string& url, const std::string& state_dir, std::int64_t max_bytes);
  ~PacsSender();  // what was handed over is queued on disk first; the rest waits for the next start
  PacsSender(const PacsSender&) = delete;
  PacsSender& operator=(const PacsSender&) = delete;

  // An object made on the sender's thread (a dose report), named for the log and the queue.
  void send(const std::string& name, std::function<std::string()> make);
  // A file kept elsewhere (a run the run store wrote): linked into the queue, or copied.
  void send_file(const std::string& name, const std::string& path);

  // The instance `sop` of series `series` of study `study` as the PACS keeps it (WADO-RS
  // retrieve; the first part of its multipart answer), on the caller's thread, within 10 s.
  // nullopt when the PACS has none, or a UID is not one (digits and dots, 64 at most: nothing
  // else goes into the URL). Throws std::runtime_error when the PACS cannot be asked or answers
  // with anything but that instance as a DICOM file.
  std::optional<std::string> retrieve(const std::string& study, const std::string& series,
                                      const std::string& sop) const;

  struct Counts {
    std::uint64_t sent = 0, failures = 0, dropped = 0;  // objects; attempts that failed
    std::int64_t queued_bytes = 0;
    std::size_t queued = 0;
  };
  Counts counts() const;

 private:
  struct Queued {
    std::string path;
    std::int64_t bytes = 0;
  };
  void scan();
  void work();
  void make_pending();  // turns send()'s jobs into queued files (the thread's)
  void enqueue(const std::string& name, const std::string& bytes, const std::string& link_from);
  // true: stored; false: refused for good (dropped); throws when it is to be tried again.
  bool post(const Queued& q);
  std::string base_, target_;  // "http://host:port", "/path/studies"
  std::string dir_;            // DIR/pacs
  std::int64_t max_bytes_;
  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::deque<std::pair<std::string, std::function<std::string()>>> pending_;
  std::deque<Queued> queue_;  // oldest first
  std::uint64_t next_ = 0;    // the next file's number
  Counts counts_;
  bool stopping_ = false;
  std::thread worker_;  // last: started when the rest is ready
};

}  // namespace fluoro::server
