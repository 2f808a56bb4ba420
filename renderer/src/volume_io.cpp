// Reading and writing volume files through ITK. ITK is included only by volume_io*.cpp (through
// itk.h), which keeps its templates out of everything else: DICOM folders are read in
// volume_io_dicom.cpp, and a file's header is checked before ITK sees it in volume_io_checks.cpp.
//
// Sections:
//   ITK helpers .......... (io_for, itk_reason, from_itk)
//   Headers .............. sizes and data files before a read (read_header)
//   Loading .............. DICOM folders and files (load_volume)
//   Writing .............. a Volume to a file (write_volume)
#include "fluoro/renderer/volume_io.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <sstream>
#include <stdexcept>

#include "itk.h"
#include "volume_io_checks.h"
#include "volume_io_itk.h"

namespace fluoro {
namespace {

// ---- ITK helpers ----
namespace fs = std::filesystem;
using ShortImage = itk::Image<short, 3>;
using detail::CerrCapture;
using detail::check_dicom_size;
using detail::check_meta_lines;
using detail::check_nifti_geometry;
using detail::ends_with;
using detail::FloatImage;
using detail::from_itk;
using detail::header_fields;
using detail::itk_reason;
using detail::load_dicom_folder;
using detail::one_data_file;
using detail::patient_of;

itk::ImageIOBase::Pointer io_for(const std::string& path) {
  if (ends_with(path, ".nii") || ends_with(path, ".nii.gz"))
    return itk::NiftiImageIO::New().GetPointer();
  if (ends_with(path, ".nrrd") || ends_with(path, ".nhdr"))
    return itk::NrrdImageIO::New().GetPointer();
  if (ends_with(path, ".mha") || ends_with(path, ".mhd"))
    return itk::MetaImageIO::New().GetPointer();
  if (ends_with(path, ".dcm")) return itk::GDCMImageIO::New().GetPointer();
  return nullptr;
}

}  // namespace

namespace detail {

std::string itk_reason(const itk::ExceptionObject& e) {
  std::string d = e.GetDescription();
  while (!d.empty() && (d.back() == '\n' || d.back() == ' ')) d.pop_back();
  return d;
}

Volume from_itk(const FloatImage* img, const std::string& name) {
  Volume v;
  v.name = name;
  const auto size = img->GetLargestPossibleRegion().GetSize();
  const auto sp = img->GetSpacing();
  const auto org = img->GetOrigin();
  const auto dir = img->GetDirection();
  for (int a = 0; a < 3; ++a) {
    v.grid.dims[a] = int(size[a]);
    v.grid.spacing[a] = sp[a];
    v.grid.origin[a] = org[a];
    for (int r = 0; r < 3; ++r) v.grid.direction[a][r] = dir(r, a);  // column a = axis a in LPS
  }
  try {
    v.grid.validate();
  } catch (const std::invalid_argument& e) {
    throw std::runtime_error(name + ": " + e.what());
  }
  const float* src = img->GetBufferPointer();
  v.hu.resize(v.grid.voxel_count());
  for (std::size_t n = 0; n < v.hu.size(); ++n) {
    const float h = src[n];
    if (!std::isfinite(h))
      throw std::runtime_error(name + ": voxel " + std::to_string(n) + " is not a finite number");
    v.hu[n] = std::int16_t(std::clamp(std::lround(h), -32768L, 32767L));
  }
  return v;
}

}  // namespace detail

// ---- Headers ----
VolumeHeader read_header(const std::string& path, bool open_data_files) {
  auto io = io_for(path);
  if (!io || ends_with(path, ".dcm"))
    throw std::runtime_error(path + ": not a NIfTI, NRRD or MetaImage file");
  VolumeHeader h;
  // The fields that size the reader's loops are checked before ITK sees them: MetaIO spins
  // for good on "NDims = -1" (found by tests/fuzz/fuzz_volume), and counts follow NDims.
  const bool meta = ends_with(path, ".mha") || ends_with(path, ".mhd");
  const bool nrrd = ends_with(path, ".nrrd") || ends_with(path, ".nhdr");
  if (meta) check_meta_lines(path);
  if (meta || nrrd) {
    const auto fields = header_fields(path, meta ? '=' : ':');
    const std::string dims_key = meta ? "ndims" : "dimension",
                      sizes_key = meta ? "dimsize" : "sizes";
    long ndims = -1;
    for (const auto& [k, v] : fields) {
      if (k == dims_key) {
        char* end = nullptr;
        ndims = std::strtol(v.c_str(), &end, 10);
        if (end == v.c_str() || *end != '\0' || ndims < 2 || ndims > 4)
          throw std::runtime_error(path + ": " + (meta ? "NDims" : "dimension") +
                                   " must be 2, 3 or 4 (a CT has 3), not '" + v.substr(0, 20) +
                                   "'");
      }
    }
    for (const auto& [k, v] : fields) {
      if (k == sizes_key) {
        std::istringstream in(v);
        long n = 0, count = 0;
        while (in >> n) {
          if (n < 1 || n > (1L << 20))
            throw std::runtime_error(path + ": a size of " + std::to_string(n) +
                                     " voxels along an axis");
          ++count;
        }
        if (!in.eof() || (ndims > 0 && count != ndims))
          throw std::runtime_error(path + ": " + (meta ? "DimSize" : "sizes") + " must be " +
                                   (ndims > 0 ? std::to_string(ndims) : "2 to 4") +
                                   " whole numbers, not '" + v.substr(0, 40) + "'");
      }
      if (meta && k == "elementnumberofchannels" && v != "1")
        throw std::runtime_error(path + ": " + v.substr(0, 8) + " channels per voxel (a CT has 1)");
      if (meta && k == "elementdatafile" && v != "LOCAL" && v != "local" && v != "Local")
        h.data_files.push_back(one_data_file(path, v));
      if (nrrd && (k == "data file" || k == "datafile"))
        h.data_files.push_back(one_data_file(path, v));
    }
  }
  if (!h.data_files.empty() && !open_data_files)
    return h;  // the caller checks them before ITK opens one
  if (ends_with(path, ".nii") || ends_with(path, ".nii.gz")) check_nifti_geometry(path);
  if (!io->CanReadFile(path.c_str()))
    throw std::runtime_error(path + ": not a readable " + io->GetNameOfClass() +
                             " file (corrupt or truncated header)");
  CerrCapture capture;
  io->SetFileName(path);
  try {
    io->ReadImageInformation();
  } catch (const itk::ExceptionObject& e) {
    throw std::runtime_error(path + ": cannot read its header: " + itk_reason(e));
  }
  if (io->GetNumberOfDimensions() < 2 || io->GetNumberOfDimensions() > 4)
    throw std::runtime_error(path + ": " + std::to_string(io->GetNumberOfDimensions()) +
                             " dimensions (a CT has 3)");
  std::size_t voxels = 1;
  for (unsigned a = 0; a < io->GetNumberOfDimensions(); ++a) {
    const auto n = io->GetDimensions(a);
    if (n == 0 || n > (std::size_t(1) << 20))
      throw std::runtime_error(path + ": dimension " + std::to_string(a) + " is " +
                               std::to_string(n));
    if (a < 3) h.dims[int(a)] = int(n);
    if (voxels > (std::size_t(1) << 40) / n)
      throw std::runtime_error(path + ": the header declares an absurd number of voxels");
    voxels *= n;
  }
  if (io->GetNumberOfDimensions() == 2) h.dims.z = 1;
  h.voxel_bytes = voxels * io->GetNumberOfComponents() * io->GetComponentSize();
  return h;
}

// ---- Loading ----
Volume load_volume(const std::string& path, const std::string& series_uid) {
  std::error_code ec;
  const auto status = fs::status(path, ec);
  if (ec || !fs::exists(status)) throw std::runtime_error(path + ": no such file or folder");
  if (fs::is_directory(status)) return load_dicom_folder(path, series_uid);
  auto io = io_for(path);
  if (!io)
    throw std::runtime_error(path +
                             ": unsupported file type (expected a DICOM folder, .nii, "
                             ".nii.gz, .nrrd, .nhdr, .mha, .mhd or .dcm)");
  if (!io->CanReadFile(path.c_str()))
    throw std::runtime_error(path + ": not a readable " + io->GetNameOfClass() +
                             " file (corrupt or truncated header)");
  // The header's checks first (sizes, data files named, completeness), so that no reader is
  // handed a header that sends it into a loop or past the end of the file.
  if (!ends_with(path, ".dcm")) check_complete(path, read_header(path, true));
  CerrCapture capture;
  if (ends_with(path, ".dcm")) check_dicom_size(path);
  auto reader = itk::ImageFileReader<FloatImage>::New();
  reader->SetImageIO(io);
  reader->SetFileName(path);
  try {
    reader->Update();
  } catch (const itk::ExceptionObject& e) {
    throw std::runtime_error(path + ": cannot read: " + itk_reason(e));
  }
  if (auto t = capture.truncation(); !t.empty())
    throw std::runtime_error(path + ": pixel data is truncated or corrupt (" + t + ")");
  Volume v = from_itk(reader->GetOutput(), path);
  if (ends_with(path, ".dcm")) v.patient = patient_of(io->GetMetaDataDictionary());
  return v;
}

// ---- Writing ----
void write_volume(const Volume& v, const std::string& path) {
  auto io = io_for(path);
  if (!io || ends_with(path, ".dcm"))
    throw std::runtime_error(
        path + ": unsupported output type (use .mha, .mhd, .nii, .nii.gz, .nrrd or .nhdr)");
  auto import = itk::ImportImageFilter<short, 3>::New();
  ShortImage::SizeType size;
  ShortImage::IndexType start;
  start.Fill(0);
  double origin[3], spacing[3];
  ShortImage::DirectionType dir;
  for (int a = 0; a < 3; ++a) {
    size[a] = v.grid.dims[a];
    origin[a] = v.grid.origin[a];
    spacing[a] = v.grid.spacing[a];
    for (int r = 0; r < 3; ++r) dir(r, a) = v.grid.direction[a][r];
  }
  import->SetRegion(ShortImage::RegionType(start, size));
  import->SetOrigin(origin);
  import->SetSpacing(spacing);
  import->SetDirection(dir);
  import->SetImportPointer(const_cast<short*>(v.hu.data()), v.hu.size(), false);
  auto writer = itk::ImageFileWriter<ShortImage>::New();
  writer->SetImageIO(io);
  writer->SetFileName(path);
  writer->SetInput(import->GetOutput());
  writer->SetUseCompression(ends_with(path, ".gz"));
  try {
    writer->Update();
  } catch (const itk::ExceptionObject& e) {
    throw std::runtime_error(path + ": cannot write: " + itk_reason(e));
  }
}

}  // namespace fluoro
