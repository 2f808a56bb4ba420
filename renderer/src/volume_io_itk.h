// Private: what the files that read through ITK share (volume_io.cpp, volume_io_dicom.cpp).
// It includes ITK (itk.h): only volume_io*.cpp may include it.
#pragma once

#include <iostream>
#include <sstream>
#include <string>

#include "fluoro/renderer/volume.h"
#include "itk.h"

namespace fluoro::detail {

using FloatImage = itk::Image<float, 3>;

// MetaIO and GDCM report truncated pixel data only as a warning on std::cerr ("data not read
// completely", "Incomplete Pixel Data found, use file at own risk") and return zeros. A reader
// must not hand such a volume to a trainee, so reads run under this capture and a truncation
// warning becomes an error. GDCM's other chatter (private dictionary entries) is dropped.
// std::cerr is process-wide: loads are serialised by the caller (one loader at a time).
class CerrCapture {
 public:
  CerrCapture() : old_(std::cerr.rdbuf(buf_.rdbuf())) {}
  ~CerrCapture() { std::cerr.rdbuf(old_); }
  std::string truncation() const {
    const std::string t = buf_.str();
    for (const char* key : {"not read completely", "Incomplete Pixel Data", "Premature end"})
      if (t.find(key) != std::string::npos) return key;
    return "";
  }

 private:
  std::ostringstream buf_;
  std::streambuf* old_;
};

// volume_io.cpp: an ITK exception's description without its trailing newlines; a volume of the
// image a reader gave (HU rounded to int16), throwing with `name` on a bad grid or voxel.
std::string itk_reason(const itk::ExceptionObject& e);
Volume from_itk(const FloatImage* img, const std::string& name);

// volume_io_dicom.cpp: a DICOM file's size against its pixels, its Patient module, and a
// folder's series read as one volume.
void check_dicom_size(const std::string& file);
PatientTags patient_of(const itk::MetaDataDictionary& d);
Volume load_dicom_folder(const std::string& folder, const std::string& series_uid);

}  // namespace fluoro::detail
