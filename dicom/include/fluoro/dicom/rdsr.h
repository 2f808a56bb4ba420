// A session's dose as a DICOM X-Ray Radiation Dose SR (RDSR): PS3.16 TID 10001 "Projection X-Ray
// Radiation Dose", its accumulated dose (TID 10002 / 10004) and one TID 10003 "Irradiation Event
// X-Ray Data" an event, written by DCMTK's dcmsr. Plain types only: DCMTK stays inside rdsr.cpp.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "fluoro/dicom/run.h"

namespace fluoro::dicom {

// One irradiation event: a stretch of beam-on time of one kind.
struct DoseEvent {
  bool acquisition = false;  // Stationary Acquisition (recorded), else Fluoroscopy
  std::string uid;           // Irradiation Event UID; empty: a new one
  std::string started;       // DICOM DT, UTC, no offset ("20261224180000.123000")
  double dap_gy_m2 = 0, dose_rp_gy = 0;
  double primary_deg = 0, secondary_deg = 0, primary_end_deg = 0, secondary_end_deg = 0;
  double kvp = 0, ma = 0, pulse_ms = 0, pulse_rate_hz = 0, duration_s = 0;
  std::uint64_t pulses = 0;
  double sid_mm = 0, sod_mm = 0;
};

struct DoseReport {
  Identity identity;                // the patient, and the study (the runs'): the scope
  std::string series_uid, sop_uid;  // empty: new ones
  std::string started, ended;       // DICOM DT, UTC: the first and last irradiation
                                    // (the file's Timezone Offset From UTC is +0000)
  std::string date, time;           // the report's: YYYYMMDD, HHMMSS
  bool complete = true;             // the session ended (PARTIAL while it runs)
  // The accumulated dose (TID 10004) in the template's units: Gy m^2, Gy, s.
  double dap_total_gy_m2 = 0, fluoro_dap_gy_m2 = 0, acquisition_dap_gy_m2 = 0;
  double dose_rp_total_gy = 0, fluoro_dose_rp_gy = 0, acquisition_dose_rp_gy = 0;
  double fluoro_time_s = 0, acquisition_time_s = 0;
  std::uint64_t radiographic_frames = 0;  // the acquisition's pulses
  std::vector<DoseEvent> events;
  std::string device_uid;  // Device Observer UID (the X-ray system's); empty: a new one
  std::string device_name = "fluorod";
  std::string software_version;
  int series_number = 900;
};

// The Part 10 file's bytes (explicit VR little endian). Throws std::invalid_argument for a
// value DICOM cannot carry (a non-finite number, a malformed date-time), std::runtime_error
// when DCMTK refuses the tree (naming the content item).
std::string write_rdsr(const DoseReport& report);

}  // namespace fluoro::dicom
