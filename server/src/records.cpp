#include "records.h"

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <iterator>
#include <set>
#include <stdexcept>

#include <sqlite3.h>

#include "fluoro/protocol/json_text.h"
#include "log.h"
#include "session/record.h"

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
  d.complete = !r.at("live").get<bool>();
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

// A statement, finalized when it goes.
struct Statement {
  Statement(sqlite3* db, const char* sql) {
    if (sqlite3_prepare_v2(db, sql, -1, &s, nullptr) != SQLITE_OK)
      throw std::runtime_error(sqlite3_errmsg(db));
  }
  ~Statement() { sqlite3_finalize(s); }
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;
  void text(int k, const std::string& v) {
    sqlite3_bind_text(s, k, v.data(), int(v.size()), SQLITE_TRANSIENT);
  }
  std::string column(int k) {
    const auto* p = reinterpret_cast<const char*>(sqlite3_column_text(s, k));
    return p ? std::string(p, std::size_t(sqlite3_column_bytes(s, k))) : std::string();
  }
  sqlite3_stmt* s = nullptr;
};

void exec(sqlite3* db, const char* sql, const std::string& path) {
  char* error = nullptr;
  if (sqlite3_exec(db, sql, nullptr, nullptr, &error) != SQLITE_OK) {
    const std::string why = error ? error : sqlite3_errmsg(db);
    sqlite3_free(error);
    throw std::runtime_error(path + ": " + why);
  }
}

// The schema, one step a version: migrations_[v - 1] takes a database from v - 1 to v. Never
// edit a step once released; add one.
const char* const kMigrations[] = {
    // 1: the records, their owner for the list's filter, the summary line ready.
    "CREATE TABLE records (seq INTEGER PRIMARY KEY AUTOINCREMENT, id TEXT NOT NULL UNIQUE, "
    "owner TEXT NOT NULL, started TEXT NOT NULL, summary TEXT NOT NULL, record TEXT NOT NULL);"
    "CREATE INDEX records_owner ON records (owner, seq);",
};
static_assert(std::size(kMigrations) == RecordStore::kSchemaVersion);

}  // namespace

RecordStore::RecordStore(const std::string& state_dir) {
  if (state_dir.empty()) return;
  std::error_code ec;
  std::filesystem::create_directories(state_dir, ec);
  if (ec) throw std::runtime_error("--state-dir " + state_dir + ": " + ec.message());
  path_ = (std::filesystem::path(state_dir) / "records.sqlite3").string();
  const int rc = sqlite3_open_v2(
      path_.c_str(), &db_,
      SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOFOLLOW | SQLITE_OPEN_FULLMUTEX,
      nullptr);
  if (rc != SQLITE_OK) {
    const std::string why = db_ ? sqlite3_errmsg(db_) : sqlite3_errstr(rc);
    sqlite3_close(db_);
    db_ = nullptr;
    throw std::runtime_error(path_ + ": " + why);
  }
  try {
    sqlite3_busy_timeout(db_, 2000);
    migrate();
    // WAL: a record written is one append, and a reader never waits for it.
    exec(db_, "PRAGMA journal_mode=WAL; PRAGMA synchronous=NORMAL;", path_);
  } catch (...) {
    sqlite3_close(db_);
    db_ = nullptr;
    throw;
  }
}

RecordStore::~RecordStore() { sqlite3_close(db_); }

void RecordStore::migrate() {
  int version = 0;
  {
    Statement q(db_, "PRAGMA user_version");  // fails on a file that is not a database
    if (sqlite3_step(q.s) == SQLITE_ROW) version = sqlite3_column_int(q.s, 0);
  }
  if (version > kSchemaVersion)
    throw std::runtime_error(path_ + ": its schema is version " + std::to_string(version) +
                             ", newer than this fluorod's " + std::to_string(kSchemaVersion) +
                             " (a newer fluorod wrote it)");
  for (int v = version; v < kSchemaVersion; ++v) {
    exec(db_, "BEGIN IMMEDIATE", path_);
    try {
      exec(db_, kMigrations[v], path_);
      exec(db_, ("PRAGMA user_version = " + std::to_string(v + 1)).c_str(), path_);
      exec(db_, "COMMIT", path_);
    } catch (...) {
      sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
      throw;
    }
  }
}

void RecordStore::keep(const json& record) {
  Entry e{record.at("id").get<std::string>(), record.at("owner").get<std::string>(),
          protocol::dump(record), record_summary(record)};
  std::lock_guard lock(mutex_);
  bool written = false;
  if (db_) {
    try {
      Statement put(db_,
                    "INSERT INTO records (id, owner, started, summary, record) VALUES "
                    "(?1, ?2, ?3, ?4, ?5) ON CONFLICT (id) DO UPDATE SET owner = ?2, "
                    "started = ?3, summary = ?4, record = ?5");
      put.text(1, e.id);
      put.text(2, e.owner);
      put.text(3, record.at("started").get<std::string>());
      put.text(4, protocol::dump(e.summary));
      put.text(5, e.text);
      if (sqlite3_step(put.s) != SQLITE_DONE) throw std::runtime_error(sqlite3_errmsg(db_));
      written = true;
    } catch (const std::exception& x) {
      ++write_errors_;
      FLUORO_LOG(error,
                 path_ << ": record " << e.id << " not written (kept in memory): " << x.what());
    }
  }
  std::erase_if(records_, [&](const Entry& o) {
    if (o.id != e.id) return false;
    bytes_ -= o.text.size();
    return true;
  });
  if (written) return;  // the database has it: memory holds only what it refused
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
  if (!db_) return std::nullopt;
  try {
    Statement q(db_, "SELECT owner, record, summary FROM records WHERE id = ?1");
    q.text(1, id);
    if (sqlite3_step(q.s) != SQLITE_ROW) return std::nullopt;
    return Entry{id, q.column(0), q.column(1), json::parse(q.column(2))};
  } catch (const std::exception& x) {
    FLUORO_LOG(error, path_ << ": record " << protocol::printable(id) << " not read: " << x.what());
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
    Statement q(db_, owner ? "SELECT id, owner, summary FROM records WHERE owner = ?1 "
                             "ORDER BY seq DESC LIMIT ?2"
                           : "SELECT id, owner, summary FROM records ORDER BY seq DESC LIMIT ?2");
    if (owner) q.text(1, *owner);
    sqlite3_bind_int64(q.s, 2, sqlite3_int64(kMaxRecords));
    while (sqlite3_step(q.s) == SQLITE_ROW)
      out.push_back({q.column(0), q.column(1), "", json::parse(q.column(2))});
  } catch (const std::exception& x) {
    FLUORO_LOG(error, path_ << ": records not listed: " << x.what());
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
