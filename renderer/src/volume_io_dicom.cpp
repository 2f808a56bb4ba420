// DICOM through ITK's GDCM reader: the series in a folder, read as one volume, with truncated
// pixel data refused and the Patient module kept (volume_io.cpp reads single .dcm files).
#include "fluoro/renderer/volume_io.h"

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <stdexcept>

#include "itk.h"
#include "volume_io_itk.h"

namespace fluoro {
namespace {

namespace fs = std::filesystem;

// The series in a folder, each with its files ordered along the slice normal by position.
itk::GDCMSeriesFileNames::Pointer scan_series(const std::string& folder) {
  auto names = itk::GDCMSeriesFileNames::New();
  names->SetUseSeriesDetails(true);
  names->SetDirectory(folder);
  return names;
}

}  // namespace

namespace detail {

// GDCM reads a DICOM file whose pixel data was cut short with only a warning. The pixel data
// is the last and largest element, so a file smaller than its pixels (plus the 128-byte
// preamble and "DICM") is truncated; throws naming the file.
void check_dicom_size(const std::string& file) {
  auto io = itk::GDCMImageIO::New();
  io->SetFileName(file);
  try {
    io->ReadImageInformation();
  } catch (const itk::ExceptionObject& e) {
    throw std::runtime_error(file + ": not a readable DICOM file: " + itk_reason(e));
  }
  // GetImageSizeInBytes() counts the rescaled (float) output; the file stores BitsAllocated.
  std::string bits_text;
  itk::ExposeMetaData<std::string>(io->GetMetaDataDictionary(), "0028|0100", bits_text);
  const int bits = bits_text.empty() ? 16 : std::max(1, std::atoi(bits_text.c_str()));
  const std::size_t pixels = io->GetImageSizeInPixels() * io->GetNumberOfComponents();
  const std::size_t need = pixels * std::size_t((bits + 7) / 8) + 132;
  std::error_code ec;
  const auto have = fs::file_size(file, ec);
  if (ec || std::size_t(have) < need)
    throw std::runtime_error(file + ": pixel data is truncated or corrupt (" +
                             std::to_string(have) + " bytes, the header promises " +
                             std::to_string(need - 132) + " bytes of pixels)");
}

// A DICOM file's Patient module as it holds it (GDCM pads values to even length).
PatientTags patient_of(const itk::MetaDataDictionary& d) {
  auto tag = [&](const char* key) {
    std::string value;
    itk::ExposeMetaData<std::string>(d, key, value);
    while (!value.empty() && (value.back() == ' ' || value.back() == '\0')) value.pop_back();
    return value;
  };
  return PatientTags{tag("0010|0010"), tag("0010|0020"), tag("0010|0030"), tag("0010|0040")};
}

Volume load_dicom_folder(const std::string& folder, const std::string& series_uid) {
  const auto names = scan_series(folder);
  const auto& uids = names->GetSeriesUIDs();
  if (uids.empty()) throw std::runtime_error(folder + ": no DICOM series found in this folder");
  std::string uid = series_uid;
  if (uid.empty()) {
    if (uids.size() > 1) {
      std::string list;
      for (const auto& u : uids) list += "\n  " + u;
      throw std::runtime_error(
          folder + ": " + std::to_string(uids.size()) +
          " DICOM series in this folder; choose one with --series UID:" + list);
    }
    uid = uids.front();
  } else if (std::find(uids.begin(), uids.end(), uid) == uids.end()) {
    throw std::runtime_error(folder + ": no DICOM series with UID " + uid);
  }
  const auto files = names->GetFileNames(uid);
  if (files.size() < 1) throw std::runtime_error(folder + ": series " + uid + " has no files");
  CerrCapture capture;
  for (const auto& f : files) check_dicom_size(f);
  auto reader = itk::ImageSeriesReader<FloatImage>::New();
  auto dicom = itk::GDCMImageIO::New();  // applies RescaleSlope / RescaleIntercept
  reader->SetImageIO(dicom);
  reader->SetFileNames(files);
  try {
    reader->Update();
  } catch (const itk::ExceptionObject& e) {
    throw std::runtime_error(folder + ": cannot read DICOM series " + uid + ": " + itk_reason(e));
  }
  if (auto t = capture.truncation(); !t.empty())
    throw std::runtime_error(folder + ": DICOM series " + uid + " is truncated or corrupt (" + t +
                             ")");
  Volume v = from_itk(reader->GetOutput(), folder);
  // The Patient module only where every file holds the same: a series whose files name
  // different patients names none.
  const auto* slices = reader->GetMetaDataDictionaryArray();
  if (slices && !slices->empty()) {
    v.patient = patient_of(*slices->front());
    for (const itk::MetaDataDictionary* d : *slices) {
      const PatientTags p = patient_of(*d);
      if (p.name != v.patient.name || p.id != v.patient.id ||
          p.birth_date != v.patient.birth_date || p.sex != v.patient.sex) {
        v.patient = {};
        break;
      }
    }
  }
  return v;
}

}  // namespace detail

std::vector<DicomSeries> list_dicom_series(const std::string& folder) {
  const auto names = scan_series(folder);
  std::vector<DicomSeries> out;
  for (const auto& uid : names->GetSeriesUIDs())
    out.push_back({uid, names->GetFileNames(uid).size()});
  return out;
}

}  // namespace fluoro
