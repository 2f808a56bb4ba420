// DCMTK writes the file; this translation unit is the only one that sees it. The attributes
// are those of the X-Ray Angiographic Image IOD (PS3.3 A.14): an angiographic C-arm stores its
// fluoroscopy and its DSA runs as XA, whose XA Positioner module carries the C-arm's angles
// (XRF's positioner has none). docs/PROTOCOL.md, "Recorded runs", lists what each tag holds.
#include "fluoro/dicom/run.h"

#include "part10.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <fstream>
#include <stdexcept>
#include <utility>

#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcitem.h>
#include <dcmtk/dcmdata/dcostrmb.h>
#include <dcmtk/dcmdata/dcpixel.h>
#include <dcmtk/dcmdata/dcuid.h>

namespace fluoro::dicom {
namespace {

// DS values: at most 16 characters.
std::string ds(double v) {
  char buf[32];
  for (int digits = 10; digits > 0; --digits) {
    std::snprintf(buf, sizeof buf, "%.*g", digits, std::abs(v) < 1e-9 ? 0.0 : v);
    if (std::strlen(buf) <= 16) break;
  }
  return buf;
}
std::string is(double v) { return std::to_string(std::lround(v)); }
template <class T>
std::string joined(const std::vector<T>& values, std::string (*f)(double)) {
  std::string s;
  for (std::size_t k = 0; k < values.size(); ++k) {
    if (k) s += '\\';
    s += f(double(values[k]));
  }
  return s;
}

// The most a multi-valued DS holds in explicit VR little endian (a 16-bit, even length); past it
// DCMTK writes the element as UN, which readers cannot read.
constexpr std::size_t kMaxValueBytes = 65534;

// Angles to 0.1 degree, in at most 7 characters ("-180.0\\"): what a long run's increments
// fall back to.
std::string tenth(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.1f", std::abs(v) < 0.05 ? 0.0 : v);
  return buf;
}

void put(DcmItem& item, const DcmTagKey& tag, const std::string& value) {
  const OFCondition c = item.putAndInsertString(tag, value.c_str());
  if (c.bad())
    throw std::runtime_error("DICOM: cannot set " + std::string(DcmTag(tag).getTagName()) + ": " +
                             c.text());
}

// Patient Orientation: the patient directions of the rows (along u) and the columns (along v),
// each up to three letters, strongest first.
std::string orientation_of(const std::array<double, 3>& w) {
  const char* plus = "LPH";  // LPS: +x left, +y posterior, +z head
  const char* minus = "RAF";
  std::array<int, 3> order{0, 1, 2};
  std::sort(order.begin(), order.end(),
            [&](int a, int b) { return std::abs(w[a]) > std::abs(w[b]); });
  std::string s;
  for (int a : order)
    if (std::abs(w[a]) > 0.25) s += w[a] > 0 ? plus[a] : minus[a];
  return s;
}

void check(const Run& r) {
  if (r.frames.empty()) throw std::invalid_argument("a run needs at least one frame");
  if (!(r.window_hi > r.window_lo)) throw std::invalid_argument("a run's window needs hi > lo");
  if (r.cols < 1 || r.rows < 1 || r.cols > 65535 || r.rows > 65535)
    throw std::invalid_argument("a run's frames must be 1..65535 pixels a side");
  const std::size_t n = std::size_t(r.cols) * std::size_t(r.rows);
  for (std::size_t k = 0; k < r.frames.size(); ++k)
    if (!r.frames[k].pixels || r.frames[k].pixels->size() != n)
      throw std::invalid_argument("frame " + std::to_string(k + 1) + " is not " +
                                  std::to_string(r.cols) + " x " + std::to_string(r.rows));
  const int count = int(r.frames.size());
  for (const Mask& m : r.masks)
    if (m.mask < 1 || m.mask > count || m.first < 1 || m.last < m.first || m.last > count)
      throw std::invalid_argument("a mask names frames outside the run's 1.." +
                                  std::to_string(count));
}

std::unique_ptr<DcmFileFormat> dataset_of(const Run& r) {
  check(r);
  auto file = std::make_unique<DcmFileFormat>();
  DcmDataset& d = *file->getDataset();
  const int count = int(r.frames.size());
  const bool dsa = !r.masks.empty();
  const RunFrame& first = r.frames.front();

  // SOP Common, Patient, General Study, General Series, General Equipment.
  put(d, DCM_SpecificCharacterSet, "ISO_IR 192");
  put(d, DCM_SOPClassUID, UID_XRayAngiographicImageStorage);
  put(d, DCM_SOPInstanceUID, r.sop_uid.empty() ? new_uid() : r.sop_uid);
  put(d, DCM_InstanceCreationDate, r.date);
  put(d, DCM_InstanceCreationTime, r.time);
  put(d, DCM_PatientName, r.identity.patient_name);
  put(d, DCM_PatientID, r.identity.patient_id);
  put(d, DCM_PatientBirthDate, r.identity.birth_date);
  put(d, DCM_PatientSex, r.identity.sex);
  put(d, DCM_StudyInstanceUID, r.identity.study_uid.empty() ? new_uid() : r.identity.study_uid);
  put(d, DCM_StudyDate, r.date);
  put(d, DCM_StudyTime, r.time);
  put(d, DCM_ReferringPhysicianName, "");
  put(d, DCM_StudyID, "FLUORO");
  put(d, DCM_AccessionNumber, "");
  put(d, DCM_Modality, "XA");
  put(d, DCM_SeriesInstanceUID, r.series_uid.empty() ? new_uid() : r.series_uid);
  put(d, DCM_Laterality, "");
  put(d, DCM_SeriesNumber, std::to_string(r.series_number));
  put(d, DCM_SeriesDescription, r.description);
  put(d, DCM_SeriesDate, r.date);
  put(d, DCM_SeriesTime, r.time);
  put(d, DCM_Manufacturer, "Fluoro");
  put(d, DCM_ManufacturerModelName, "fluorod (simulated C-arm)");
  put(d, DCM_SoftwareVersions, r.software_version.empty() ? "unknown" : r.software_version);

  // General Image, Image Pixel, Multi-frame, Cine.
  put(d, DCM_ImageType, "DERIVED\\PRIMARY\\SINGLE PLANE");
  put(d, DCM_DerivationDescription,
      "Simulated fluoroscopy: Beer-Lambert projection of a CT volume");
  put(d, DCM_InstanceNumber, "1");
  put(d, DCM_PatientOrientation, orientation_of(r.u) + "\\" + orientation_of(r.v));
  put(d, DCM_ContentDate, r.date);
  put(d, DCM_ContentTime, r.time);
  put(d, DCM_AcquisitionDate, r.date);
  put(d, DCM_AcquisitionTime, r.time);
  put(d, DCM_AcquisitionDateTime, r.date + r.time);
  put(d, DCM_LossyImageCompression, "00");
  put(d, DCM_SamplesPerPixel, "1");
  put(d, DCM_PhotometricInterpretation, "MONOCHROME2");
  put(d, DCM_Rows, std::to_string(r.rows));
  put(d, DCM_Columns, std::to_string(r.cols));
  put(d, DCM_BitsAllocated, "16");
  put(d, DCM_BitsStored, "16");
  put(d, DCM_HighBit, "15");
  put(d, DCM_PixelRepresentation, "0");
  put(d, DCM_WindowCenter, "32767.5");
  put(d, DCM_WindowWidth, "65536");
  put(d, DCM_PixelIntensityRelationship, "LOG");  // linear in -ln(I/I0) within the window
  put(d, DCM_PixelIntensityRelationshipSign, r.radiograph ? "-1" : "1");
  {  // The Modality LUT LOG asks for: each stored value back to I/I0, scaled to 0..65535.
    DcmItem* lut = nullptr;
    if (d.findOrCreateSequenceItem(DCM_ModalityLUTSequence, lut, 0).bad() || !lut)
      throw std::runtime_error("DICOM: cannot add the Modality LUT");
    std::vector<Uint16> data(65536);
    for (std::size_t k = 0; k < data.size(); ++k) {
      const double g = double(k) / 65535.0;
      const double p = r.window_lo + (r.radiograph ? g : 1 - g) * (r.window_hi - r.window_lo);
      data[k] = Uint16(std::lround(65535.0 * std::exp(-p)));
    }
    const Uint16 descriptor[3] = {0, 0, 16};  // 65536 entries from stored value 0, 16 bits
    if (lut->putAndInsertUint16Array(DCM_LUTDescriptor, descriptor, 3).bad() ||
        lut->putAndInsertUint16Array(DCM_LUTData, data.data(), 65536).bad())
      throw std::runtime_error("DICOM: cannot set the Modality LUT");
    put(*lut, DCM_ModalityLUTType, "US");
    put(*lut, DCM_LUTExplanation, "I/I0 x 65535");
  }
  put(d, DCM_NumberOfFrames, std::to_string(count));

  // Per frame: the interval from the frame before (the first is 0), and the C-arm's angles as
  // offsets from the first frame's (PS3.3 C.8.7.5.1.3: an angle is the first frame's plus its
  // increment, not the sum of the increments before it).
  bool moved = false;
  std::vector<double> times, primary, secondary;
  for (int k = 0; k < count; ++k) {
    const RunFrame& f = r.frames[std::size_t(k)];
    const RunFrame& before = r.frames[std::size_t(std::max(0, k - 1))];
    times.push_back(f.time_ms - before.time_ms);
    primary.push_back(f.primary_deg - first.primary_deg);
    secondary.push_back(f.secondary_deg - first.secondary_deg);
    moved = moved || f.primary_deg != first.primary_deg || f.secondary_deg != first.secondary_deg;
  }
  // Frame Time when the frames came at one rate (or when the vector would not fit a DS value:
  // then the mean interval), the Frame Time Vector when skipped ticks made them irregular.
  double lo = 1e300, hi = -1e300, sum = 0;
  for (int k = 1; k < count; ++k) {
    lo = std::min(lo, times[std::size_t(k)]);
    hi = std::max(hi, times[std::size_t(k)]);
    sum += times[std::size_t(k)];
  }
  const std::string vector = joined(times, ds);
  if (count > 1 && hi - lo > 0.01 && vector.size() <= kMaxValueBytes) {
    if (d.putAndInsertTagKey(DCM_FrameIncrementPointer, DCM_FrameTimeVector).bad())
      throw std::runtime_error("DICOM: cannot set the Frame Increment Pointer");
    put(d, DCM_FrameTimeVector, vector);
  } else {
    if (d.putAndInsertTagKey(DCM_FrameIncrementPointer, DCM_FrameTime).bad())
      throw std::runtime_error("DICOM: cannot set the Frame Increment Pointer");
    put(d, DCM_FrameTime, ds(count > 1 ? sum / (count - 1) : 1000.0 / std::max(r.fps, 1e-3)));
  }
  put(d, DCM_CineRate, is(r.fps));
  put(d, DCM_RecommendedDisplayFrameRate, is(r.fps));
  put(d, DCM_ActualFrameDuration, is(std::max(1.0, r.pulse_ms)));
  put(d, DCM_StartTrim, "1");
  put(d, DCM_StopTrim, std::to_string(count));

  // X-Ray Acquisition: one pulse per frame.
  put(d, DCM_KVP, ds(r.kvp));
  put(d, DCM_RadiationSetting, dsa ? "GR" : "SC");
  put(d, DCM_RadiationMode, "PULSED");
  put(d, DCM_XRayTubeCurrent, is(r.ma));
  put(d, DCM_XRayTubeCurrentInmA, ds(r.ma));
  // Over the run (C.8.7.2.1.1: a multi-frame image's exposure time is the pulse width times the
  // frames); the pulse itself is the Average Pulse Width.
  const double run_ms = r.pulse_ms * count;
  put(d, DCM_ExposureTime, is(run_ms));
  put(d, DCM_ExposureTimeInms, ds(run_ms));
  put(d, DCM_AveragePulseWidth, ds(r.pulse_ms));
  put(d, DCM_Exposure, is(r.ma * run_ms / 1000));
  put(d, DCM_ExposureInuAs, is(r.ma * run_ms));
  put(d, DCM_Grid, r.grid ? "IN" : "NONE");
  put(d, DCM_ImagerPixelSpacing, ds(r.pixel_spacing_mm[0]) + "\\" + ds(r.pixel_spacing_mm[1]));
  put(d, DCM_FieldOfViewShape, "RECTANGLE");
  put(d, DCM_FieldOfViewDimensions,
      is(r.pixel_spacing_mm[1] * r.cols) + "\\" + is(r.pixel_spacing_mm[0] * r.rows));
  put(d, DCM_FilterMaterial, "ALUMINUM\\COPPER");
  put(d, DCM_FilterThicknessMinimum, ds(r.al_mm) + "\\" + ds(r.cu_mm));
  put(d, DCM_FilterThicknessMaximum, ds(r.al_mm) + "\\" + ds(r.cu_mm));
  // Dose as the console reports it: reference air kerma (mGy) and the kerma-area product
  // (dGy cm^2).
  put(d, DCM_EntranceDoseInmGy, ds(r.air_kerma_mgy));
  put(d, DCM_ImageAndFluoroscopyAreaDoseProduct, ds(r.dap_gy_cm2 * 10));

  // X-Ray Collimator: pixel columns and rows (1-based) of the open field's edges.
  put(d, DCM_CollimatorShape, "RECTANGULAR");
  put(d, DCM_CollimatorLeftVerticalEdge, is(r.collimation[0] * r.cols + 1));
  put(d, DCM_CollimatorRightVerticalEdge, is((1 - r.collimation[1]) * r.cols));
  put(d, DCM_CollimatorUpperHorizontalEdge, is(r.collimation[2] * r.rows + 1));
  put(d, DCM_CollimatorLowerHorizontalEdge, is((1 - r.collimation[3]) * r.rows));

  // XA Positioner and the table.
  put(d, DCM_DistanceSourceToDetector, ds(r.sid_mm));
  put(d, DCM_DistanceSourceToPatient, ds(r.sod_mm));
  put(d, DCM_EstimatedRadiographicMagnificationFactor, ds(r.sid_mm / r.sod_mm));
  put(d, DCM_PositionerMotion, moved ? "DYNAMIC" : "STATIC");
  put(d, DCM_PositionerPrimaryAngle, ds(first.primary_deg));
  put(d, DCM_PositionerSecondaryAngle, ds(first.secondary_deg));
  if (moved) {  // per frame, the offset from the first frame's angle (the first is 0)
    for (auto [tag, values] : {std::pair{DCM_PositionerPrimaryAngleIncrement, &primary},
                               std::pair{DCM_PositionerSecondaryAngleIncrement, &secondary}}) {
      std::string text = joined(*values, ds);
      if (text.size() > kMaxValueBytes) text = joined(*values, tenth);
      if (text.size() > kMaxValueBytes || count > kMaxRunFrames)
        throw std::runtime_error("DICOM: a moving run of " + std::to_string(count) +
                                 " frames: its angle increments do not fit a DS value (at most " +
                                 std::to_string(kMaxRunFrames) + " frames a run)");
      put(d, tag, text);
    }
  }
  put(d, DCM_TableTopLateralPosition, ds(r.table_mm[0]));
  put(d, DCM_TableTopLongitudinalPosition, ds(r.table_mm[2]));
  put(d, DCM_TableTopVerticalPosition, ds(-r.table_mm[1]));

  // Contrast/Bolus, when a bolus was in the run.
  if (r.contrast) {
    put(d, DCM_ContrastBolusAgent, "IODINE");
    put(d, DCM_ContrastBolusRoute, "INTRA-ARTERIAL");
    put(d, DCM_ContrastBolusIngredient, "IODINE");
  }

  // Mask: the native frames are stored; a viewer subtracts each mask from its frames.
  if (dsa) {
    for (std::size_t k = 0; k < r.masks.size(); ++k) {
      DcmItem* item = nullptr;
      if (d.findOrCreateSequenceItem(DCM_MaskSubtractionSequence, item, long(k)).bad() || !item)
        throw std::runtime_error("DICOM: cannot add a Mask Subtraction item");
      put(*item, DCM_MaskOperation, "AVG_SUB");
      put(*item, DCM_MaskFrameNumbers, std::to_string(r.masks[k].mask));
      put(*item, DCM_ApplicableFrameRange,
          std::to_string(r.masks[k].first) + "\\" + std::to_string(r.masks[k].last));
    }
    put(d, DCM_RecommendedViewingMode, "SUB");
  }

  // Written straight into DCMTK's own buffer: a long run is hundreds of MB.
  const std::size_t n = std::size_t(r.cols) * std::size_t(r.rows);
  if (std::size_t(count) * n > 0x7fffffffu) throw std::invalid_argument("a run over 2^31 pixels");
  auto pixels = std::make_unique<DcmPixelData>(DCM_PixelData);
  pixels->setVR(EVR_OW);
  Uint16* out = nullptr;
  if (pixels->createUint16Array(Uint32(std::size_t(count) * n), out).bad() || !out)
    throw std::runtime_error("DICOM: cannot allocate the pixel data");
  for (const RunFrame& f : r.frames) out = std::copy(f.pixels->begin(), f.pixels->end(), out);
  if (d.insert(pixels.get(), true).bad())
    throw std::runtime_error("DICOM: cannot set the pixel data");
  (void)pixels.release();  // the dataset owns it now
  return file;
}

}  // namespace

Identity patient_identity(const std::string& name, const std::string& id,
                          const std::string& birth_date, const std::string& sex) {
  auto text = [](const char* tag, const std::string& v) {
    if (v.size() > 64)
      throw std::invalid_argument(std::string(tag) + " is " + std::to_string(v.size()) +
                                  " characters (at most 64)");
    for (unsigned char c : v)
      if (c < 0x20 || c > 0x7E || c == '\\')
        throw std::invalid_argument(std::string(tag) +
                                    (c == '\\' ? " holds '\\' (several values)"
                                               : " holds a byte that is not printable ASCII"));
  };
  text("PatientName (0010,0010)", name);
  text("PatientID (0010,0020)", id);
  if (name.empty() && id.empty())
    throw std::invalid_argument("PatientName (0010,0010) and PatientID (0010,0020) are empty");
  if (!birth_date.empty()) {
    const bool digits =
        birth_date.size() == 8 && std::all_of(birth_date.begin(), birth_date.end(),
                                              [](unsigned char c) { return c >= '0' && c <= '9'; });
    const int y = digits ? std::stoi(birth_date.substr(0, 4)) : 0,
              m = digits ? std::stoi(birth_date.substr(4, 2)) : 0,
              d = digits ? std::stoi(birth_date.substr(6, 2)) : 0;
    static const int days[] = {31, 29, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31};
    const bool leap = (y % 4 == 0 && y % 100 != 0) || y % 400 == 0;
    const std::time_t now = std::time(nullptr);
    std::tm utc{};
    gmtime_r(&now, &utc);
    char today[16];
    std::strftime(today, sizeof today, "%Y%m%d", &utc);
    if (!digits || y < 1850 || m < 1 || m > 12 || d < 1 || d > days[m - 1] ||
        (m == 2 && d == 29 && !leap) || birth_date > today)
      throw std::invalid_argument(
          "PatientBirthDate (0010,0030) is not a date (YYYYMMDD, 1850 to today)");
  }
  if (!sex.empty() && sex != "M" && sex != "F" && sex != "O")
    throw std::invalid_argument("PatientSex (0010,0040) is not M, F or O");
  Identity out;
  out.patient_name = name;
  out.patient_id = id;
  out.birth_date = birth_date;
  out.sex = sex;
  return out;
}

std::string new_uid() {
  char uid[100];
  return dcmGenerateUniqueIdentifier(uid, SITE_INSTANCE_UID_ROOT);
}

std::string part10_bytes(DcmFileFormat& file, std::size_t reserve) {
  const E_TransferSyntax xfer = EXS_LittleEndianExplicit;
  if (OFCondition c = file.validateMetaInfo(xfer); c.bad())
    throw std::runtime_error(std::string("DICOM: ") + c.text());
  std::string out;
  out.reserve(reserve + (1 << 18));
  std::vector<char> buffer(1 << 20);
  DcmOutputBufferStream stream(buffer.data(), offile_off_t(buffer.size()));
  const auto drain = [&] {
    void* p = nullptr;
    offile_off_t n = 0;
    stream.flushBuffer(p, n);
    out.append(static_cast<const char*>(p), std::size_t(n));
  };
  file.transferInit();
  OFCondition c;
  while ((c = file.write(stream, xfer, EET_ExplicitLength, nullptr)) == EC_StreamNotifyClient)
    drain();
  file.transferEnd();
  if (c.bad()) throw std::runtime_error(std::string("DICOM: ") + c.text());
  stream.flush();
  drain();
  return out;
}

std::string write_run(const Run& run) {
  auto file = dataset_of(run);
  // The pixels, the Modality LUT and the header: one allocation, not a doubling string.
  return part10_bytes(*file, run.frames.size() * std::size_t(run.cols) * std::size_t(run.rows) * 2);
}

void write_run_file(const Run& run, const std::string& path) {
  const std::string bytes = write_run(run);
  std::ofstream f(path, std::ios::binary);
  f.write(bytes.data(), std::streamsize(bytes.size()));
  if (!f.flush()) throw std::runtime_error(path + ": cannot write it");
}

std::string clinical_angles(double primary_deg, double secondary_deg) {
  const auto part = [](double a, const char* plus, const char* minus) {
    const long r = std::lround(a);
    return std::string(r < 0 ? minus : plus) + " " + std::to_string(std::labs(r));
  };
  return part(primary_deg, "LAO", "RAO") + " " + part(secondary_deg, "CRA", "CAU");
}

}  // namespace fluoro::dicom
