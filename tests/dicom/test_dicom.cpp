// Recorded runs as DICOM XA (dicom/): dicom3tools' dciodvfy finds no error in what
// fluoro_dicom writes, and DCMTK reads back the frames, the timing, the angles, the masks, the
// dose and the Modality LUT as they were given.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <stdexcept>
#include <string>

#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcitem.h>

#include "commands.h"
#include "fluoro/dicom/run.h"

namespace fluoro::dicom {
namespace {

using test::run_command;
using test::temp_file;

// A 32 x 24 run of five frames: a ramp shifted by the frame number, the C-arm rotating 5
// degrees a frame, a mask at frame 1 and another at frame 4, the blades in from two sides.
Run sample_run() {
  Run r;
  r.cols = 32;
  r.rows = 24;
  r.window_lo = 0.5;
  r.window_hi = 6.5;
  r.pixel_spacing_mm[0] = 12.5;
  r.pixel_spacing_mm[1] = 9.375;
  r.sid_mm = 1100;
  r.sod_mm = 750;
  r.table_mm = {10, -20, 30};
  r.collimation[0] = 0.25;  // left
  r.collimation[3] = 0.5;   // bottom
  r.kvp = 72;
  r.ma = 12.5;
  r.pulse_ms = 6;
  r.fps = 15;
  r.air_kerma_mgy = 1.25;
  r.dap_gy_cm2 = 0.0375;
  r.contrast = true;
  r.masks = {{1, 1, 3}, {4, 4, 5}};
  r.date = "20261221";
  r.time = "101500.250000";
  r.description = "DSA run 1";
  for (int k = 0; k < 5; ++k) {
    auto px = std::make_shared<std::vector<std::uint16_t>>(std::size_t(r.cols * r.rows));
    for (std::size_t i = 0; i < px->size(); ++i) (*px)[i] = std::uint16_t(i * 50 + k * 1000);
    r.frames.push_back({px, k * 66.7 + (k >= 3 ? 66.7 : 0), -10.0 + 5 * k, 2.0});
  }
  return r;
}

double number(DcmItem& d, const DcmTagKey& tag, unsigned long at = 0) {
  Float64 v = 0;
  EXPECT_TRUE(d.findAndGetFloat64(tag, v, at).good())
      << DcmTag(tag).getTagName() << "[" << at << "]";
  return v;
}
std::string text(DcmItem& d, const DcmTagKey& tag) {
  OFString v;
  d.findAndGetOFStringArray(tag, v);
  return v.c_str();
}

TEST(DicomRun, DciodvfyFindsNoErrorInADsaRun) {
  if (run_command("command -v dciodvfy").empty())
    FAIL() << "dciodvfy is not installed (Debian dicom3tools; scripts/install-deps.sh --test)";
  const auto path = temp_file("dsa.dcm");
  write_run_file(sample_run(), path.string());
  const std::string report = run_command("dciodvfy " + path.string());
  EXPECT_NE(report.find("XAImage"), std::string::npos) << report;
  EXPECT_EQ(report.find("Error"), std::string::npos) << report;
  std::filesystem::remove(path);
}

TEST(DicomRun, ReadsBackAsWritten) {
  const dicom::Run r = sample_run();
  const auto path = temp_file("read.dcm");
  write_run_file(r, path.string());
  DcmFileFormat file;
  ASSERT_TRUE(file.loadFile(path.c_str()).good());
  DcmDataset& d = *file.getDataset();
  EXPECT_EQ(text(d, DCM_SOPClassUID), "1.2.840.10008.5.1.4.1.1.12.1");  // XA Image Storage
  EXPECT_EQ(text(d, DCM_Modality), "XA");
  EXPECT_EQ(text(d, DCM_PatientName), "TRAINING^PATIENT");
  EXPECT_EQ(text(d, DCM_NumberOfFrames), "5");
  Uint16 rows = 0, cols = 0;
  d.findAndGetUint16(DCM_Rows, rows);
  d.findAndGetUint16(DCM_Columns, cols);
  EXPECT_EQ(rows, 24);
  EXPECT_EQ(cols, 32);
  // Every frame's pixels, in order.
  const Uint16* px = nullptr;
  unsigned long count = 0;
  ASSERT_TRUE(d.findAndGetUint16Array(DCM_PixelData, px, &count).good());
  ASSERT_EQ(count, 5ul * 32 * 24);
  for (int k = 0; k < 5; ++k)
    for (std::size_t i = 0; i < 32 * 24; i += 97)
      ASSERT_EQ(px[k * 32 * 24 + i], (*r.frames[std::size_t(k)].pixels)[i]) << k << " " << i;
  // Frame times (the fourth came a tick late: a vector) and the C-arm's angles, each the first
  // frame's plus its increment (PS3.3 C.8.7.5.1.3): -10, -5, 0, 5, 10.
  const double times[] = {0, 66.7, 66.7, 133.4, 66.7};
  for (unsigned long k = 0; k < 5; ++k) {
    EXPECT_NEAR(number(d, DCM_FrameTimeVector, k), times[k], 1e-6) << k;
    EXPECT_NEAR(
        number(d, DCM_PositionerPrimaryAngle) + number(d, DCM_PositionerPrimaryAngleIncrement, k),
        -10.0 + 5.0 * double(k), 1e-9)
        << k;
    EXPECT_NEAR(number(d, DCM_PositionerSecondaryAngleIncrement, k), 0.0, 1e-9) << k;
  }
  EXPECT_FALSE(d.tagExists(DCM_FrameTime));
  EXPECT_EQ(text(d, DCM_PositionerMotion), "DYNAMIC");
  EXPECT_NEAR(number(d, DCM_PositionerPrimaryAngle), -10, 1e-9);
  EXPECT_NEAR(number(d, DCM_PositionerSecondaryAngle), 2, 1e-9);
  EXPECT_NEAR(number(d, DCM_DistanceSourceToDetector), 1100, 1e-9);
  EXPECT_NEAR(number(d, DCM_DistanceSourceToPatient), 750, 1e-9);
  EXPECT_NEAR(number(d, DCM_ImagerPixelSpacing, 0), 12.5, 1e-9);
  EXPECT_NEAR(number(d, DCM_ImagerPixelSpacing, 1), 9.375, 1e-9);
  EXPECT_NEAR(number(d, DCM_KVP), 72, 1e-9);
  EXPECT_EQ(text(d, DCM_XRayTubeCurrent), "13");  // IS: whole mA
  EXPECT_NEAR(number(d, DCM_XRayTubeCurrentInmA), 12.5, 1e-9);
  // Over the run's 5 pulses of 6 ms at 12.5 mA (C.8.7.2.1.1), the pulse itself apart.
  EXPECT_EQ(text(d, DCM_ExposureTime), "30");
  EXPECT_NEAR(number(d, DCM_ExposureTimeInms), 30, 1e-9);
  EXPECT_NEAR(number(d, DCM_AveragePulseWidth), 6, 1e-9);
  EXPECT_EQ(text(d, DCM_ExposureInuAs), "375");
  EXPECT_EQ(text(d, DCM_Exposure), "0");  // IS mAs: 0.375 rounds to 0
  EXPECT_EQ(text(d, DCM_RadiationSetting), "GR");
  EXPECT_NEAR(number(d, DCM_EntranceDoseInmGy), 1.25, 1e-9);
  EXPECT_NEAR(number(d, DCM_ImageAndFluoroscopyAreaDoseProduct), 0.375, 1e-9);  // dGy cm^2
  EXPECT_NEAR(number(d, DCM_TableTopLongitudinalPosition), 30, 1e-9);
  EXPECT_NEAR(number(d, DCM_TableTopVerticalPosition), 20, 1e-9);
  // The blades: 8 of 32 columns from the left, 12 of 24 rows from the bottom.
  EXPECT_EQ(text(d, DCM_CollimatorLeftVerticalEdge), "9");
  EXPECT_EQ(text(d, DCM_CollimatorRightVerticalEdge), "32");
  EXPECT_EQ(text(d, DCM_CollimatorUpperHorizontalEdge), "1");
  EXPECT_EQ(text(d, DCM_CollimatorLowerHorizontalEdge), "12");
  EXPECT_EQ(text(d, DCM_ContrastBolusAgent), "IODINE");
  // The masks: frame 1 off frames 1-3, frame 4 off frames 4-5.
  EXPECT_EQ(text(d, DCM_RecommendedViewingMode), "SUB");
  for (int k = 0; k < 2; ++k) {
    DcmItem* m = nullptr;
    ASSERT_TRUE(d.findAndGetSequenceItem(DCM_MaskSubtractionSequence, m, k).good());
    EXPECT_EQ(text(*m, DCM_MaskOperation), "AVG_SUB");
    EXPECT_EQ(text(*m, DCM_MaskFrameNumbers), k ? "4" : "1");
    EXPECT_EQ(text(*m, DCM_ApplicableFrameRange), k ? "4\\5" : "1\\3");
  }
  // The Modality LUT gives I/I0 back: stored 0 is p = hi, 65535 is p = lo (fluoroscopy look).
  DcmItem* lut = nullptr;
  ASSERT_TRUE(d.findAndGetSequenceItem(DCM_ModalityLUTSequence, lut, 0).good());
  const Uint16* data = nullptr;
  ASSERT_TRUE(lut->findAndGetUint16Array(DCM_LUTData, data, &count).good());
  ASSERT_EQ(count, 65536ul);
  EXPECT_NEAR(data[0], 65535 * std::exp(-6.5), 0.5);
  EXPECT_NEAR(data[65535], 65535 * std::exp(-0.5), 0.5);
  EXPECT_NEAR(data[32768], 65535 * std::exp(-(0.5 + (1 - 32768 / 65535.0) * 6.0)), 0.5);
  std::filesystem::remove(path);
}

// A run at one rate has a Frame Time, not a vector; a long moving run stays readable: no value
// past the 64 KiB a DS holds (DCMTK would write it as UN), the angles to 0.1 degree there, and
// past kMaxRunFrames a clear refusal.
TEST(DicomRun, LongAndRegularRunsFitTheirValues) {
  dicom::Run r = sample_run();
  r.masks.clear();
  r.frames.resize(1);
  for (int k = 1; k < 7000; ++k)
    r.frames.push_back({r.frames[0].pixels, k * 1000.0 / 15, -10.0 + 0.0031234567 * k, 2.0});
  const auto path = temp_file("long.dcm");
  write_run_file(r, path.string());
  DcmFileFormat file;
  ASSERT_TRUE(file.loadFile(path.c_str()).good());
  DcmDataset& d = *file.getDataset();
  EXPECT_FALSE(d.tagExists(DCM_FrameTimeVector));
  EXPECT_NEAR(number(d, DCM_FrameTime), 1000.0 / 15, 1e-6);
  DcmElement* e = nullptr;
  ASSERT_TRUE(d.findAndGetElement(DCM_PositionerPrimaryAngleIncrement, e).good());
  EXPECT_EQ(e->getVR(), EVR_DS);
  EXPECT_EQ(e->getVM(), 7000ul);
  EXPECT_LE(e->getLength(), 65534u);
  EXPECT_NEAR(number(d, DCM_PositionerPrimaryAngleIncrement, 6999), 0.0031234567 * 6999, 0.05);
  // Frame 5's 0.0156 degrees, at 0.1 degree:
  EXPECT_NEAR(number(d, DCM_PositionerPrimaryAngleIncrement, 5), 0.0, 1e-9);
  std::filesystem::remove(path);
  r.frames.resize(std::size_t(kMaxRunFrames) + 100, r.frames.back());
  for (std::size_t k = 7000; k < r.frames.size(); ++k) r.frames[k].time_ms = double(k) * 66.7;
  try {
    write_run_file(r, path.string());
    ADD_FAILURE() << "a run past kMaxRunFrames was written";
  } catch (const std::runtime_error& ex) {
    EXPECT_NE(std::string(ex.what()).find("angle increments"), std::string::npos) << ex.what();
  }
}

TEST(DicomRun, AStillFluoroscopyRunHasNoMasksOrIncrements) {
  dicom::Run r = sample_run();
  r.masks.clear();
  r.contrast = false;
  for (auto& f : r.frames) f.primary_deg = 30;
  const auto path = temp_file("still.dcm");
  write_run_file(r, path.string());
  DcmFileFormat file;
  ASSERT_TRUE(file.loadFile(path.c_str()).good());
  DcmDataset& d = *file.getDataset();
  EXPECT_EQ(text(d, DCM_PositionerMotion), "STATIC");
  EXPECT_FALSE(d.tagExists(DCM_PositionerPrimaryAngleIncrement));
  EXPECT_FALSE(d.tagExists(DCM_MaskSubtractionSequence));
  EXPECT_FALSE(d.tagExists(DCM_ContrastBolusAgent));
  EXPECT_EQ(text(d, DCM_RadiationSetting), "SC");
  const std::string report = run_command("dciodvfy " + path.string());
  EXPECT_EQ(report.find("Error"), std::string::npos) << report;
  std::filesystem::remove(path);
}

TEST(DicomRun, InconsistentRunsAreRefusedByName) {
  dicom::Run r = sample_run();
  r.frames[2].pixels = std::make_shared<std::vector<std::uint16_t>>(10);
  try {
    write_run(r);
    FAIL() << "a short frame was written";
  } catch (const std::invalid_argument& e) {
    EXPECT_STREQ(e.what(), "frame 3 is not 32 x 24");
  }
  r = sample_run();
  r.masks = {{6, 1, 5}};
  EXPECT_THROW(write_run(r), std::invalid_argument);
  r = sample_run();
  r.frames.clear();
  EXPECT_THROW(write_run(r), std::invalid_argument);
  r = sample_run();
  r.window_hi = r.window_lo;
  EXPECT_THROW(write_run(r), std::invalid_argument);
  EXPECT_THROW(write_run_file(sample_run(), "/nonexistent/dir/x.dcm"), std::runtime_error);
}

// A CT's patient tags are file bytes: each refusal names the tag; what passes is written as is.
TEST(DicomRun, APatientsIdentityIsCheckedBeforeARunCarriesIt) {
  const Identity ok = patient_identity("Pancreas-CT-CB_001", "Pancreas-CT-CB_001", "", "M");
  EXPECT_EQ(ok.patient_name, "Pancreas-CT-CB_001");
  EXPECT_EQ(ok.sex, "M");
  EXPECT_TRUE(ok.study_uid.empty());
  EXPECT_EQ(patient_identity("", "LIDC-IDRI-0001", "", "").patient_id, "LIDC-IDRI-0001");
  EXPECT_EQ(patient_identity("DOE^JANE", "7", "20000229", "F").birth_date, "20000229");
  auto refusal = [](const std::string& name, const std::string& id, const std::string& birth,
                    const std::string& sex) {
    try {
      patient_identity(name, id, birth, sex);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("accepted");
  };
  EXPECT_EQ(refusal(std::string(65, 'A'), "1", "", ""),
            "PatientName (0010,0010) is 65 characters (at most 64)");
  EXPECT_EQ(refusal("M\xc3\xbcller", "1", "", ""),
            "PatientName (0010,0010) holds a byte that is not printable ASCII");
  EXPECT_EQ(refusal("A\nB", "1", "", ""),
            "PatientName (0010,0010) holds a byte that is not printable ASCII");
  EXPECT_EQ(refusal(std::string("A\0B", 3), "1", "", ""),
            "PatientName (0010,0010) holds a byte that is not printable ASCII");
  EXPECT_EQ(refusal("A", "1\\2", "", ""), "PatientID (0010,0020) holds '\\' (several values)");
  EXPECT_EQ(refusal("", "", "", ""), "PatientName (0010,0010) and PatientID (0010,0020) are empty");
  for (const char* date :
       {"2001", "20010230", "19000229", "2001-1-1", "18000101", "20011301", "29991231"})
    EXPECT_EQ(refusal("A", "1", date, ""),
              "PatientBirthDate (0010,0030) is not a date (YYYYMMDD, 1850 to today)")
        << date;
  EXPECT_EQ(refusal("A", "1", "", "male"), "PatientSex (0010,0040) is not M, F or O");
  // What passes writes a file dciodvfy accepts, with the patient's tags.
  dicom::Run r = sample_run();
  r.identity = ok;
  const auto path = temp_file("identity.dcm");
  write_run_file(r, path.string());
  DcmFileFormat file;
  ASSERT_TRUE(file.loadFile(path.c_str()).good());
  EXPECT_EQ(text(*file.getDataset(), DCM_PatientName), "Pancreas-CT-CB_001");
  EXPECT_EQ(text(*file.getDataset(), DCM_PatientSex), "M");
  const std::string report = run_command("dciodvfy " + path.string());
  EXPECT_NE(report.find("XAImage"), std::string::npos) << report;
  EXPECT_EQ(report.find("Error"), std::string::npos) << report;
  std::filesystem::remove(path);
}

TEST(DicomRun, ClinicalAngleNotation) {
  EXPECT_EQ(clinical_angles(30, 15), "LAO 30 CRA 15");
  EXPECT_EQ(clinical_angles(-45.4, -20.6), "RAO 45 CAU 21");
  EXPECT_EQ(clinical_angles(0, 0), "LAO 0 CRA 0");
}

}  // namespace
}  // namespace fluoro::dicom
