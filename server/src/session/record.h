// A session's record (docs/PROTOCOL.md, "Session records"): what a real lab keeps of a
// procedure. Its irradiation events (each stretch of beam-on time in one kind: fluoroscopy, or
// acquisition into one run), the devices used, and when it began and ended. The dose totals, the
// contrast given and the runs stay with their owners (sim::ExposureMeter, Injections, Recorder);
// json() joins them. The session's strand adds pulses, io threads (under the session's state
// mutex) add devices and read; one leaf mutex.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json_fwd.hpp>

#include "contrast.h"
#include "fluoro/dicom/run.h"
#include "fluoro/sim/exposure.h"
#include "fluoro/sim/state.h"
#include "recorder.h"

namespace fluoro::server {

// An earlier part of a session: another node's last checkpoint of its record (records.h,
// take_over), its node lost. A session that continues it keeps its id, and carries its totals,
// events, runs, contrast and devices on. Read whole at the start: a checkpoint that is not a
// record's throws (nlohmann::json's exceptions, std::invalid_argument).
struct Continued {
  explicit Continued(std::shared_ptr<const nlohmann::json> record);
  std::shared_ptr<const nlohmann::json> record;
  std::string id;            // the record's: the continuing session's record keeps it
  dicom::Identity identity;  // its runs' patient and study
  sim::ExposureMeter::Exposed fluoroscopy, acquisition;
  int runs = 0;  // the highest run number it made
  std::chrono::system_clock::time_point started;
};

class SessionRecord {
 public:
  using Exposed = sim::ExposureMeter::Exposed;
  static constexpr std::size_t kMaxEvents = 4096;  // later events count in the totals only
  static constexpr std::size_t kMaxDevices = 256;  // distinct devices listed

  // identity: the patient and study of the session's runs (Recorder::identity), which its
  // dose report shares.
  // `before`: the part it continues, listed first, whose record id it keeps (else the
  // session's id is the record's).
  SessionRecord(std::string session, std::string owner, std::string volume,
                dicom::Identity identity, std::shared_ptr<const Continued> before = nullptr);
  const std::string& id() const { return id_; }

  // Strand: pulses at state s gave e (ExposureMeter::pulse). A new event begins when the kind
  // changes (recording or not, another run), after the beam went off, or after a gap of over a
  // second with no pulse (nobody watched).
  void pulsed(const sim::SessionState& s, const Exposed& e);
  void beam_off();                           // the stream stopped (the pedal let go)
  void devices(const sim::SessionState& s);  // the state's devices were used
  void ended(const std::string& reason);     // the session stopped
  bool live() const;

  // The record as JSON (PROTOCOL.md's fields): the totals, the contrast and the runs given.
  nlohmann::json to_json(const sim::ExposureMeter::Totals& totals,
                         const std::vector<Injections::Given>& contrast,
                         const std::vector<Recorder::Summary>& runs) const;

 private:
  struct Event {
    int number = 0;
    std::string uid;  // its Irradiation Event UID
    bool acquisition = false;
    std::uint64_t take = 0;                               // the run it records into (acquisition)
    std::chrono::system_clock::time_point started, last;  // its first and last pulse
    std::chrono::steady_clock::time_point last_steady;
    double last_period_s = 0;  // the last pulse's period
    Exposed dose;
    // Sums weighted by pulses, for the means a dose report gives.
    double kvp = 0, ma = 0, pulse_ms = 0, sid_mm = 0, sod_mm = 0, fps = 0, al_mm = 0, cu_mm = 0;
    double primary_first = 0, primary_last = 0, secondary_first = 0, secondary_last = 0;
    int cols = 0, rows = 0;
    protocol::Subtraction subtraction = protocol::Subtraction::off;
  };
  struct Device {
    std::string id, kind, first_used;
  };

  const std::string id_, session_, owner_, volume_;
  const dicom::Identity identity_;
  const std::shared_ptr<const Continued> before_;
  std::string report_series_uid_, report_sop_uid_;  // the dose report's, once ended
  std::chrono::system_clock::time_point started_;
  mutable std::mutex mutex_;
  std::vector<Event> events_;
  std::uint64_t events_omitted_ = 0;
  bool beam_broke_ = true;  // the next pulse begins an event
  std::vector<Device> devices_;
  std::uint64_t devices_omitted_ = 0;
  std::optional<std::chrono::system_clock::time_point> ended_;
  std::string end_reason_;
};

// What every listing of a run says of it (GET .../runs and a record's runs): its number, start,
// frames, duration, subtraction, masks, matrix and DICOM series and instance UIDs.
nlohmann::json run_fields(const Recorder::Summary& r);

// ISO 8601 UTC with milliseconds ("2026-12-24T18:00:00.123Z").
std::string iso_utc(std::chrono::system_clock::time_point t);
// iso_utc's text back; throws std::invalid_argument otherwise.
std::chrono::system_clock::time_point parse_iso_utc(const std::string& t);

}  // namespace fluoro::server
