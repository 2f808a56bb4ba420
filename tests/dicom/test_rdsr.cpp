// Dose reports as DICOM X-Ray Radiation Dose SR (dicom/rdsr.h): dicom3tools' dciodvfy finds no
// error, DCMTK's dsrdump reads the tree, and the numbers read back are those written.
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <string>

#include <gtest/gtest.h>

#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmsr/codes/dcm.h>
#include <dcmtk/dcmsr/dsrdoc.h>

#include "commands.h"
#include "fluoro/dicom/rdsr.h"

namespace fluoro {
namespace {

using test::run_command;

// A session's report: one fluoroscopy event and one acquisition, the totals their sums.
dicom::DoseReport sample_report() {
  dicom::DoseReport r;
  r.started = "20261224100000.000000";
  r.ended = "20261224100512.500000";
  r.date = "20261224";
  r.time = "100600";
  r.software_version = "test";
  dicom::DoseEvent f;
  f.started = r.started;
  f.dap_gy_m2 = 2.0e-6;
  f.dose_rp_gy = 1.5e-4;
  f.primary_deg = -30;
  f.primary_end_deg = 30;
  f.secondary_deg = f.secondary_end_deg = 10;
  f.kvp = 80;
  f.ma = 10;
  f.pulse_ms = 8;
  f.pulse_rate_hz = 15;
  f.pulses = 150;
  f.duration_s = 10;
  f.sid_mm = 1100;
  f.sod_mm = 750;
  dicom::DoseEvent a = f;
  a.acquisition = true;
  a.started = "20261224100500.000000";
  a.dap_gy_m2 = 3.0e-6;
  a.dose_rp_gy = 2.5e-4;
  a.pulses = 30;
  a.duration_s = 2;
  r.events = {f, a};
  r.fluoro_dap_gy_m2 = f.dap_gy_m2;
  r.acquisition_dap_gy_m2 = a.dap_gy_m2;
  r.dap_total_gy_m2 = f.dap_gy_m2 + a.dap_gy_m2;
  r.fluoro_dose_rp_gy = f.dose_rp_gy;
  r.acquisition_dose_rp_gy = a.dose_rp_gy;
  r.dose_rp_total_gy = f.dose_rp_gy + a.dose_rp_gy;
  r.fluoro_time_s = 10;
  r.acquisition_time_s = 2;
  r.radiographic_frames = 30;
  return r;
}

std::filesystem::path write(const dicom::DoseReport& r, const std::string& name) {
  const auto path = test::temp_file(name);
  const std::string bytes = dicom::write_rdsr(r);
  std::ofstream(path, std::ios::binary).write(bytes.data(), std::streamsize(bytes.size()));
  return path;
}

TEST(Rdsr, DciodvfyAndDsrdumpReadAReportWithoutError) {
  if (run_command("command -v dciodvfy").empty())
    FAIL() << "dciodvfy is not installed (Debian dicom3tools; scripts/install-deps.sh --test)";
  const auto path = write(sample_report(), "rdsr.dcm");
  const std::string report = run_command("dciodvfy " + path.string());
  std::printf("%s\n", report.c_str());
  EXPECT_NE(report.find("XRayRadiationDoseSR"), std::string::npos) << report;
  EXPECT_EQ(report.find("Error"), std::string::npos) << report;
  const std::string dump = run_command("dsrdump " + path.string());
  std::printf("%s\n", dump.c_str());
  EXPECT_NE(dump.find("X-Ray Radiation Dose Report"), std::string::npos) << dump;
  EXPECT_EQ(dump.find("E: "), std::string::npos) << dump;
  EXPECT_EQ(dump.find("W: "), std::string::npos) << dump;
  std::filesystem::remove(path);
}

// DCMTK reads the tree back: the totals and an event's numbers are those written, and a
// report's given instance UIDs are kept (an ended session's report is one instance).
TEST(Rdsr, TheNumbersReadBackAsWritten) {
  dicom::DoseReport r = sample_report();
  r.sop_uid = "1.2.826.0.1.3680043.9.7433.1.1";
  r.series_uid = "1.2.826.0.1.3680043.9.7433.1.2";
  r.identity.study_uid = "1.2.826.0.1.3680043.9.7433.1.3";
  const auto path = write(r, "rdsr-read.dcm");
  DcmFileFormat file;
  ASSERT_TRUE(file.loadFile(path.c_str()).good());
  DSRDocument doc;
  ASSERT_TRUE(doc.read(*file.getDataset()).good());
  OFString sop, series, study;
  doc.getSOPInstanceUID(sop);
  doc.getSeriesInstanceUID(series);
  doc.getStudyInstanceUID(study);
  EXPECT_EQ(std::string(sop.c_str()), r.sop_uid);
  EXPECT_EQ(std::string(series.c_str()), r.series_uid);
  EXPECT_EQ(std::string(study.c_str()), r.identity.study_uid);
  EXPECT_EQ(doc.getCompletionFlag(), DSRTypes::CF_Complete);
  DSRDocumentTree& t = doc.getTree();
  const auto value = [&](const DSRCodedEntryValue& name) {
    EXPECT_GT(t.gotoNamedNode(name), 0u) << name.getCodeMeaning();
    return std::stod(t.getCurrentContentItem().getNumericValue().getNumericValue().c_str());
  };
  EXPECT_DOUBLE_EQ(value(CODE_DCM_DoseAreaProductTotal), 5e-6);
  EXPECT_DOUBLE_EQ(value(CODE_DCM_FluoroDose_RP_Total), 1.5e-4);
  EXPECT_DOUBLE_EQ(value(CODE_DCM_TotalAcquisitionTime), 2);
  EXPECT_DOUBLE_EQ(value(CODE_DCM_TotalNumberOfRadiographicFrames), 30);
  EXPECT_DOUBLE_EQ(value(CODE_DCM_NumberOfPulses), 150);  // the first event's
  EXPECT_DOUBLE_EQ(value(CODE_DCM_PositionerPrimaryEndAngle), 30);
  std::filesystem::remove(path);
}

TEST(Rdsr, ValuesDicomCannotCarryAreRefusedByName) {
  dicom::DoseReport r = sample_report();
  r.events[1].dap_gy_m2 = std::nan("");
  try {
    dicom::write_rdsr(r);
    FAIL() << "a NaN dose was written";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("Dose Area Product"), std::string::npos) << e.what();
  }
  r = sample_report();
  r.events[0].started = "yesterday";
  try {
    dicom::write_rdsr(r);
    FAIL() << "a malformed date-time was written";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("DateTime Started"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace fluoro
