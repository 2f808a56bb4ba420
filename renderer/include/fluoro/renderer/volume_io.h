// Reading and writing CT volumes (ITK inside; no ITK types leak out of this header).
// Supported: a DICOM series given as a folder, NIfTI (.nii, .nii.gz), NRRD (.nrrd, .nhdr) and
// MetaImage (.mha, .mhd). Geometry is kept in patient LPS; DICOM rescale slope/intercept is
// applied, so voxel values are HU. Every failure throws std::runtime_error naming the file.
#pragma once

#include <string>
#include <vector>

#include "fluoro/renderer/volume.h"

namespace fluoro {

struct DicomSeries {
  std::string uid;
  std::size_t files = 0;
};

// The DICOM series found in a folder (empty if none).
std::vector<DicomSeries> list_dicom_series(const std::string& folder);

// series_uid selects one series when the folder holds several; with several and none given,
// the error lists the UIDs found.
Volume load_volume(const std::string& path, const std::string& series_uid = "");

// .mha, .mhd, .nii, .nii.gz, .nrrd or .nhdr, chosen by the extension; int16 HU.
void write_volume(const Volume& v, const std::string& path);

}  // namespace fluoro
