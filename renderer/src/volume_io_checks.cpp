// The checks a volume file's header passes before ITK sees it (volume_io.cpp): ITK's readers
// loop, abort or overflow on headers a fuzzer found, and read truncated data without an error.
// No ITK here.
//
// Sections:
//   MetaImage and NRRD ... header lines (header_fields, check_meta_lines, one_data_file)
//   NIfTI geometry ....... sane spacing, orientation (nifti_head, check_nifti_geometry)
//   Completeness ......... all NIfTI voxels present, gzip bounded (check_complete)
#include "fluoro/renderer/volume_io.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <stdexcept>

#include <zlib.h>

#include "volume_io_checks.h"

namespace fluoro {
namespace {

namespace fs = std::filesystem;

}  // namespace

namespace detail {

bool ends_with(const std::string& s, const std::string& suffix) {
  if (s.size() < suffix.size()) return false;
  return std::equal(suffix.rbegin(), suffix.rend(), s.rbegin(),
                    [](char a, char b) { return std::tolower(a) == std::tolower(b); });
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
namespace {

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

}  // namespace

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

}  // namespace detail

namespace {

using detail::ends_with;

}  // namespace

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

}  // namespace fluoro
