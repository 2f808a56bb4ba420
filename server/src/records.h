// The records of sessions that ended (session/record.h), kept for GET /v1/records after their
// session is gone. Without a state directory in memory, the newest kMaxRecords within kMaxBytes
// of JSON (the oldest goes first); with one in the SQLite database DIR/records.sqlite3 (Debian
// libsqlite3), where they outlive the process and take no memory. A database write that fails
// (a full disk, a read-only file) is logged and counted, and the record is kept in memory
// instead. Io threads; one leaf mutex (SQLite's calls are made under it).
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "fluoro/dicom/rdsr.h"

struct sqlite3;

namespace fluoro::server {

class RecordStore {
 public:
  static constexpr std::size_t kMaxRecords = 1000;  // in memory; and the most a list gives
  static constexpr std::size_t kMaxBytes = std::size_t(64) << 20;
  static constexpr int kSchemaVersion = 1;  // PRAGMA user_version; migrations in records.cpp

  // state_dir empty: memory only. Otherwise the folder is made if need be and the database
  // opened (never through a symbolic link) and migrated. Throws std::runtime_error naming the
  // file: not a database, a schema newer than this build's, a link, no permission.
  explicit RecordStore(const std::string& state_dir = "");
  ~RecordStore();
  RecordStore(const RecordStore&) = delete;
  RecordStore& operator=(const RecordStore&) = delete;

  struct Entry {
    std::string id, owner;
    std::string text;        // the record, as GET /v1/records/{id} answers it
    nlohmann::json summary;  // its line in GET /v1/records
  };
  void keep(const nlohmann::json& record);
  std::optional<Entry> find(const std::string& id) const;
  // The newest kMaxRecords, oldest first; only `owner`'s when given.
  std::vector<Entry> all(const std::optional<std::string>& owner = std::nullopt) const;

  bool persistent() const { return db_ != nullptr; }
  std::uint64_t write_errors() const { return write_errors_; }

 private:
  void migrate();  // under construction
  mutable std::mutex mutex_;
  std::deque<Entry> records_;  // in memory: all of them without a database, else its refusals
  std::size_t bytes_ = 0;
  sqlite3* db_ = nullptr;
  std::string path_;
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
