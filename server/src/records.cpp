#include "records.h"

#include <algorithm>

#include "fluoro/protocol/json_text.h"

namespace fluoro::server {
using nlohmann::json;

json record_summary(const json& r) {
  json s;
  for (const char* k : {"id", "owner", "volume", "started", "ended", "live", "fluoro_time_s",
                        "pulses", "air_kerma_mgy", "dap_gy_cm2"})
    s[k] = r.at(k);
  s["contrast_ml"] = r.at("contrast").at("ml");
  s["runs"] = r.at("runs").size();
  s["href"] = "/v1/records/" + r.at("id").get<std::string>();
  return s;
}

void RecordStore::keep(const json& record) {
  Entry e{record.at("id").get<std::string>(), record.at("owner").get<std::string>(),
          protocol::dump(record), record_summary(record)};
  std::lock_guard lock(mutex_);
  std::erase_if(records_, [&](const Entry& o) {
    if (o.id != e.id) return false;
    bytes_ -= o.text.size();
    return true;
  });
  bytes_ += e.text.size();
  records_.push_back(std::move(e));
  while (records_.size() > kMaxRecords || (bytes_ > kMaxBytes && records_.size() > 1)) {
    bytes_ -= records_.front().text.size();
    records_.pop_front();
  }
}

std::optional<RecordStore::Entry> RecordStore::find(const std::string& id) const {
  std::lock_guard lock(mutex_);
  for (const Entry& e : records_)
    if (e.id == id) return e;
  return std::nullopt;
}

std::vector<RecordStore::Entry> RecordStore::all() const {
  std::lock_guard lock(mutex_);
  return {records_.begin(), records_.end()};
}

}  // namespace fluoro::server
