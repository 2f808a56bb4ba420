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

}  // namespace fluoro::server
