// The records of sessions that ended (session/record.h), kept for GET /v1/records after their
// session is gone: in memory, the newest kMaxRecords within kMaxBytes of JSON; the oldest goes
// first. Io threads; one leaf mutex.
#pragma once

#include <cstddef>
#include <deque>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "fluoro/dicom/rdsr.h"

namespace fluoro::server {

class RecordStore {
 public:
  static constexpr std::size_t kMaxRecords = 1000;
  static constexpr std::size_t kMaxBytes = std::size_t(64) << 20;

  struct Entry {
    std::string id, owner;
    std::string text;        // the record, as GET /v1/records/{id} answers it
    nlohmann::json summary;  // its line in GET /v1/records
  };
  void keep(const nlohmann::json& record);
  std::optional<Entry> find(const std::string& id) const;
  std::vector<Entry> all() const;  // oldest first

 private:
  mutable std::mutex mutex_;
  std::deque<Entry> records_;
  std::size_t bytes_ = 0;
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
