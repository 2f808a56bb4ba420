// A recorded run (a pedal-down sequence or a DSA run) as a DICOM multi-frame file: X-Ray
// Angiographic (XA) when it was subtracted, X-Ray Radiofluoroscopic (XRF) otherwise. Plain
// types only: DCMTK stays inside run.cpp.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace fluoro::dicom {

// One frame: 16-bit display values (0 = darkest), row-major, cols * rows.
struct RunFrame {
  std::shared_ptr<const std::vector<std::uint16_t>> pixels;  // shared: a still frame repeats
  double time_ms = 0;                                        // since the run's first frame
  double primary_deg = 0, secondary_deg = 0;                 // C-arm (LAO+ / CRA+)
};

// A DSA mask: frame `mask` (1-based) taken off frames first..last of the run.
struct Mask {
  int mask = 1, first = 1, last = 1;
};

// Who the images are of. The default is an anonymous training patient; a server copies the
// CT's identity only where its operator allows it.
struct Identity {
  std::string patient_name = "TRAINING^PATIENT", patient_id = "FLUORO-TRAINING";
  std::string birth_date, sex;  // DICOM DA (YYYYMMDD) and M / F / O; may be empty
  std::string study_uid;        // empty: a new one
};

// The most frames a run holds: a moving run's angle increments (to 0.1 degree past about 4,000
// frames) fit one DS value up to about 9,300. A recorder stops a run's growth here.
inline constexpr int kMaxRunFrames = 9000;

struct Run {
  int cols = 0, rows = 0;
  std::vector<RunFrame> frames;
  std::vector<Mask> masks;  // non-empty: a DSA run (XA, Recommended Viewing Mode SUB)
  bool radiograph = false;  // display look: attenuating structures bright
  // The window on the line integral p = -ln(I/I0) that the 16-bit values span (fixed for the
  // run): 65535 is p = lo (radiograph: hi). The Modality LUT gives I/I0 back from it.
  double window_lo = 0, window_hi = 1;
  // Detector and geometry (the first frame's; angles per frame above).
  double pixel_spacing_mm[2] = {0, 0};  // Imager Pixel Spacing: rows apart, columns apart
  double sid_mm = 0, sod_mm = 0;
  std::array<double, 3> table_mm{};               // the table's shift, LPS mm
  std::array<double, 3> u{1, 0, 0}, v{0, 0, -1};  // the detector's column and row directions (LPS)
  // Collimator: the blades' share of the field covered from each side (detector.h Collimation).
  double collimation[4] = {0, 0, 0, 0};  // left, right, top, bottom
  // The tube, as the run's first frame had it.
  double kvp = 80, ma = 10, pulse_ms = 8, al_mm = 2.5, cu_mm = 0.1;
  bool grid = true;
  double fps = 30;  // the requested cine rate
  // Dose during the run: reference air kerma and kerma-area product.
  double air_kerma_mgy = 0, dap_gy_cm2 = 0;
  bool contrast = false;  // iodine reached the field during the run
  // Acquisition start, UTC: YYYYMMDD and HHMMSS.ffffff.
  std::string date, time;
  int series_number = 1;
  std::string series_uid, sop_uid;  // empty: new ones (keep them to export a run twice alike)
  std::string description;          // Series Description
  Identity identity;
  std::string software_version;
};

// The Part 10 file's bytes (explicit VR little endian). Throws std::invalid_argument naming
// what is inconsistent (no frames, a frame of the wrong size, a mask outside the run).
std::string write_run(const Run& run);
// The same written to `path`; throws std::runtime_error naming the file.
void write_run_file(const Run& run, const std::string& path);

// The identity of a CT's patient (the tags as its files hold them: hostile bytes), checked
// before a run carries it: PN and LO values of at most 64 characters of printable ASCII (DICOM's
// default repertoire; no backslash, which would make several values), a birth date that is a real
// YYYYMMDD from 1850 to today or empty, a sex of M, F, O or empty, and a name or an ID. Throws
// std::invalid_argument naming the tag and what is wrong. The study UID stays empty (a run's
// study is its session's, not the CT's).
Identity patient_identity(const std::string& name, const std::string& id,
                          const std::string& birth_date, const std::string& sex);

// A new DICOM UID (DCMTK's generator, under its site root).
std::string new_uid();

// "LAO 30 CRA 15": the angles in the clinical notation.
std::string clinical_angles(double primary_deg, double secondary_deg);

}  // namespace fluoro::dicom
