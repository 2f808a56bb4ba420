#include "record.h"

#include <algorithm>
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

json run_fields(const Recorder::Summary& r) {
  return {{"run", r.run},
          {"started", r.started},
          {"frames", r.frames},
          {"duration_s", r.duration_s},
          {"subtraction", protocol::to_string(r.subtraction)},
          {"masks", r.masks},
          {"cols", r.cols},
          {"rows", r.rows}};
}

SessionRecord::SessionRecord(std::string id, std::string owner, std::string volume,
                             dicom::Identity identity)
    : id_(std::move(id)),
      owner_(std::move(owner)),
      volume_(std::move(volume)),
      identity_(std::move(identity)),
      report_series_uid_(dicom::new_uid()),
      report_sop_uid_(dicom::new_uid()),
      started_(std::chrono::system_clock::now()) {}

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
      {"session", id_},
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
  return j;
}

}  // namespace fluoro::server
