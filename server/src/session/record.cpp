#include "record.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <map>

#include <nlohmann/json.hpp>

#include "fluoro/protocol/messages.h"

namespace fluoro::server {
using nlohmann::json;

std::string iso_utc(std::chrono::system_clock::time_point t) {
  const std::time_t s = std::chrono::system_clock::to_time_t(t);
  std::tm tm{};
  gmtime_r(&s, &tm);
  char buf[48];
  const auto ms =
      std::chrono::duration_cast<std::chrono::milliseconds>(t.time_since_epoch()).count() % 1000;
  const std::size_t n = std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%S", &tm);
  std::snprintf(buf + n, sizeof buf - n, ".%03dZ", int(ms));
  return buf;
}

std::chrono::system_clock::time_point parse_iso_utc(const std::string& t) {
  std::tm tm{};
  int ms = 0;
  char z = 0;
  if (t.size() != 24 ||
      std::sscanf(t.c_str(), "%4d-%2d-%2dT%2d:%2d:%2d.%3d%c", &tm.tm_year, &tm.tm_mon, &tm.tm_mday,
                  &tm.tm_hour, &tm.tm_min, &tm.tm_sec, &ms, &z) != 8 ||
      z != 'Z')
    throw std::invalid_argument("not an ISO 8601 UTC time: " + t);
  tm.tm_year -= 1900;
  tm.tm_mon -= 1;
  return std::chrono::system_clock::from_time_t(timegm(&tm)) + std::chrono::milliseconds(ms);
}

json run_fields(const Recorder::Summary& r) {
  return {{"run", r.run},
          {"started", r.started},
          {"frames", r.frames},
          {"duration_s", r.duration_s},
          {"subtraction", protocol::to_string(r.subtraction)},
          {"masks", r.masks},
          {"cols", r.cols},
          {"rows", r.rows},
          {"series_uid", r.series_uid},
          {"sop_uid", r.sop_uid}};
}

namespace {

sim::ExposureMeter::Exposed exposed(const json& j) {
  sim::ExposureMeter::Exposed e;
  e.time_s = j.at("time_s").get<double>();
  e.pulses = j.at("pulses").get<std::uint64_t>();
  e.air_kerma_ugy = j.at("air_kerma_mgy").get<double>() * 1000;
  e.dap_ugy_cm2 = j.at("dap_gy_cm2").get<double>() * 1e6;
  if (!std::isfinite(e.time_s + e.air_kerma_ugy + e.dap_ugy_cm2) || e.time_s < 0 ||
      e.air_kerma_ugy < 0 || e.dap_ugy_cm2 < 0)
    throw std::invalid_argument("a dose that is not one");
  return e;
}

}  // namespace

Continued::Continued(std::shared_ptr<const json> r) : record(std::move(r)) {
  const json& j = *record;
  id = j.at("id").get<std::string>();
  const json& d = j.at("dicom");
  identity.patient_name = d.at("patient_name").get<std::string>();
  identity.patient_id = d.at("patient_id").get<std::string>();
  identity.birth_date = d.at("birth_date").get<std::string>();
  identity.sex = d.at("sex").get<std::string>();
  identity.study_uid = d.at("study_uid").get<std::string>();
  fluoroscopy = exposed(j.at("fluoroscopy"));
  acquisition = exposed(j.at("acquisition"));
  for (const json& run : j.at("runs")) runs = std::max(runs, run.at("run").get<int>());
  if (runs < 0 || runs > 1000000) throw std::invalid_argument("a run number out of range");
  started = parse_iso_utc(j.at("started").get<std::string>());
  for (const char* k : {"events", "devices"})
    if (!j.at(k).is_array()) throw std::invalid_argument(std::string(k) + " is not a list");
  if (!j.at("contrast").at("vessels").is_array())
    throw std::invalid_argument("contrast.vessels is not a list");
  (void)d.at("report_series_uid").get<std::string>();
  (void)d.at("report_sop_uid").get<std::string>();
}

SessionRecord::SessionRecord(std::string session, std::string owner, std::string volume,
                             dicom::Identity identity, std::shared_ptr<const Continued> before)
    : id_(before ? before->id : session),
      session_(std::move(session)),
      owner_(std::move(owner)),
      volume_(std::move(volume)),
      identity_(std::move(identity)),
      before_(std::move(before)),
      report_series_uid_(dicom::new_uid()),
      report_sop_uid_(dicom::new_uid()),
      started_(std::chrono::system_clock::now()) {
  if (!before_) return;  // else the same dose report and start as the part it continues
  const json& d = before_->record->at("dicom");
  report_series_uid_ = d.at("report_series_uid").get<std::string>();
  report_sop_uid_ = d.at("report_sop_uid").get<std::string>();
  started_ = before_->started;
}

void SessionRecord::pulsed(const sim::SessionState& s, const Exposed& e) {
  if (e.pulses == 0) return;
  const auto now = std::chrono::system_clock::now();
  const auto steady = std::chrono::steady_clock::now();
  std::lock_guard lock(mutex_);
  Event* ev = events_.empty() ? nullptr : &events_.back();
  const bool same =
      ev && !beam_broke_ && ev->acquisition == s.recording() &&
      (!s.recording() || ev->take == s.take) &&
      steady - ev->last_steady < std::chrono::duration<double>(std::max(1.0, 3 / s.fps));
  beam_broke_ = false;
  if (!same) {
    if (events_.size() >= kMaxEvents) {
      ++events_omitted_;
      return;
    }
    Event n;
    n.number = int(events_.size() + events_omitted_) + 1;
    n.uid = dicom::new_uid();
    n.acquisition = s.recording();
    n.take = s.take;
    n.started = now;
    n.primary_first = s.pose.primary_deg;
    n.secondary_first = s.pose.secondary_deg;
    n.cols = s.detector.cols;
    n.rows = s.detector.rows;
    n.subtraction = s.subtraction;
    events_.push_back(n);
    ev = &events_.back();
  }
  ev->last = now;
  ev->last_steady = steady;
  ev->dose += e;
  const double w = double(e.pulses);
  ev->kvp += w * s.tube.kvp;
  ev->ma += w * s.tube.ma;
  ev->pulse_ms += w * s.tube.pulse_ms;
  ev->al_mm += w * s.tube.al_mm;
  ev->cu_mm += w * s.tube.cu_mm;
  ev->sid_mm += w * s.pose.sid_mm;
  ev->sod_mm += w * s.pose.sod_mm;
  ev->fps += w * s.fps;
  ev->last_period_s = 1 / s.fps;
  ev->primary_last = s.pose.primary_deg;
  ev->secondary_last = s.pose.secondary_deg;
}

void SessionRecord::beam_off() {
  std::lock_guard lock(mutex_);
  beam_broke_ = true;
}

void SessionRecord::devices(const sim::SessionState& s) {
  if (!s.devices) return;
  std::lock_guard lock(mutex_);
  for (const protocol::Device& d : *s.devices) {
    const std::string kind = protocol::to_string(d.kind);
    if (std::any_of(devices_.begin(), devices_.end(),
                    [&](const Device& u) { return u.id == d.id && u.kind == kind; }))
      continue;
    if (devices_.size() >= kMaxDevices) {
      ++devices_omitted_;
      continue;
    }
    devices_.push_back({d.id, kind, iso_utc(std::chrono::system_clock::now())});
  }
}

void SessionRecord::ended(const std::string& reason) {
  std::lock_guard lock(mutex_);
  if (ended_) return;
  ended_ = std::chrono::system_clock::now();
  end_reason_ = reason;
}

bool SessionRecord::live() const {
  std::lock_guard lock(mutex_);
  return !ended_;
}

namespace {

json dose_json(const sim::ExposureMeter::Exposed& e) {
  return {{"time_s", e.time_s},
          {"pulses", e.pulses},
          {"air_kerma_mgy", e.air_kerma_ugy / 1000.0},
          {"dap_gy_cm2", e.dap_ugy_cm2 / 1e6}};
}

// The part a session continues (b, its last checkpoint) before its own part (j): events and
// runs first, its own numbered on from them (the recorder numbers its runs on already), the
// contrast per vessel and the devices joined, within the same bounds as one part's. The dose
// totals are the exposure meter's, which carried b's on (ExposureMeter::carry).
void carry_on(json& j, const json& b) {
  const auto omitted = [](const json& r, const char* k) { return r.at(k).get<std::uint64_t>(); };
  const std::uint64_t events_before = b.at("events").size() + omitted(b, "events_omitted");
  json events = b.at("events");
  for (json& e : j.at("events")) {
    e["event"] = e.at("event").get<std::uint64_t>() + events_before;
    events.push_back(std::move(e));
  }
  std::uint64_t events_omitted = omitted(j, "events_omitted") + omitted(b, "events_omitted");
  for (; events.size() > SessionRecord::kMaxEvents; ++events_omitted)
    events.erase(events.end() - 1);
  j["events"] = std::move(events);
  j["events_omitted"] = events_omitted;
  // Its runs' frames stayed on the node that recorded them (or went to the PACS).
  json runs = b.at("runs");
  for (json& r : runs) {
    r["recorded_on"] = r.value("recorded_on", b.at("node"));
    r["stored"] = false;
    r["dicom"] = nullptr;
  }
  for (json& r : j.at("runs")) runs.push_back(std::move(r));
  j["runs"] = std::move(runs);
  for (const char* part : {"fluoroscopy", "acquisition"})
    j[part]["events"] = j[part].at("events").get<int>() + b.at(part).at("events").get<int>();
  j["acquisition"]["runs"] = j["runs"].size();
  json& contrast = j["contrast"];
  json vessels = b.at("contrast").at("vessels");
  for (const json& v : contrast.at("vessels")) {
    auto same = std::find_if(vessels.begin(), vessels.end(),
                             [&](const json& o) { return o.at("label") == v.at("label"); });
    if (same == vessels.end()) {
      vessels.push_back(v);
      continue;
    }
    for (const char* k : {"ml", "iodine_mg"})
      (*same)[k] = same->at(k).get<double>() + v.at(k).get<double>();
    (*same)["injections"] = same->at("injections").get<int>() + v.at("injections").get<int>();
  }
  double ml = 0, iodine = 0;
  int injections = 0;
  for (const json& v : vessels) {
    ml += v.at("ml").get<double>();
    iodine += v.at("iodine_mg").get<double>();
    injections += v.at("injections").get<int>();
  }
  contrast = {{"ml", ml}, {"iodine_mg", iodine}, {"injections", injections}, {"vessels", vessels}};
  json devices = b.at("devices");
  std::uint64_t devices_omitted = omitted(j, "devices_omitted") + omitted(b, "devices_omitted");
  for (const json& d : j.at("devices")) {
    if (std::any_of(devices.begin(), devices.end(), [&](const json& o) {
          return o.at("id") == d.at("id") && o.at("kind") == d.at("kind");
        }))
      continue;
    if (devices.size() >= SessionRecord::kMaxDevices)
      ++devices_omitted;
    else
      devices.push_back(d);
  }
  j["devices"] = std::move(devices);
  j["devices_omitted"] = devices_omitted;
  j["continued_from"] = b.at("node");  // the node it ran on before (its last checkpoint's)
}

}  // namespace

json SessionRecord::to_json(const sim::ExposureMeter::Totals& totals,
                            const std::vector<Injections::Given>& contrast,
                            const std::vector<Recorder::Summary>& runs) const {
  std::lock_guard lock(mutex_);
  // The runs' dose is their events': every pulse while the run recorded, rendered or not.
  std::map<std::uint64_t, sim::ExposureMeter::Exposed> by_take;
  std::map<std::uint64_t, int> run_of_take;
  for (const Recorder::Summary& r : runs) run_of_take[r.take] = r.run;
  json events = json::array();
  int fluoroscopy_events = 0, acquisition_events = 0;
  for (const Event& e : events_) {
    (e.acquisition ? acquisition_events : fluoroscopy_events)++;
    if (e.acquisition) by_take[e.take] += e.dose;
    const double n = double(std::max<std::uint64_t>(1, e.dose.pulses));
    json j = {
        {"event", e.number},
        {"uid", e.uid},
        {"kind", e.acquisition ? "acquisition" : "fluoroscopy"},
        {"started", iso_utc(e.started)},
        // The beam goes off a pulse period after the last pulse.
        {"ended", iso_utc(e.last + std::chrono::duration_cast<std::chrono::system_clock::duration>(
                                       std::chrono::duration<double>(e.last_period_s)))},
        {"subtraction", protocol::to_string(e.subtraction)},
        {"cols", e.cols},
        {"rows", e.rows},
        {"primary_deg", {e.primary_first, e.primary_last}},
        {"secondary_deg", {e.secondary_first, e.secondary_last}},
        // The means over the event's pulses (the ABC moves the tube while it runs).
        {"kvp", e.kvp / n},
        {"ma", e.ma / n},
        {"pulse_ms", e.pulse_ms / n},
        {"al_mm", e.al_mm / n},
        {"cu_mm", e.cu_mm / n},
        {"sid_mm", e.sid_mm / n},
        {"sod_mm", e.sod_mm / n},
        {"pulse_rate_hz", e.fps / n},
    };
    j.update(dose_json(e.dose));
    const auto run = run_of_take.find(e.take);
    j["run"] = e.acquisition && run != run_of_take.end() ? json(run->second) : json(nullptr);
    events.push_back(std::move(j));
  }
  json run_list = json::array();
  for (const Recorder::Summary& r : runs) {
    json j = run_fields(r);
    j.update({{"primary_deg", {r.primary_first_deg, r.primary_last_deg}},
              {"secondary_deg", {r.secondary_first_deg, r.secondary_last_deg}},
              {"stored", r.stored},
              {"truncated", r.truncated}});
    j.update(dose_json(by_take[r.take]));
    j["dicom"] =
        r.stored ? json("/v1/records/" + id_ + "/runs/" + std::to_string(r.run)) : json(nullptr);
    run_list.push_back(std::move(j));
  }
  json vessels = json::array();
  double ml = 0, iodine = 0;
  int injections = 0;
  for (const Injections::Given& g : contrast) {
    vessels.push_back({{"label", g.label},
                       {"vessel", g.vessel.empty() ? json(nullptr) : json(g.vessel)},
                       {"injections", g.injections},
                       {"ml", g.ml},
                       {"iodine_mg", g.iodine_mg}});
    ml += g.ml;
    iodine += g.iodine_mg;
    injections += g.injections;
  }
  json devices = json::array();
  for (const Device& d : devices_)
    devices.push_back({{"id", d.id}, {"kind", d.kind}, {"first_used", d.first_used}});
  const auto end = ended_.value_or(std::chrono::system_clock::now());
  json fluoroscopy = dose_json(totals.fluoroscopy), acquisition = dose_json(totals.acquisition);
  fluoroscopy["events"] = fluoroscopy_events;
  acquisition["events"] = acquisition_events;
  acquisition["runs"] = runs.size();
  json j = {
      {"id", id_},
      {"session", session_},
      {"owner", owner_},
      {"volume", volume_},
      {"started", iso_utc(started_)},
      {"ended", ended_ ? json(iso_utc(*ended_)) : json(nullptr)},
      {"end_reason", ended_ ? json(end_reason_) : json(nullptr)},
      {"live", !ended_},
      {"duration_s", std::chrono::duration<double>(end - started_).count()},
      {"fluoroscopy", fluoroscopy},
      {"acquisition", acquisition},
      {"contrast",
       {{"ml", ml}, {"iodine_mg", iodine}, {"injections", injections}, {"vessels", vessels}}},
      {"devices", devices},
      {"devices_omitted", devices_omitted_},
      {"events", events},
      {"events_omitted", events_omitted_},
      {"runs", run_list},
      // What its DICOM objects carry: the runs' patient and study, the dose report's UIDs.
      {"dicom",
       {{"patient_name", identity_.patient_name},
        {"patient_id", identity_.patient_id},
        {"birth_date", identity_.birth_date},
        {"sex", identity_.sex},
        {"study_uid", identity_.study_uid},
        {"report_series_uid", report_series_uid_},
        {"report_sop_uid", report_sop_uid_}}},
  };
  j["fluoro_time_s"] = totals.time_s;  // beam-on time, both kinds
  j["pulses"] = totals.pulses;
  j["air_kerma_mgy"] = totals.air_kerma_ugy / 1000.0;
  j["dap_gy_cm2"] = totals.dap_ugy_cm2 / 1e6;
  if (before_) carry_on(j, *before_->record);
  return j;
}

}  // namespace fluoro::server
