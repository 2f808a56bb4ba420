#include "records.h"

#include <algorithm>
#include <cctype>
#include <chrono>
#include <filesystem>
#include <iterator>
#include <set>
#include <stdexcept>

#include "fluoro/dicom/run.h"
#include "fluoro/protocol/json_text.h"
#include "log.h"
#include "record_db.h"
#include "session/record.h"

namespace fluoro::server {
using nlohmann::json;

json record_summary(const json& r) {
  json s;
  for (const char* k : {"id", "owner", "volume", "started", "ended", "live", "fluoro_time_s",
                        "pulses", "air_kerma_mgy", "dap_gy_cm2"})
    s[k] = r.at(k);
  if (r.contains("checkpointed")) s["checkpointed"] = r["checkpointed"];
  if (r.contains("lost")) s["lost"] = r["lost"];
  s["contrast_ml"] = r.at("contrast").at("ml");
  s["runs"] = r.at("runs").size();
  s["href"] = "/v1/records/" + r.at("id").get<std::string>();
  return s;
}

namespace {
std::string iso_now() { return iso_utc(std::chrono::system_clock::now()); }
}  // namespace

std::string dicom_datetime(const std::string& iso) {
  // YYYY-MM-DDTHH:MM:SS.mmmZ, as iso_utc writes it.
  if (iso.size() != 24 || iso[4] != '-' || iso[10] != 'T' || iso[19] != '.' || iso[23] != 'Z')
    throw std::invalid_argument("not an ISO 8601 UTC time: " + iso);
  return iso.substr(0, 4) + iso.substr(5, 2) + iso.substr(8, 2) + iso.substr(11, 2) +
         iso.substr(14, 2) + iso.substr(17, 2) + "." + iso.substr(20, 3) + "000";
}

dicom::DoseReport dose_report(const json& r) {
  dicom::DoseReport d;
  const json& ids = r.at("dicom");
  d.identity.patient_name = ids.at("patient_name");
  d.identity.patient_id = ids.at("patient_id");
  d.identity.birth_date = ids.at("birth_date");
  d.identity.sex = ids.at("sex");
  d.identity.study_uid = ids.at("study_uid");
  d.device_uid = ids.at("device_observer_uid");  // the node's that ran the session
  d.complete = !r.at("live").get<bool>() && !r.value("lost", false);
  if (d.complete) {
    d.series_uid = ids.at("report_series_uid");
    d.sop_uid = ids.at("report_sop_uid");
  }
  // Gy cm^2 to Gy m^2; mGy to Gy.
  const auto dap = [](const json& j) { return j.at("dap_gy_cm2").get<double>() * 1e-4; };
  const auto kerma = [](const json& j) { return j.at("air_kerma_mgy").get<double>() * 1e-3; };
  d.dap_total_gy_m2 = dap(r);
  d.dose_rp_total_gy = kerma(r);
  const json &f = r.at("fluoroscopy"), &a = r.at("acquisition");
  d.fluoro_dap_gy_m2 = dap(f);
  d.fluoro_dose_rp_gy = kerma(f);
  d.fluoro_time_s = f.at("time_s");
  d.acquisition_dap_gy_m2 = dap(a);
  d.acquisition_dose_rp_gy = kerma(a);
  d.acquisition_time_s = a.at("time_s");
  d.radiographic_frames = a.at("pulses");
  for (const json& e : r.at("events")) {
    dicom::DoseEvent x;
    x.acquisition = e.at("kind") == "acquisition";
    x.uid = e.at("uid");
    x.started = dicom_datetime(e.at("started"));
    x.dap_gy_m2 = dap(e);
    x.dose_rp_gy = kerma(e);
    x.primary_deg = e.at("primary_deg").at(0);
    x.primary_end_deg = e.at("primary_deg").at(1);
    x.secondary_deg = e.at("secondary_deg").at(0);
    x.secondary_end_deg = e.at("secondary_deg").at(1);
    x.kvp = e.at("kvp");
    x.ma = e.at("ma");
    x.pulse_ms = e.at("pulse_ms");
    x.pulse_rate_hz = e.at("pulse_rate_hz");
    x.duration_s = e.at("time_s");
    x.pulses = e.at("pulses");
    x.sid_mm = e.at("sid_mm");
    x.sod_mm = e.at("sod_mm");
    d.events.push_back(std::move(x));
  }
  // The irradiation's span: its first event's start to its last event's end (the session's
  // while it had none).
  const json& ev = r.at("events");
  d.started = dicom_datetime(ev.empty() ? r.at("started") : ev.front().at("started"));
  d.ended = dicom_datetime(ev.empty() ? (r.at("ended").is_null() ? r.at("started") : r.at("ended"))
                                      : ev.back().at("ended"));
  const std::string now =
      dicom_datetime(r.at("ended").is_null() ? iso_now() : r.at("ended").get<std::string>());
  d.date = now.substr(0, 8);
  d.time = now.substr(8, 6);
  const std::string node = r.at("node");
  d.device_name = node.empty() ? "fluorod" : node;
  return d;
}

namespace {

// A live checkpoint its node has not written for kLostAfter (it rewrites one each
// kHeartbeat at least): the node is gone. It reads as no longer live, and lost, though a
// client may still continue it. By the writer's wall clock against the reader's: nodes whose
// clocks differ by much less than this.
bool lost(const json& r) {
  if (!r.value("live", false) || !r.contains("checkpointed")) return false;
  try {
    return std::chrono::system_clock::now() - parse_iso_utc(r.at("checkpointed")) >
           RecordStore::kLostAfter;
  } catch (const std::exception&) {
    return false;  // a record of ours: never
  }
}

void mark_lost(json& r) {
  r["live"] = false;
  r["lost"] = true;
}

// Ids fluorod makes: node id, "-s", hex. Anything else is no record's, and is never sent to a
// database (a NUL, invalid UTF-8, a path's worth of bytes).
bool plausible_id(const std::string& id) {
  return !id.empty() && id.size() <= 128 && std::all_of(id.begin(), id.end(), [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '_';
  });
}

}  // namespace

RecordStore::RecordStore(const std::string& state_dir, const std::string& database,
                         const std::string& node)
    : holder_((node.empty() ? "fluorod" : node) + "/" + dicom::new_uid()) {
  if (state_dir.empty() && database.empty()) return;
  db_ = RecordDb::open(state_dir, database);
}

RecordStore::~RecordStore() = default;

bool RecordStore::put(const json& record, bool live) {
  RecordDb::Row row{record.at("id").get<std::string>(),
                    record.at("owner").get<std::string>(),
                    record.at("started").get<std::string>(),
                    live,
                    holder_,
                    protocol::dump(record_summary(record)),
                    protocol::dump(record)};
  return db_->put(row);
}

void RecordStore::flush_refused() {
  while (!records_.empty()) {
    try {
      if (!put(json::parse(records_.front().text), false))
        FLUORO_LOG(warn, db_->name() << ": record " << records_.front().id
                                     << " was continued by another node: theirs is kept");
    } catch (const std::exception&) {
      return;  // still refused: it stays in memory
    }
    bytes_ -= records_.front().text.size();
    records_.pop_front();
  }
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
  if (db_) {
    try {
      if (!put(record, false))
        FLUORO_LOG(warn, db_->name() << ": record " << e.id
                                     << " was continued by another node: this node's end of it "
                                        "is not written");
      if (failing_) FLUORO_LOG(info, db_->name() << ": records are written again");
      failing_ = false;
      flush_refused();
      return;  // the database has it: memory holds only what it refused
    } catch (const std::exception& x) {
      ++write_errors_;
      failing_ = true;
      FLUORO_LOG(error, db_->name() << ": record " << e.id
                                    << " not written (kept in memory): " << x.what());
    }
  }
  bytes_ += e.text.size();
  records_.push_back(std::move(e));
  while (records_.size() > kMaxRecords || (bytes_ > kMaxBytes && records_.size() > 1)) {
    bytes_ -= records_.front().text.size();
    records_.pop_front();
  }
}

RecordStore::Checkpoint RecordStore::checkpoint(const json& record,
                                                const std::function<bool()>& still_live) {
  if (!db_) return Checkpoint::written;
  json stamped = record;
  stamped["checkpointed"] = iso_now();
  std::lock_guard lock(mutex_);
  if (!still_live()) return Checkpoint::ended;
  try {
    const bool ours = put(stamped, true);
    if (failing_) FLUORO_LOG(info, db_->name() << ": records are written again");
    failing_ = false;
    flush_refused();
    return ours ? Checkpoint::written : Checkpoint::taken_over;
  } catch (const std::exception& x) {
    ++write_errors_;
    if (!failing_)  // once until the database is back: this comes every second a session
      FLUORO_LOG(error, db_->name() << ": live records not checkpointed: " << x.what());
    failing_ = true;
    return Checkpoint::failed;
  }
}

std::optional<json> RecordStore::take_over(const std::string& id, const std::string& owner) {
  if (!db_ || !plausible_id(id)) return std::nullopt;
  std::lock_guard lock(mutex_);
  try {
    const auto row = db_->get(id);
    if (!row || !row->live || row->owner != owner) return std::nullopt;
    const auto taken = db_->take(id, holder_);
    if (!taken) return std::nullopt;
    return json::parse(taken->record);
  } catch (const std::exception& x) {
    FLUORO_LOG(error, db_->name() << ": record " << id << " not taken over: " << x.what());
    throw std::runtime_error("the record database could not be asked for record " + id);
  }
}

std::optional<RecordStore::Entry> RecordStore::find(const std::string& id) const {
  std::lock_guard lock(mutex_);
  for (const Entry& e : records_)
    if (e.id == id) return e;
  if (!db_ || !plausible_id(id)) return std::nullopt;
  try {
    const auto row = db_->get(id);
    if (!row) return std::nullopt;
    Entry e{id, row->owner, row->record, json::parse(row->summary)};
    if (lost(e.summary)) {
      json r = json::parse(e.text);
      mark_lost(r);
      mark_lost(e.summary);
      e.text = protocol::dump(r);
    }
    return e;
  } catch (const std::exception& x) {
    FLUORO_LOG(error,
               db_->name() << ": record " << protocol::printable(id) << " not read: " << x.what());
    throw std::runtime_error("the record database could not be read");
  }
}

std::vector<RecordStore::Entry> RecordStore::all(const std::optional<std::string>& owner) const {
  std::lock_guard lock(mutex_);
  std::vector<Entry> out;
  if (!db_) {
    for (const Entry& e : records_)
      if (!owner || e.owner == *owner) out.push_back(e);
    return out;
  }
  // The database's newest (the lines only), and those in memory it failed to take.
  try {
    for (RecordDb::Row& r : db_->list(owner, kMaxRecords)) {
      out.push_back({r.id, r.owner, "", json::parse(r.summary)});
      if (lost(out.back().summary)) mark_lost(out.back().summary);
    }
  } catch (const std::exception& x) {
    FLUORO_LOG(error, db_->name() << ": records not listed: " << x.what());
    throw std::runtime_error("the record database could not be read");
  }
  std::reverse(out.begin(), out.end());
  std::set<std::string> listed;
  for (const Entry& e : out) listed.insert(e.id);
  for (const Entry& e : records_)
    if ((!owner || e.owner == *owner) && !listed.count(e.id))
      out.push_back({e.id, e.owner, "", e.summary});
  return out;
}

}  // namespace fluoro::server
