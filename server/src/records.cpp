#include "records.h"

#include <algorithm>
#include <chrono>
#include <stdexcept>

#include "fluoro/protocol/json_text.h"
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
