// Reading and writing CT volumes (ITK inside; no ITK types leak out of this header).
// Supported: a DICOM series given as a folder, NIfTI (.nii, .nii.gz), NRRD (.nrrd, .nhdr) and
// MetaImage (.mha, .mhd). Geometry is kept in patient LPS; DICOM rescale slope/intercept is
// applied, so voxel values are HU. Every failure throws std::runtime_error naming the file.
#pragma once

#include <string>

#include <glm/glm.hpp>
#include <vector>

#include "fluoro/renderer/volume.h"

namespace fluoro {

struct DicomSeries {
  std::string uid;
  std::size_t files = 0;
};

// The DICOM series found in a folder (empty if none).
std::vector<DicomSeries> list_dicom_series(const std::string& folder);

// What a volume file's header declares, read without its voxels (so a volume too large can be
// refused before anything is allocated), and the files its voxels live in.
struct VolumeHeader {
  glm::ivec3 dims{0};
  std::size_t voxel_bytes = 0;  // the declared pixel data, in the file's own type
  // Files other than the header that hold the voxels (MetaImage ElementDataFile, NRRD "data
  // file"), resolved against the header's folder; empty when the voxels are inline.
  std::vector<std::string> data_files;
};
// With data files named, dims and voxel_bytes are read only when open_data_files (ITK opens
// them): check them first. Throws std::runtime_error naming the file when the header cannot
// be read, or names its data in a form that is not one plain file (LIST, a file pattern).
VolumeHeader read_header(const std::string& path, bool open_data_files = false);

// Checks that a file's declared voxel data is all there: a NIfTI file at least vox_offset plus
// its voxels long; a .nii.gz whose gzip stream ends properly, holding no more than the header
// declares plus max_extra bytes (a decompression bomb stops there). Throws naming the file.
void check_complete(const std::string& path, const VolumeHeader& h,
                    std::size_t max_extra = std::size_t(1) << 20);

// series_uid selects one series when the folder holds several; with several and none given,
// the error lists the UIDs found.
Volume load_volume(const std::string& path, const std::string& series_uid = "");

// .mha, .mhd, .nii, .nii.gz, .nrrd or .nhdr, chosen by the extension; int16 HU.
void write_volume(const Volume& v, const std::string& path);

}  // namespace fluoro
