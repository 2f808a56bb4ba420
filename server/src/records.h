// The records of sessions (session/record.h), kept for GET /v1/records after their session is
// gone, and the live sessions' checkpoints. Without a state directory or a database in memory
// (ended records only), the newest kMaxRecords within kMaxBytes of JSON (the oldest goes
// first); otherwise in a database (record_db.h: SQLite under --state-dir, or the PostgreSQL of
// --database that nodes share), where they outlive the process and take no memory. A database
// write that fails (a full disk, a server gone) is logged and counted, and an ended record is
// kept in memory instead until the database takes it again. Io threads; one leaf mutex (the
// database's calls are made under it).
#pragma once

#include <atomic>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "fluoro/dicom/rdsr.h"

namespace fluoro::server {

class RecordDb;

class RecordStore {
 public:
  static constexpr std::size_t kMaxRecords = 1000;  // in memory; and the most a list gives
  static constexpr std::size_t kMaxBytes = std::size_t(64) << 20;
  // A live session's checkpoint is written again at least each kHeartbeat, changed or not
  // (Server's checkpointer); one not written for kLostAfter reads as lost: "live" false, "lost"
  // true (its node is gone; a client may still continue it).
  static constexpr std::chrono::seconds kHeartbeat{5}, kLostAfter{20};

  // Both empty: memory only. Otherwise the database (RecordDb::open) is opened and migrated,
  // or this throws std::runtime_error naming it: not a database, a schema newer than this
  // build's, a link, no permission, a server that does not answer. `node` names this process
  // as its rows' writer (with a random part: a restarted node is another writer).
  RecordStore(const std::string& state_dir, const std::string& database, const std::string& node);
  ~RecordStore();
  RecordStore(const RecordStore&) = delete;
  RecordStore& operator=(const RecordStore&) = delete;

  struct Entry {
    std::string id, owner;
    std::string text;        // the record, as GET /v1/records/{id} answers it
    nlohmann::json summary;  // its line in GET /v1/records
  };
  void keep(const nlohmann::json& record);  // an ended session's
  // A live session's record, at most once a second (Server's checkpointer), stamped with the
  // time ("checkpointed") and written while
  // still_live() says so under the store's lock (an ending session's final record, keep(),
  // always comes after it). taken_over: the database refused it because another node took
  // the record over (the session was continued there); failed: not written (counted).
  enum class Checkpoint { written, taken_over, failed, ended };
  Checkpoint checkpoint(const nlohmann::json& record, const std::function<bool()>& still_live);
  // A live record's last checkpoint, taken over by this process for a session that continues
  // it: owner's, live (its node gone without ending it). nullopt otherwise. Throws
  // std::runtime_error when the database cannot be asked.
  std::optional<nlohmann::json> take_over(const std::string& id, const std::string& owner);
  std::optional<Entry> find(const std::string& id) const;
  // The newest kMaxRecords, oldest first; only `owner`'s when given.
  std::vector<Entry> all(const std::optional<std::string>& owner = std::nullopt) const;

  bool persistent() const { return db_ != nullptr; }
  std::uint64_t write_errors() const { return write_errors_; }

 private:
  bool put(const nlohmann::json& record, bool live);  // under mutex_; throws
  void flush_refused();                               // under mutex_
  mutable std::mutex mutex_;
  std::deque<Entry> records_;  // in memory: all of them without a database, else its refusals
  std::size_t bytes_ = 0;
  std::unique_ptr<RecordDb> db_;
  const std::string holder_;
  bool failing_ = false;  // the last write failed (logged once until one succeeds)
  std::atomic<std::uint64_t> write_errors_{0};
};

// A record's line in GET /v1/records: who, when, and its totals.
nlohmann::json record_summary(const nlohmann::json& record);

// A record as its DICOM dose report (GET /v1/records/{id}/rdsr): the same totals and events in
// TID 10001's units. A live session's is PARTIAL, with a new instance UID each time (its content
// still grows); an ended session's is COMPLETE and the same instance every time.
dicom::DoseReport dose_report(const nlohmann::json& record);
// "2026-12-24T18:00:00.123Z" as a DICOM DT ("20261224180000.123000", UTC).
std::string dicom_datetime(const std::string& iso);

}  // namespace fluoro::server
