// The only translation unit that includes ITK: keeps its templates out of everything else.
//
// Sections:
//   ITK helpers .......... cerr capture (io_for, CerrCapture, itk_reason, from_itk)
//   DICOM ................ truncation, series (check_dicom_size, scan_series, load_dicom_folder)
//   MetaImage and NRRD ... header lines (header_fields, check_meta_lines, one_data_file)
//   NIfTI geometry ....... sane spacing, orientation (nifti_head, check_nifti_geometry)
//   Headers .............. sizes and data files before a read (read_header)
//   Completeness ......... all NIfTI voxels present, gzip bounded (check_complete)
//   Loading .............. DICOM folders and files (list_dicom_series, load_volume)
//   Writing .............. a Volume to a file (write_volume)
#include "fluoro/renderer/volume_io.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <sstream>
#include <stdexcept>

#include <zlib.h>

#include "itk.h"

namespace fluoro {
namespace {

// ---- ITK helpers ----
namespace fs = std::filesystem;
using FloatImage = itk::Image<float, 3>;
using ShortImage = itk::Image<short, 3>;

bool ends_with(const std::string& s, const std::string& suffix) {
  if (s.size() < suffix.size()) return false;
  return std::equal(suffix.rbegin(), suffix.rend(), s.rbegin(),
                    [](char a, char b) { return std::tolower(a) == std::tolower(b); });
}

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

// ---- DICOM ----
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

// The series in a folder, each with its files ordered along the slice normal by position.
itk::GDCMSeriesFileNames::Pointer scan_series(const std::string& folder) {
  auto names = itk::GDCMSeriesFileNames::New();
  names->SetUseSeriesDetails(true);
  names->SetDirectory(folder);
  return names;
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

// ---- MetaImage and NRRD ----
// "Key = Value" (MetaImage) or "key: value" (NRRD) lines up to the first blank line (NRRD)
// or the ElementDataFile line (MetaImage, which ends its header). At most 64 KiB is read.
std::vector<std::pair<std::string, std::string>> header_fields(const std::string& path, char sep) {
  std::ifstream file(path, std::ios::binary);
  std::string text(65536, '\0');
  file.read(text.data(), std::streamsize(text.size()));
  text.resize(std::size_t(file.gcount()));
  std::istringstream in(text);
  std::vector<std::pair<std::string, std::string>> out;
  std::string line;
  while (std::getline(in, line)) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.empty()) {
      if (sep == ':') break;  // NRRD: the header ends, attached data follows
      continue;  // MetaIO reads on past blank lines: so must this (the fuzzer's fourth find)
    }
    const auto at = line.find(sep);
    if (at == std::string::npos) continue;
    auto trim = [](std::string x) {
      while (!x.empty() && std::isspace(static_cast<unsigned char>(x.back()))) x.pop_back();
      std::size_t i = 0;
      while (i < x.size() && std::isspace(static_cast<unsigned char>(x[i]))) ++i;
      return x.substr(i);
    };
    std::string key = trim(line.substr(0, at));
    std::transform(key.begin(), key.end(), key.begin(),
                   [](unsigned char c) { return char(std::tolower(c)); });
    out.emplace_back(key, trim(line.substr(at + 1)));
    if (sep == '=' && key == "elementdatafile") break;
  }
  return out;
}

// MetaIO copies each header key into a fixed 255-byte field (strcpy): a longer key overflowed it
// and aborted the process (found by tests/fuzz/fuzz_volume). A MetaImage header is short lines
// of "Key = Value" up to ElementDataFile, so that is what is let through: printable ASCII, keys
// of letters, digits and '_' up to 64 characters, lines up to 1024, within the first 64 KiB.
void check_meta_lines(const std::string& path) {
  std::ifstream file(path, std::ios::binary);
  std::string text(65536, '\0');
  file.read(text.data(), std::streamsize(text.size()));
  text.resize(std::size_t(file.gcount()));
  std::size_t at = 0;
  int n = 0;
  while (at < text.size()) {
    std::size_t end = text.find('\n', at);
    if (end == std::string::npos) break;
    std::string line = text.substr(at, end - at);
    at = end + 1;
    ++n;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.find_first_not_of(" \t") == std::string::npos) continue;
    const std::string where = path + ": header line " + std::to_string(n);
    if (line.size() > 1024) throw std::runtime_error(where + " is over 1024 characters");
    for (unsigned char c : line)
      if ((c < 0x20 && c != '\t') || c >= 0x7F)
        throw std::runtime_error(where + " holds a byte that is not printable ASCII");
    const auto eq = line.find('=');
    if (eq == std::string::npos) throw std::runtime_error(where + " is not 'Key = Value'");
    std::string key = line.substr(0, eq);
    while (!key.empty() && (key.back() == ' ' || key.back() == '\t')) key.pop_back();
    key.erase(0, key.find_first_not_of(" \t"));
    if (key.empty() || key.size() > 64 || !std::all_of(key.begin(), key.end(), [](unsigned char c) {
          return std::isalnum(c) || c == '_';
        }))
      throw std::runtime_error(where + ": a key must be 1 to 64 letters, digits or '_'");
    // Voxels written as text: MetaIO's text reader (ITK 5.2) writes past its buffer on a 4-D
    // file and corrupted the heap (the fuzzer's fifth find). A CT is never stored so; MetaIO
    // reads binary when the value starts with T, t or 1, and when the key is absent.
    if (key == "BinaryData") {
      std::string value = line.substr(eq + 1);
      value.erase(0, value.find_first_not_of(" \t"));
      if (value.empty() || (value[0] != 'T' && value[0] != 't' && value[0] != '1'))
        throw std::runtime_error(where +
                                 ": voxels written as text (BinaryData = " + value.substr(0, 20) +
                                 ") are not supported; write the volume with binary data");
    }
    if (key == "ElementDataFile") return;  // the header ends here; the voxels follow
  }
  throw std::runtime_error(
      path + ": no ElementDataFile line in the first 64 KiB (not a MetaImage header)");
}

// The data file a header names, resolved against the header's folder; refuses lists and
// patterns (several files, or names built at read time).
std::string one_data_file(const std::string& header, const std::string& named) {
  if (named == "LIST" || named.rfind("LIST ", 0) == 0 || named.find('%') != std::string::npos ||
      named.find(' ') != std::string::npos)
    throw std::runtime_error(header + ": its voxels are in a list or pattern of files ('" +
                             named.substr(0, 60) + "'); only one data file is supported");
  const fs::path p(named);
  return (p.is_absolute() ? p : fs::path(header).parent_path() / p).lexically_normal().string();
}

// ---- NIfTI geometry ----
// The first bytes of a NIfTI file (inflated for .nii.gz): its header.
std::string nifti_head(const std::string& path) {
  std::string head(552, '\0');
  int got = 0;
  if (ends_with(path, ".gz")) {
    gzFile f = gzopen(path.c_str(), "rb");
    if (!f) throw std::runtime_error(path + ": cannot open");
    got = gzread(f, head.data(), unsigned(head.size()));
    gzclose_r(f);
  } else {
    std::ifstream in(path, std::ios::binary);
    in.read(head.data(), std::streamsize(head.size()));
    got = int(in.gcount());
  }
  head.resize(std::size_t(std::max(got, 0)));
  return head;
}

// ITK's NIfTI reader aborts the process (vnl asserts finite values in an SVD) on a header
// whose spacing or orientation is not finite, and its SVD spins for good on absurd finite ones
// (1e30 mm): both found by tests/fuzz/fuzz_volume. So the geometry a reader will use is held to
// what a scan can have first: spacing 1e-4..1e4 mm, quaternion parts within [-1, 1], offsets
// and affine rows within 1e6 mm. NIfTI-1 (floats) and NIfTI-2 (doubles), either byte order.
void check_nifti_geometry(const std::string& path) {
  const std::string h = nifti_head(path);
  if (h.size() < 348) throw std::runtime_error(path + ": shorter than a NIfTI header");
  std::int32_t size;
  std::memcpy(&size, h.data(), 4);
  const bool swap = size != 348 && size != 540;
  if (swap) size = std::int32_t(__builtin_bswap32(std::uint32_t(size)));
  // The standard's sizeof_hdr, which niftilib does not insist on (it goes by dim[0]).
  if (size != 348 && size != 540)
    throw std::runtime_error(path + ": not a NIfTI-1 or NIfTI-2 header (sizeof_hdr)");
  if (size == 540 && h.size() < 540)
    throw std::runtime_error(path + ": shorter than a NIfTI-2 header");
  const bool v2 = size == 540;
  auto raw = [&](std::size_t at, std::size_t n) {
    std::uint64_t r = 0;
    std::memcpy(&r, h.data() + at, n);
    if (swap) r = n == 8 ? __builtin_bswap64(r) : __builtin_bswap32(std::uint32_t(r));
    return r;
  };
  auto real = [&](std::size_t at) {  // a float (NIfTI-1) or a double (NIfTI-2)
    if (v2) {
      const std::uint64_t r = raw(at, 8);
      double v;
      std::memcpy(&v, &r, 8);
      return v;
    }
    const auto r = std::uint32_t(raw(at, 4));
    float v;
    std::memcpy(&v, &r, 4);
    return double(v);
  };
  const std::size_t w = v2 ? 8 : 4;
  const long qform = v2 ? long(std::int32_t(raw(344, 4)))
                        : long(std::int16_t(std::uint16_t(raw(252, 2) >> (swap ? 16 : 0))));
  const long sform = v2 ? long(std::int32_t(raw(348, 4)))
                        : long(std::int16_t(std::uint16_t(raw(254, 2) >> (swap ? 16 : 0))));
  auto check = [&](const char* what, double v, double lo, double hi) {
    if (!std::isfinite(v) || std::abs(v) < lo || std::abs(v) > hi)
      throw std::runtime_error(path + ": its " + what + " (voxel spacing or orientation) is " +
                               std::to_string(v) + ", not a scan's");
  };
  const std::size_t pixdim = v2 ? 104 : 76, quatern = v2 ? 352 : 256, srow = v2 ? 400 : 280;
  for (std::size_t k = 1; k <= 3; ++k) check("pixdim", real(pixdim + w * k), 1e-4, 1e4);
  if (qform > 0) {
    for (std::size_t k = 0; k < 3; ++k) check("quatern", real(quatern + w * k), 0, 1.0001);
    for (std::size_t k = 3; k < 6; ++k) check("qoffset", real(quatern + w * k), 0, 1e6);
  }
  if (sform > 0)
    for (std::size_t k = 0; k < 12; ++k) check("srow", real(srow + w * k), 0, 1e6);
}

}  // namespace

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

// ---- Completeness ----
void check_complete(const std::string& path, const VolumeHeader& h, std::size_t max_extra) {
  const bool gz = ends_with(path, ".nii.gz");
  if (!gz && !ends_with(path, ".nii")) return;  // MetaIO and NRRD report short data themselves
  // The NIfTI header: sizeof_hdr 348 (NIfTI-1, vox_offset a float at 108) or 540 (NIfTI-2, an
  // int64 at 168), in either byte order.
  std::string head(552, '\0');
  std::size_t got = 0;
  std::uint64_t total = 0;
  if (gz) {
    gzFile f = gzopen(path.c_str(), "rb");
    if (!f) throw std::runtime_error(path + ": cannot open");
    std::vector<char> buf(1 << 16);
    const std::uint64_t limit = std::uint64_t(h.voxel_bytes) + 552 + max_extra;
    int n;
    bool over = false;
    while ((n = gzread(f, buf.data(), unsigned(buf.size()))) > 0) {
      if (got < head.size()) {
        const std::size_t take = std::min(head.size() - got, std::size_t(n));
        std::memcpy(head.data() + got, buf.data(), take);
        got += take;
      }
      total += std::uint64_t(n);
      if (total > limit) {
        over = true;
        break;
      }
    }
    int err = Z_OK;
    const char* msg = n < 0 ? gzerror(f, &err) : nullptr;
    const std::string why = msg ? msg : "";
    gzclose_r(f);
    if (over)
      throw std::runtime_error(path + ": decompresses to more than its header declares (" +
                               std::to_string(h.voxel_bytes) + " bytes of voxels): refused");
    if (n < 0)
      throw std::runtime_error(path + ": the gzip stream is truncated or corrupt (" + why + ")");
  } else {
    std::ifstream in(path, std::ios::binary);
    in.read(head.data(), std::streamsize(head.size()));
    got = std::size_t(in.gcount());
    std::error_code ec;
    total = fs::file_size(path, ec);
  }
  if (got < 348) throw std::runtime_error(path + ": shorter than a NIfTI header");
  std::int32_t sizeof_hdr;
  std::memcpy(&sizeof_hdr, head.data(), 4);
  const bool swap = sizeof_hdr != 348 && sizeof_hdr != 540;
  if (swap) sizeof_hdr = std::int32_t(__builtin_bswap32(std::uint32_t(sizeof_hdr)));
  double offset = 0;
  if (sizeof_hdr == 348) {
    std::uint32_t raw;
    std::memcpy(&raw, head.data() + 108, 4);
    if (swap) raw = __builtin_bswap32(raw);
    float f;
    std::memcpy(&f, &raw, 4);
    offset = f;
  } else if (sizeof_hdr == 540 && got >= 176) {
    std::uint64_t raw;
    std::memcpy(&raw, head.data() + 168, 8);
    if (swap) raw = __builtin_bswap64(raw);
    offset = double(std::int64_t(raw));
  } else {
    throw std::runtime_error(path + ": not a NIfTI header (sizeof_hdr " +
                             std::to_string(sizeof_hdr) + ")");
  }
  if (!std::isfinite(offset) || offset < 0 || offset > 1e9)
    throw std::runtime_error(path + ": vox_offset is corrupt");
  const std::uint64_t need = std::uint64_t(std::max(offset, double(sizeof_hdr))) + h.voxel_bytes;
  if (total < need)
    throw std::runtime_error(path + ": pixel data is truncated (" + std::to_string(total) +
                             " bytes" + (gz ? " decompressed" : "") + ", the header declares " +
                             std::to_string(need) + ")");
}

// ---- Loading ----
std::vector<DicomSeries> list_dicom_series(const std::string& folder) {
  const auto names = scan_series(folder);
  std::vector<DicomSeries> out;
  for (const auto& uid : names->GetSeriesUIDs())
    out.push_back({uid, names->GetFileNames(uid).size()});
  return out;
}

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
